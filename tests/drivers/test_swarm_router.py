"""The swarm's ground-station endpoint routes as mavlink-router does (every vehicle to every
ground station; a command to the vehicle its target_system names, and to no other), and the
position report means what GLOBAL_POSITION_INT's definition says."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from autopilot.model.kinematics import Rzyx
from drivers.mavlink.hil import Origin
from drivers.mavlink.link import UdpLink
from drivers.mavlink.protocol import dialect
from drivers.swarm.position_report import position_report, report_from
from drivers.swarm.router import Router

EARTH_RADIUS_M = 6378137.0


def _pump(router: Router, links, until, timeout_s: float = 5.0) -> dict:
    """Route until ``until(got)``; got[link index] = messages each link received."""
    got = {i: [] for i in range(len(links))}
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        router.poll(0.01)
        for i, link in enumerate(links):
            got[i].extend(link.recv(0.0))
        if until(got):
            return got
    raise AssertionError(f"routing did not finish in {timeout_s} s: {got}")


def test_every_vehicle_reaches_the_ground_and_commands_reach_their_target_only():
    router = Router(3)
    vehicles = [UdpLink(f"udpout:127.0.0.1:{port}", system_id=sid, component_id=1) for sid, port in zip((1, 2, 3), router.vehicle_ports)]
    ground = UdpLink(f"udpout:127.0.0.1:{router.gcs_port}", system_id=255, component_id=190)
    links = vehicles + [ground]
    try:
        heartbeat = dialect.MAVLink_heartbeat_message(dialect.MAV_TYPE_SUBMARINE, dialect.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0, 3)
        # a ground station on udpout is a client once it has said something
        ground.send(dialect.MAVLink_heartbeat_message(dialect.MAV_TYPE_GCS, dialect.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
        _pump(router, links, lambda got: router.clients)
        for v in vehicles:
            v.send(heartbeat)
        got = _pump(router, links, lambda got: {m.get_srcSystem() for m in got[3]} == {1, 2, 3})
        assert router.system_of == [1, 2, 3]
        # a broadcast (heartbeat: no target) reaches every vehicle
        ground.send(dialect.MAVLink_heartbeat_message(dialect.MAV_TYPE_GCS, dialect.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
        got = _pump(router, links, lambda got: all(any(m.get_type() == "HEARTBEAT" for m in got[i]) for i in range(3)))
        # a command to system 2 reaches 2 alone
        ground.send(dialect.MAVLink_command_long_message(2, 1, dialect.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
        got = _pump(router, links, lambda got: any(m.get_type() == "COMMAND_LONG" for m in got[1]))
        time.sleep(0.05)
        router.poll(0.05)
        others = [m for i in (0, 2) for m in got[i] + vehicles[i].recv(0.05)]
        assert not [m for m in others if m.get_type() == "COMMAND_LONG"]
        # a target no vehicle has is counted and dropped; garbage is counted, not forwarded
        ground.send(dialect.MAVLink_command_long_message(9, 1, dialect.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
        ground.send_bytes(b"\x00not mavlink")
        _pump(router, links, lambda got: router.counters.unroutable == 1 and router.counters.bad == 1)
        for i in range(3):
            assert not [m for m in vehicles[i].recv(0.05) if m.get_type() == "COMMAND_LONG"]
    finally:
        for link in links:
            link.close()
        router.close()


def test_position_report_fields_mean_what_the_definition_says():
    origin = Origin(63.4305, 10.3951, 12.0)
    eta = np.array([12.34, -5.67, 3.21, 0.02, -0.03, math.radians(-100.0)])
    nu = np.array([0.4, -0.1, 0.05, 0.0, 0.0, 0.01])
    msg = position_report(42.37, eta, nu, origin)
    decoded = dialect.MAVLink(None).decode(bytearray(msg.pack(dialect.MAVLink(None, srcSystem=3, srcComponent=1))))
    assert decoded.get_type() == "GLOBAL_POSITION_INT" and decoded.get_srcSystem() == 3
    assert decoded.time_boot_ms == 42370  # ms since boot
    # degE7, from the spherical earth's metres per degree
    assert decoded.lat == round((63.4305 + math.degrees(12.34 / EARTH_RADIUS_M)) * 1e7)
    assert decoded.lon == round((10.3951 + math.degrees(-5.67 / (EARTH_RADIUS_M * math.cos(math.radians(63.4305))))) * 1e7)
    assert decoded.alt == round((12.0 - 3.21) * 1000) and decoded.relative_alt == -3210  # mm above MSL and above home
    v_ned = Rzyx(*eta[3:6]) @ nu[0:3]
    assert (decoded.vx, decoded.vy, decoded.vz) == tuple(int(round(v * 100)) for v in v_ned)  # cm/s, NED
    assert decoded.hdg == 26000  # cdeg in [0, 36000): -100 deg is 260 deg
    report = report_from(decoded, origin)
    np.testing.assert_allclose(report.position_ned_m, eta[0:3], atol=0.012)  # 1e-7 deg is 1.1 cm
    np.testing.assert_allclose(report.velocity_ned_m_s, v_ned, atol=0.005)
    assert report.heading_rad == pytest.approx(math.radians(-100.0), abs=1e-9) and report.t == pytest.approx(42.37)
    decoded.hdg = 65535  # UINT16_MAX: heading unknown
    assert report_from(decoded, origin) is None
