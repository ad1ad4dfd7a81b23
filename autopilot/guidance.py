"""Reference generators for the autopilot's modes: holding a pose, moving to a target, and
flying a list of waypoints.

A step in the reference would ask the model-based law for an impulsive wrench; every move
here is a minimum-jerk (quintic) transit instead, s(u) = 10u³ − 15u⁴ + 6u⁵ for u = (t − t0)/T,
so position, velocity and acceleration are continuous. Its peak speed is 1.875 d/T, so the
duration T is chosen for the distance d (and the heading change) to peak at the configured
speed (and turn rate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopilot.mission import Waypoint
from autopilot.model.kinematics import ssa
from autopilot.reference import ReferenceSample

#: peak of ds/du for the quintic s(u)
_QUINTIC_PEAK = 1.875


def hold(eta_ned: np.ndarray) -> ReferenceSample:
    """Hold the pose ``eta_ned`` (6,): zero velocity and acceleration."""
    return ReferenceSample(np.array(eta_ned, dtype=np.float64), np.zeros(6), np.zeros(6))


@dataclass(frozen=True)
class Transit:
    """A minimum-jerk move of position (N, E, D) and heading from ``start`` to ``end`` (6,
    poses; roll and pitch held at the end's), starting at ``t0``."""

    start: np.ndarray
    end: np.ndarray
    t0: float
    duration_s: float

    def __post_init__(self) -> None:
        # the move itself, position and heading (roll and pitch are held): once, not per sample
        delta = self.end - self.start
        delta[3:5] = 0.0
        object.__setattr__(self, "_delta", delta)

    @classmethod
    def plan(cls, start: np.ndarray, end: np.ndarray, t0: float, *, speed_m_s: float, yaw_rate_rad_s: float, min_duration_s: float = 1.0) -> "Transit":
        start = np.array(start, dtype=np.float64)
        end = np.array(end, dtype=np.float64)
        end[5] = start[5] + ssa(end[5] - start[5])  # turn the short way
        distance = float(np.linalg.norm(end[0:3] - start[0:3]))
        turn = abs(end[5] - start[5])
        duration = max(_QUINTIC_PEAK * distance / speed_m_s, _QUINTIC_PEAK * turn / yaw_rate_rad_s, min_duration_s)
        return cls(start, end, float(t0), duration)

    def done(self, t: float) -> bool:
        return t >= self.t0 + self.duration_s

    def sample(self, t: float) -> ReferenceSample:
        T = self.duration_s
        u = min(max((t - self.t0) / T, 0.0), 1.0)
        s = u**3 * (10.0 + u * (-15.0 + 6.0 * u))
        ds = u**2 * (30.0 + u * (-60.0 + 30.0 * u)) / T
        dds = u * (60.0 + u * (-180.0 + 120.0 * u)) / (T * T)
        delta = self._delta
        eta = self.start + s * delta
        eta[3:5] = self.end[3:5]
        eta[5] = math.atan2(math.sin(eta[5]), math.cos(eta[5]))
        return ReferenceSample(eta, ds * delta, dds * delta)


class WaypointFollower:
    """Flies waypoints in order: a transit to each (heading the waypoint's, or along the
    track when it has none and the leg is longer than its acceptance radius), then a hold of ``hold_s`` once the vehicle
    is within the waypoint's acceptance radius and the transit is over; then the next. After
    the last it holds there. :meth:`sample` returns the reference and the waypoint just
    reached (or None)."""

    def __init__(self, waypoints: tuple[Waypoint, ...], start_eta: np.ndarray, t0: float, *, speed_m_s: float, yaw_rate_rad_s: float):
        if not waypoints:
            raise ValueError("a mission needs at least one waypoint")
        self.waypoints = waypoints
        self.index = 0
        self.finished = False
        self._speed = speed_m_s
        self._yaw_rate = yaw_rate_rad_s
        self._arrived_at: float | None = None
        self._transit = self._leg(np.array(start_eta, dtype=np.float64), t0)

    @property
    def current(self) -> Waypoint:
        return self.waypoints[self.index]

    def _leg(self, start: np.ndarray, t0: float) -> Transit:
        wp = self.current
        end = start.copy()
        end[0:3] = wp.position_ned_m
        end[3:5] = 0.0
        if wp.yaw_rad is not None:
            end[5] = wp.yaw_rad
        elif math.hypot(end[0] - start[0], end[1] - start[1]) > wp.acceptance_radius_m:
            end[5] = math.atan2(end[1] - start[1], end[0] - start[0])  # along the track
        return Transit.plan(start, end, t0, speed_m_s=self._speed, yaw_rate_rad_s=self._yaw_rate)

    def sample_ahead(self, t: float) -> ReferenceSample | None:
        """What :meth:`sample` gives at ``t`` while that does not depend on the pose (the
        leg's transit is not over, or the last waypoint is done with), changing nothing;
        None otherwise."""
        if not self.finished and self._transit.done(t):
            return None
        return self._transit.sample(t)

    def sample(self, t: float, eta_ned: np.ndarray) -> tuple[ReferenceSample, Waypoint | None]:
        reached = None
        if not self.finished and self._transit.done(t):
            wp = self.current
            if self._arrived_at is None and float(np.linalg.norm(np.asarray(eta_ned[0:3]) - wp.position_ned_m)) <= wp.acceptance_radius_m:
                self._arrived_at = t
                reached = wp
            if self._arrived_at is not None and t - self._arrived_at >= wp.hold_s:
                if self.index + 1 < len(self.waypoints):
                    self.index += 1
                    self._arrived_at = None
                    self._transit = self._leg(self._transit.end, t)
                else:
                    self.finished = True
        return self._transit.sample(t), reached
