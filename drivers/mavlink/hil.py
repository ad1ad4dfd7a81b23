"""Pure codecs between the standard MAVLink HIL messages and auvbridge's samples and commands.

No sockets: each function maps one message to or from our types (SI inside; MAVLink's
units at the edge: hPa, gauss, degE7, mm, cm/s, µs). The plant (``auvbridge sim``) encodes,
the autopilot (``auvbridge pilot``) decodes; both directions are tested as round trips.

- ``HIL_SENSOR``: accelerometer (specific force, m/s²), gyro (rad/s), magnetometer
  (gauss), absolute pressure (hPa; under water it is the water pressure, depth follows from
  it), with the ``fields_updated`` bits saying which are fresh.
- ``VISION_POSITION_DELTA``: a DVL, as the displacement over ``time_delta_usec`` in body
  axes; ``confidence`` 0 means no bottom lock.
- ``VISION_POSITION_ESTIMATE``: a USBL fix in local NED; its attitude fields are NaN
  (a USBL measures no attitude).
- ``HIL_GPS``: a surface fix, latitude and longitude about a configured origin.
- ``HIL_ACTUATOR_CONTROLS``: normalised thruster commands [-1, 1], up to 16 channels, with
  the lockstep flag.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopilot.estimation.samples import DvlSample, GpsSample, GyroSample, ImuSample, PressureSample, UsblSample
from drivers.mavlink.protocol import dialect

# HIL_SENSOR fields_updated bits (MAVLink common.xml, HIL_SENSOR_UPDATED_FLAGS)
ACCEL_BITS = 0b111
GYRO_BITS = 0b111 << 3
MAG_BITS = 0b111 << 6
ABS_PRESSURE_BIT = 1 << 9
TEMPERATURE_BIT = 1 << 12
#: HIL_ACTUATOR_CONTROLS flags bit 0: lockstep (the simulator steps once per message)
LOCKSTEP_FLAG = 1
EARTH_RADIUS_M = 6_378_137.0  # WGS-84 equatorial radius, for the local flat-earth projection


def usec(t_s: float) -> int:
    return int(round(t_s * 1e6))


def seconds(t_usec: int) -> float:
    return t_usec * 1e-6


# ------------------------------------------------------------------------------------------
# HIL_SENSOR


def hil_sensor(
    t_s: float,
    *,
    specific_force_body: np.ndarray | None = None,
    rates_body: np.ndarray | None = None,
    mag_body_gauss: np.ndarray | None = None,
    pressure_pa: float | None = None,
    temperature_c: float | None = None,
):
    """A HIL_SENSOR message with the given fields marked fresh (the others are zero)."""
    fields = 0
    acc = np.zeros(3) if specific_force_body is None else np.asarray(specific_force_body, dtype=np.float64)
    gyro = np.zeros(3) if rates_body is None else np.asarray(rates_body, dtype=np.float64)
    mag = np.zeros(3) if mag_body_gauss is None else np.asarray(mag_body_gauss, dtype=np.float64)
    fields |= ACCEL_BITS if specific_force_body is not None else 0
    fields |= GYRO_BITS if rates_body is not None else 0
    fields |= MAG_BITS if mag_body_gauss is not None else 0
    fields |= ABS_PRESSURE_BIT if pressure_pa is not None else 0
    fields |= TEMPERATURE_BIT if temperature_c is not None else 0
    return dialect.MAVLink_hil_sensor_message(
        usec(t_s),
        *acc,
        *gyro,
        *mag,
        (pressure_pa or 0.0) / 100.0,
        0.0,
        0.0,
        temperature_c or 0.0,
        fields,
        0,
    )


def samples_from_hil_sensor(msg, *, pressure_sensor: str = "pressure", gyro_sensor: str = "gyro", imu_sensor: str = "imu") -> list:
    """The fresh fields of a HIL_SENSOR as samples (pressure, gyro, IMU), measured at its time."""
    t = seconds(msg.time_usec)
    out = []
    fields = msg.fields_updated
    if fields & ABS_PRESSURE_BIT:
        out.append(PressureSample(t, float(msg.abs_pressure) * 100.0, pressure_sensor))
    if fields & GYRO_BITS == GYRO_BITS:
        out.append(GyroSample(t, np.array([msg.xgyro, msg.ygyro, msg.zgyro], dtype=np.float64), gyro_sensor))
    if fields & ACCEL_BITS == ACCEL_BITS:
        out.append(ImuSample(t, np.array([msg.xacc, msg.yacc, msg.zacc], dtype=np.float64), imu_sensor))
    return out


def mag_from_hil_sensor(msg) -> np.ndarray | None:
    """The magnetometer reading (gauss, body) if fresh."""
    if msg.fields_updated & MAG_BITS != MAG_BITS:
        return None
    return np.array([msg.xmag, msg.ymag, msg.zmag], dtype=np.float64)


# ------------------------------------------------------------------------------------------
# DVL and USBL


def vision_position_delta(sample: DvlSample, dt_s: float):
    """A DVL velocity as the displacement over ``dt_s`` (body axes); no lock → confidence 0."""
    if not dt_s > 0.0:
        raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
    delta = np.asarray(sample.velocity_body, dtype=np.float64) * dt_s
    return dialect.MAVLink_vision_position_delta_message(
        usec(sample.t), usec(dt_s), [0.0, 0.0, 0.0], list(delta), 100.0 if sample.valid else 0.0
    )


def dvl_from_vision_position_delta(msg, *, sensor: str = "dvl") -> DvlSample | None:
    """The DVL sample in a VISION_POSITION_DELTA (None if its time delta is not positive)."""
    if msg.time_delta_usec <= 0:
        return None
    dt = seconds(msg.time_delta_usec)
    velocity = np.asarray(msg.position_delta, dtype=np.float64) / dt
    return DvlSample(seconds(msg.time_usec), velocity, bool(msg.confidence > 0.0), sensor)


def vision_position_estimate(sample: UsblSample, sigma_m: np.ndarray | None = None):
    """A USBL fix in local NED; attitude NaN; the position variances in the covariance's
    upper triangle (x, y, z diagonal entries 0, 6, 11) when ``sigma_m`` is given (else NaN)."""
    covariance = [math.nan] * 21
    if sigma_m is not None:
        var = np.asarray(sigma_m, dtype=np.float64) ** 2
        covariance = [0.0] * 21
        covariance[0], covariance[6], covariance[11] = var
    x, y, z = (float(v) for v in sample.position_ned)
    return dialect.MAVLink_vision_position_estimate_message(usec(sample.t), x, y, z, math.nan, math.nan, math.nan, covariance, 0)


def usbl_from_vision_position_estimate(msg, *, sensor: str = "usbl") -> UsblSample:
    return UsblSample(seconds(msg.usec), np.array([msg.x, msg.y, msg.z], dtype=np.float64), sensor)


# ------------------------------------------------------------------------------------------
# GPS at the surface


@dataclass(frozen=True)
class Origin:
    """The local NED origin: latitude, longitude (deg) and altitude (m, above MSL)."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0

    def to_global(self, north_m: float, east_m: float) -> tuple[float, float]:
        lat = self.lat_deg + math.degrees(north_m / EARTH_RADIUS_M)
        lon = self.lon_deg + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg))))
        return lat, lon

    def to_local(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        north = math.radians(lat_deg - self.lat_deg) * EARTH_RADIUS_M
        east = math.radians(lon_deg - self.lon_deg) * EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg))
        return north, east


