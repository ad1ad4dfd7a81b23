"""Mission waypoints: what the autopilot flies, independent of how they were uploaded.

A mission is a tuple of :class:`Waypoint` in the local NED frame about the vehicle's origin
(north, east, down in metres; down is depth, positive under water). The MAVLink mission
protocol (``drivers.mavlink.mission_protocol``) builds them from uploaded mission items; this
module knows nothing of MAVLink, frames of the ground station or the wire.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Integral, Real

from autopilot.errors import ConfigError

DEFAULT_ACCEPTANCE_RADIUS_M = 0.5


def _real(value, key: str) -> float:
    # bool is an int, and an int is a Real: a flag passed where a number belongs is a mistake
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ConfigError(f"must be a number, got {value!r}", key=key)
    number = float(value)
    if not math.isfinite(number):
        raise ConfigError(f"must be finite, got {value!r}", key=key)
    return number


@dataclass(frozen=True)
class Waypoint:
    """One place to go to and, optionally, to stay at.

    Attributes
    ----------
    position_ned_m : (north, east, down), m, local NED about the origin; down is depth
        (positive under water, negative above the surface: the guidance decides what to do
        with a point it cannot reach).
    hold_s : time to stay once within the acceptance radius, s, >= 0.
    acceptance_radius_m : distance at which the waypoint counts as reached, m, > 0.
    yaw_rad : heading to hold at the waypoint, rad (NED, from north, clockwise); None keeps
        the heading the guidance chooses (along the track).
    seq : the mission item this waypoint came from (MAVLink sequence number), >= 0.
    """

    position_ned_m: tuple[float, float, float]
    hold_s: float = 0.0
    acceptance_radius_m: float = DEFAULT_ACCEPTANCE_RADIUS_M
    yaw_rad: float | None = None
    seq: int = 0

    def __post_init__(self) -> None:
        try:
            coords = tuple(self.position_ned_m)
        except TypeError:
            raise ConfigError(f"must be (north, east, down), got {self.position_ned_m!r}", key="position_ned_m") from None
        if len(coords) != 3:
            raise ConfigError(f"must be (north, east, down), got {len(coords)} values", key="position_ned_m")
        position = tuple(_real(v, f"position_ned_m[{i}]") for i, v in enumerate(coords))
        hold = _real(self.hold_s, "hold_s")
        if hold < 0.0:
            raise ConfigError(f"must be >= 0 s, got {hold!r}", key="hold_s")
        radius = _real(self.acceptance_radius_m, "acceptance_radius_m")
        if radius <= 0.0:
            raise ConfigError(f"must be > 0 m, got {radius!r}", key="acceptance_radius_m")
        yaw = None if self.yaw_rad is None else _real(self.yaw_rad, "yaw_rad")
        if isinstance(self.seq, bool) or not isinstance(self.seq, Integral) or self.seq < 0:
            raise ConfigError(f"must be an integer >= 0, got {self.seq!r}", key="seq")
        # normalised in place (frozen): callers may pass ints, lists or numpy scalars
        object.__setattr__(self, "position_ned_m", position)
        object.__setattr__(self, "hold_s", hold)
        object.__setattr__(self, "acceptance_radius_m", radius)
        object.__setattr__(self, "yaw_rad", yaw)
        object.__setattr__(self, "seq", int(self.seq))

    @property
    def depth_m(self) -> float:
        """Depth below the surface, m (the down coordinate)."""
        return self.position_ned_m[2]
