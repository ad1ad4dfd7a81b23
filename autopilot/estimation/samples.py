"""Sensor samples: what a driver hands the estimator, each stamped with the time it was
*measured* (s, on the autopilot's clock), not the time it arrived.

Units are SI and radians, frames as in DESIGN.md §1: attitude as ZYX Euler angles of
body (FRD) in NED, rates and velocities in body, positions in NED about the local origin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PressureSample:
    """Absolute pressure (Pa) of a depth sensor (a Bar30 on a BlueROV2)."""

    t: float
    pressure_pa: float
    sensor: str = "pressure"


@dataclass(frozen=True)
class AttitudeSample:
    """Roll, pitch and heading (rad) from an AHRS."""

    t: float
    rpy_rad: np.ndarray  # (3,)
    sensor: str = "ahrs"


@dataclass(frozen=True)
class GyroSample:
    """Body rates [p, q, r] (rad/s)."""

    t: float
    rates_body: np.ndarray  # (3,)
    sensor: str = "gyro"


@dataclass(frozen=True)
class ImuSample:
    """Specific force in body (m/s²), what an accelerometer measures."""

    t: float
    specific_force_body: np.ndarray  # (3,)
    sensor: str = "imu"


@dataclass(frozen=True)
class DvlSample:
    """Body velocity over the seabed [u, v, w] (m/s); ``valid`` is the bottom lock."""

    t: float
    velocity_body: np.ndarray  # (3,)
    valid: bool = True
    sensor: str = "dvl"


@dataclass(frozen=True)
class UsblSample:
    """Position fix in NED (m) from a USBL (or any acoustic positioning system)."""

    t: float
    position_ned: np.ndarray  # (3,)
    sensor: str = "usbl"


@dataclass(frozen=True)
class GpsSample:
    """Horizontal position [north, east] (m) about the local origin, only at the surface."""

    t: float
    north_east: np.ndarray  # (2,)
    sensor: str = "gps"


Sample = PressureSample | AttitudeSample | GyroSample | ImuSample | DvlSample | UsblSample | GpsSample