def hil_gps(sample: GpsSample, origin: Origin, *, eph_m: float = 2.5, satellites: int = 10):
    lat, lon = origin.to_global(*sample.north_east)
    return dialect.MAVLink_hil_gps_message(
        usec(sample.t),
        3,  # 3D fix
        int(round(lat * 1e7)),
        int(round(lon * 1e7)),
        int(round(origin.alt_m * 1000.0)),
        int(round(eph_m * 100.0)),
        65535,
        65535,
        0,
        0,
        0,
        65535,
        satellites,
        0,
        0,
    )


def gps_from_hil_gps(msg, origin: Origin, *, sensor: str = "gps") -> GpsSample | None:
    """The fix as local north/east (m) about ``origin``; None without a 2D or 3D fix."""
    if msg.fix_type < 2:
        return None
    north, east = origin.to_local(msg.lat * 1e-7, msg.lon * 1e-7)
    return GpsSample(seconds(msg.time_usec), np.array([north, east]), sensor)


# ------------------------------------------------------------------------------------------
# actuators


def hil_actuator_controls(t_s: float, commands_norm: np.ndarray, *, armed: bool, lockstep: bool = True):
    """Thruster commands in [-1, 1] on channels 1..n (n <= 16); the rest 0; NaN sent as 0."""
    values = commands_norm.tolist() if isinstance(commands_norm, np.ndarray) else list(commands_norm)
    if len(values) > 16 or (isinstance(commands_norm, np.ndarray) and commands_norm.ndim != 1):
        raise ValueError(f"at most 16 commands in one dimension, got shape {np.shape(commands_norm)}")
    controls = [0.0] * 16
    for i, v in enumerate(values):  # plain floats: this runs every control period
        controls[i] = (-1.0 if v < -1.0 else 1.0 if v > 1.0 else float(v)) if v == v else 0.0
    mode = dialect.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
    return dialect.MAVLink_hil_actuator_controls_message(usec(t_s), controls, mode, LOCKSTEP_FLAG if lockstep else 0)


@dataclass(frozen=True)
class ActuatorCommand:
    t: float
    commands_norm: np.ndarray  # (16,)
    armed: bool
    lockstep: bool


def actuator_command(msg) -> ActuatorCommand:
    """What a HIL_ACTUATOR_CONTROLS asks for; NaN or out-of-range controls become 0 or ±1."""
    controls = np.nan_to_num(np.asarray(msg.controls, dtype=np.float64), nan=0.0, posinf=1.0, neginf=-1.0)
    return ActuatorCommand(
        seconds(msg.time_usec),
        np.clip(controls, -1.0, 1.0),
        bool(msg.mode & dialect.MAV_MODE_FLAG_SAFETY_ARMED),
        bool(msg.flags & LOCKSTEP_FLAG),
    )
