"""A vehicle's position report on the acoustic channel: ``GLOBAL_POSITION_INT`` from its
own system id.

Why that message: it is the one standard MAVLink message that carries, in 28 bytes of
payload (small, as an acoustic modem's frames are), position, velocity *and* heading, each
with a stated unit and frame: latitude and longitude (degE7), altitude above MSL and
relative to home (mm), NED ground velocity (cm/s) and heading (cdeg), stamped with the
sender's ``time_boot_ms``. A follower needs all of them to place its slot (the heading turns
the slot offset) and to dead-reckon the leader between reports. ``LOCAL_POSITION_NED`` has
no heading and ties every vehicle to one local origin; a global position does not.
Resolution: 1e-7 deg is 1.1 cm, the velocity 1 cm/s, the heading 0.01 deg.

The time is the sender's clock in ms: the vehicles' clocks agree (synchronised before a
dive; in SITL, simulated time), so a receiver knows how old a report is.
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.formation import LeaderReport
from autopilot.model.kinematics import Rzyx
from drivers.mavlink.hil import Origin
from drivers.mavlink.protocol import dialect

INT16_MAX = 32767
HEADING_UNKNOWN = 65535


def _int16(value: float) -> int:
    return int(max(-INT16_MAX - 1, min(INT16_MAX, round(value))))


def position_report(t_s: float, eta_ned: np.ndarray, nu_body: np.ndarray, origin: Origin):
    """``GLOBAL_POSITION_INT`` for the estimate (``eta_ned`` (6,), ``nu_body`` (6,)) at ``t_s``."""
    north, east, down = (float(v) for v in eta_ned[0:3])
    lat, lon = origin.to_global(north, east)
    v_ned = Rzyx(float(eta_ned[3]), float(eta_ned[4]), float(eta_ned[5])) @ np.asarray(nu_body[0:3], dtype=np.float64)
    heading_cdeg = int(round(math.degrees(float(eta_ned[5])) % 360.0 * 100.0)) % 36000
    return dialect.MAVLink_global_position_int_message(
        int(round(t_s * 1e3)),
        int(round(lat * 1e7)),
        int(round(lon * 1e7)),
        int(round((origin.alt_m - down) * 1e3)),
        int(round(-down * 1e3)),
        _int16(v_ned[0] * 100.0),
        _int16(v_ned[1] * 100.0),
        _int16(v_ned[2] * 100.0),
        heading_cdeg,
    )


def report_from(msg, origin: Origin) -> LeaderReport | None:
    """The report a ``GLOBAL_POSITION_INT`` carries; None without a heading."""
    if msg.hdg == HEADING_UNKNOWN or msg.hdg >= 36000:
        return None
    north, east = origin.to_local(msg.lat / 1e7, msg.lon / 1e7)
    position = np.array([north, east, -msg.relative_alt / 1e3])
    velocity = np.array([msg.vx, msg.vy, msg.vz], dtype=np.float64) / 100.0
    heading = math.radians(msg.hdg / 100.0)
    if heading > math.pi:
        heading -= 2.0 * math.pi
    return LeaderReport(msg.time_boot_ms / 1e3, position, velocity, heading)
