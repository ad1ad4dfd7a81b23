"""Leader–follower formation: a follower's reference from the leader's position reports.

The leader broadcasts its own navigation estimate (:class:`LeaderReport`: position and
velocity in NED, heading, and the time they describe). A follower holds the newest report
it has heard and, at control time t, predicts the leader's pose by dead reckoning from it
(constant velocity; the heading turning at the rate seen between the last two reports),
for at most ``timeout_s``. Its slot is a fixed offset in the formation frame, the leader's
body axes turned by the leader's heading only (x ahead, y to the right, z down)::

    p_slot = p_L + R_z(psi_L) s,    psi_slot = psi_L
    p_slot' = v_L + r_L S R_z(psi_L) s,    p_slot'' = -r_L^2 R_z(psi_L) s (horizontal)

with s the slot (3,), r_L the leader's turn rate and S = [[0, -1], [1, 0]] acting on the
horizontal part. Roll and pitch are held level.

What the follower flies (:meth:`FormationReference.sample`), by its state:

- ``waiting``: no report yet: hold the pose of the first cycle;
- ``joining`` / ``rejoining``: the slot plus an offset that starts as the held pose's
  offset from the slot, d0, and shrinks to zero along a minimum-jerk profile s(u) over
  T = max(``rejoin_s``, 1.875 |d0| / ``rejoin_speed_m_s``): ``slot(t) + (1 - s) d0``. The
  follower closes on its slot at most ``rejoin_speed_m_s`` faster than the slot moves (1.875
  is the minimum-jerk profile's peak rate), so catching up on a leader that went on at
  speed asks no more of the thrusters than that margin; the reference starts at the held
  pose and moves with the slot from the first cycle;
- ``in-slot``: the slot;
- ``holding``: the newest report is older than ``timeout_s``: hold the pose the reference
  had at that moment (position and heading, velocity zero), and say so; when a fresh
  report comes, rejoin and say so.

Clocks: report stamps and control times are on one clock (the vehicles' clocks agree, as
a swarm's are synchronised before it dives; in SITL they are the simulated time).

Pure: no sockets, no wall clock. :meth:`FormationReference.at` takes the control time and
returns what to announce; :meth:`~FormationReference.sample` the reference at that time
(``AUTO``'s mode-relative time it is given is not used: the leader's track is on the
shared clock).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from autopilot.failsafes import Severity
from autopilot.guidance import hold
from autopilot.model.kinematics import ssa
from autopilot.reference import ReferenceSample

WAITING, JOINING, IN_SLOT, HOLDING, REJOINING = "waiting", "joining", "in-slot", "holding", "rejoining"


@dataclass(frozen=True)
class LeaderReport:
    """The leader's estimate at ``t`` (s): position (3,) NED m, velocity (3,) NED m/s,
    heading rad."""

    t: float
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    heading_rad: float


@dataclass(frozen=True)
class FormationSpec:
    """A follower's slot (3,) m in the formation frame, how long the leader may be silent
    before the follower holds (s), the shortest (re)join (s) and its closing speed (m/s)."""

    slot_m: np.ndarray
    timeout_s: float = 3.0
    rejoin_s: float = 10.0
    #: how much faster than its slot a (re)joining follower may close on it (m/s)
    rejoin_speed_m_s: float = 0.1
    #: the leader's turn rate estimated from two reports is clipped to this (rad/s)
    max_turn_rate_rad_s: float = math.radians(30.0)


def _quintic(u: float) -> tuple[float, float, float]:
    """s(u) = 10u³ − 15u⁴ + 6u⁵ on [0, 1] and its first two derivatives in u."""
    u = min(max(u, 0.0), 1.0)
    return u**3 * (10.0 + u * (-15.0 + 6.0 * u)), 30.0 * u**2 * (1.0 - u) ** 2, 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u)


def slot_reference(report: LeaderReport, turn_rate_rad_s: float, slot_m: np.ndarray, t: float) -> ReferenceSample:
    """The slot's pose, velocity and acceleration (each (6,), NED) at ``t``, the leader
    dead-reckoned from ``report``."""
    dt = t - report.t
    r = turn_rate_rad_s
    psi = report.heading_rad + r * dt
    c, s = math.cos(psi), math.sin(psi)
    offset = np.array([c * slot_m[0] - s * slot_m[1], s * slot_m[0] + c * slot_m[1]])
    turned = np.array([-offset[1], offset[0]])  # S R_z(psi) s
    eta = np.zeros(6)
    eta_dot = np.zeros(6)
    eta_ddot = np.zeros(6)
    eta[0:3] = report.position_ned_m + report.velocity_ned_m_s * dt
    eta[0:2] += offset
    eta[2] += slot_m[2]
    eta[5] = ssa(psi)
    eta_dot[0:3] = report.velocity_ned_m_s
    eta_dot[0:2] += r * turned
    eta_dot[5] = r
    eta_ddot[0:2] = -(r * r) * offset
    return ReferenceSample(eta, eta_dot, eta_ddot)


@dataclass
class FormationReference:
    """One follower's reference (a :class:`~autopilot.reference.Reference` for AUTO)."""

    spec: FormationSpec
    state: str = WAITING
    latest: LeaderReport | None = None
    turn_rate_rad_s: float = 0.0
    reports: int = 0
    stale_reports: int = 0
    _t: float | None = None
    _held: np.ndarray | None = None  # the pose held, (6,)
    _blend_t0: float = 0.0
    _blend_s: float = 0.0  # the (re)join's duration T
    _gap: np.ndarray | None = None  # d0: the held pose less the slot's, at the (re)join's start
    _last: ReferenceSample | None = field(default=None, repr=False)

    def heard(self, report: LeaderReport) -> None:
        """A report from the leader (kept if newer than the one held)."""
        if self.latest is not None and report.t <= self.latest.t:
            self.stale_reports += 1
            return
        if self.latest is not None:
            rate = ssa(report.heading_rad - self.latest.heading_rad) / (report.t - self.latest.t)
            self.turn_rate_rad_s = float(np.clip(rate, -self.spec.max_turn_rate_rad_s, self.spec.max_turn_rate_rad_s))
        self.latest = report
        self.reports += 1

    def at(self, t: float, own_eta_ned: np.ndarray) -> list[tuple[Severity, str]]:
        """Advance to control time ``t`` (the follower's estimated pose ``own_eta_ned``
        (6,)); what to announce."""
        said: list[tuple[Severity, str]] = []
        if self._held is None:
            self._held = np.array(own_eta_ned, dtype=np.float64)
            self._held[3:5] = 0.0
        fresh = self.latest is not None and t - self.latest.t <= self.spec.timeout_s
        if self.state == WAITING and fresh:
            self._start_blend(JOINING, t)
            said.append((Severity.INFO, "Formation: leader heard, joining the slot"))
        elif self.state in (JOINING, IN_SLOT, REJOINING) and not fresh:
            silent = t - self.latest.t
            self._held = (self._last.eta if self._last is not None else self._held).copy()
            self.state = HOLDING
            said.append((Severity.WARNING, f"Formation: leader silent {silent:.1f} s, holding position"))
        elif self.state == HOLDING and fresh:
            self._start_blend(REJOINING, t)
            said.append((Severity.NOTICE, "Formation: leader heard again, rejoining the slot"))
        if self.state in (JOINING, REJOINING) and t - self._blend_t0 >= self._blend_s - 1e-9:
            self.state = IN_SLOT
            said.append((Severity.INFO, "Formation: in the slot"))
        self._t = t
        self._last = self._sample(t)
        return said

    def _sample(self, t: float) -> ReferenceSample:
        if self.state in (WAITING, HOLDING):
            return hold(self._held)
        slot = slot_reference(self.latest, self.turn_rate_rad_s, np.asarray(self.spec.slot_m, dtype=np.float64), t)
        if self.state == IN_SLOT:
            return slot
        T = self._blend_s
        s, ds, dds = _quintic((t - self._blend_t0) / T)
        ds, dds = ds / T, dds / (T * T)
        eta = slot.eta + (1.0 - s) * self._gap
        eta[5] = ssa(eta[5])
        return ReferenceSample(eta, slot.eta_dot - ds * self._gap, slot.eta_ddot - dds * self._gap)

    def _start_blend(self, state: str, t: float) -> None:
        slot = slot_reference(self.latest, self.turn_rate_rad_s, np.asarray(self.spec.slot_m, dtype=np.float64), t)
        gap = self._held - slot.eta
        gap[5] = ssa(gap[5])
        self._gap = gap
        self._blend_s = max(self.spec.rejoin_s, 1.875 * float(np.linalg.norm(gap[0:3])) / self.spec.rejoin_speed_m_s)
        self.state, self._blend_t0 = state, t

    @property
    def rejoin_duration_s(self) -> float:
        """How long the latest (re)join takes (s)."""
        return self._blend_s

    def sample(self, _mode_t: float) -> ReferenceSample:
        """The reference at the control time of the latest :meth:`at` (see the module's
        docstring for why AUTO's mode-relative time is not used)."""
        if self._last is None:
            raise RuntimeError("FormationReference.sample before at(): the pilot advances it every cycle")
        return self._last
