"""The autopilot loop: estimator → mode's reference → law → allocator → command codec, with
arming, modes and failsafes. Pure: no sockets, no clock; every call takes its time.

One :class:`Autopilot` serves the in-process closed loop (``auvbridge compare``), the
autopilot process of the MAVLink SITL (``auvbridge pilot``) and, later, the vehicle. Per
control period the caller pushes the sensor samples that arrived (:meth:`Autopilot.push`)
and calls :meth:`Autopilot.cycle`; what it returns is what goes to the thrusters.

Modes carry ArduSub's custom mode numbers, so ground stations name them:

========== == ====================================================================
MANUAL     19 pilot sticks → body wrench through the allocator; no law
STABILIZE   0 roll, pitch level and heading held by the law; sticks for the rest
ALT_HOLD    2 depth and heading held (the sticks move the targets), attitude level
AUTO        3 the uploaded mission, or a built-in trajectory (``AUTO_TRAJ``)
GUIDED      4 move to the ground station's target (minimum-jerk transit)
SURFACE     9 rise to the surface at ``SURF_SPEED``, heading held
POSHOLD    16 hold the pose the mode was entered at
========== == ====================================================================

The law controls, in each mode, the mode's axes among those the vehicle can control
(``axes``); wrench components of the other axes come from the sticks. Disarmed, the
thrusters get neutral commands.

Failsafes, each latched (it stays active, reported and refusing re-entry, until its cause
has cleared and the operator disarms or picks a mode) and announced as an event:

- ground-station heartbeat lost for ``FS_GCS_TIMEOUT`` while armed → ``FS_GCS_ENABLE``
  (ArduSub's values: 0 off, 1 warn, 2 disarm, 3 depth hold, 4 surface);
- estimator unhealthy → ``FS_EKF_ACTION`` (0 off, 1 warn, 2 disarm, 3 hold, 4 surface);
- a sensor a mode depends on has timed out: that mode is refused, and if it is the active
  one the loop falls back to the best mode still available (ALT_HOLD, else MANUAL with the
  sticks centred: zero thrust).

The ground-station heartbeat is timed on the clock of the ground-station link (the wall
clock, where a person is), passed in as ``link_t``; everything else on the control time.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from autopilot.allocation import Allocator, ThrusterLayout
from autopilot.allocation.commands import CommandCodec, ThrusterCommands
from autopilot.control import VehicleState
from autopilot.control.base import AXES, ControlLaw
from autopilot.control.gains import MatchedDynamics
from autopilot.estimation import Health, NavigationFilter
from autopilot.estimation.filter import Estimate
from autopilot.guidance import Transit, WaypointFollower, hold
from autopilot.mission import Waypoint
from autopilot.params import ParamDef, Params
from autopilot.reference import Reference, ReferenceSample, SeedPath1, SeedPath2
from autopilot.linalg import all_finite


class Mode(enum.IntEnum):
    """ArduSub's custom mode numbers (``HEARTBEAT.custom_mode``)."""

    STABILIZE = 0
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    SURFACE = 9
    POSHOLD = 16
    MANUAL = 19


_ATTITUDE = ("phi", "theta", "psi")
MODE_AXES: dict[Mode, tuple[str, ...]] = {
    Mode.MANUAL: (),
    Mode.STABILIZE: _ATTITUDE,
    Mode.ALT_HOLD: ("z",) + _ATTITUDE,
    Mode.SURFACE: ("z",) + _ATTITUDE,
    Mode.POSHOLD: AXES,
    Mode.GUIDED: AXES,
    Mode.AUTO: AXES,
}
#: what each mode needs from the estimator: depth, attitude, horizontal position
MODE_NEEDS: dict[Mode, frozenset[str]] = {
    Mode.MANUAL: frozenset(),
    Mode.STABILIZE: frozenset({"attitude"}),
    Mode.ALT_HOLD: frozenset({"attitude", "depth"}),
    Mode.SURFACE: frozenset({"attitude", "depth"}),
    Mode.POSHOLD: frozenset({"attitude", "depth", "position"}),
    Mode.GUIDED: frozenset({"attitude", "depth", "position"}),
    Mode.AUTO: frozenset({"attitude", "depth", "position"}),
}
#: which sensor kinds keep each capability alive
_CAPABILITY_KINDS = {"depth": ("pressure",), "attitude": ("ahrs",)}

_STICK_MODES = frozenset({Mode.MANUAL, Mode.STABILIZE, Mode.ALT_HOLD})

#: FS_GCS_ENABLE / FS_EKF_ACTION values
FS_OFF, FS_WARN, FS_DISARM, FS_HOLD, FS_SURFACE = 0, 1, 2, 3, 4
#: AUTO_TRAJ values
AUTO_MISSION, AUTO_CONFIGURED, AUTO_SEED_PATH1, AUTO_SEED_PATH2 = 0, 1, 2, 3

_GAIN_AXES = ("X", "Y", "Z", "ROLL", "PITCH", "YAW")


class Severity(enum.IntEnum):
    """MAVLink's MAV_SEVERITY numbers."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6


@dataclass(frozen=True)
class Event:
    """Something the operator is told (STATUSTEXT) and the log keeps."""

    t: float
    severity: Severity
    text: str


@dataclass(frozen=True)
class ManualInput:
    """Pilot sticks, each in [-1, 1]: surge (forward), sway (right), heave (down), yaw (right)."""

    surge: float = 0.0
    sway: float = 0.0
    heave: float = 0.0
    yaw: float = 0.0

    def clipped(self) -> "ManualInput":
        def c(v: float) -> float:
            return min(max(v, -1.0), 1.0) if math.isfinite(v) else 0.0

        return ManualInput(c(self.surge), c(self.sway), c(self.heave), c(self.yaw))


_CENTRED = ManualInput()


@dataclass(frozen=True)
class Actuation:
    """The autopilot's half of the actuator chain: allocator and command codec."""

    layout: ThrusterLayout
    allocator: Allocator
    codec: CommandCodec


@dataclass(frozen=True)
class CycleOutput:
    """One control period's result. ``tau_body`` is the wrench the mode asked for,
    ``tau_commanded`` the wrench of the commands sent (after allocation, slew and range
    limits; what the estimator predicts with); ``commands`` is None with ideal actuators."""

    t: float
    mode: Mode
    armed: bool
    state: VehicleState
    estimate: Estimate | None
    reference: ReferenceSample
    tau_body: np.ndarray
    tau_commanded: np.ndarray
    commands: ThrusterCommands | None
    saturated: np.ndarray | None
    events: tuple[Event, ...]
    reached: tuple[int, ...] = ()  # mission items (seq) reached this period


#: builds a law: (name, axes, matched dynamics) → law
LawFactory = Callable[[str, tuple[str, ...], MatchedDynamics], ControlLaw]


def autopilot_params(
    laws: Sequence[str],
    axes: Sequence[str],
    dynamics: MatchedDynamics,
    *,
    manual_max: np.ndarray,
    auto_default: int = AUTO_MISSION,
) -> list[ParamDef]:
    """The parameters a ground station sees: law and gains, guidance limits, failsafes."""
    defs = [
        ParamDef("CTL_LAW", 0, 0, len(laws) - 1, integer=True, description="control law: " + ", ".join(f"{i} {n}" for i, n in enumerate(laws))),
    ]
    for i, axis in enumerate(_GAIN_AXES):
        if AXES[i] not in axes:
            continue
        defs.append(ParamDef(f"CTL_WN_{axis}", float(dynamics.natural_frequency_rad_s[i]), 0.01, 20.0, unit="rad/s", description=f"closed-loop natural frequency, {AXES[i]}"))
        defs.append(ParamDef(f"CTL_ZETA_{axis}", float(dynamics.damping_ratio[i]), 0.05, 5.0, description=f"closed-loop damping ratio, {AXES[i]}"))
    defs += [
        ParamDef("WP_SPEED", 0.5, 0.05, 5.0, unit="m/s", description="peak speed of guided and mission transits"),
        ParamDef("WP_YAW_RATE", 20.0, 1.0, 180.0, unit="deg/s", description="peak turn rate of transits"),
        ParamDef("SURF_SPEED", 0.25, 0.05, 2.0, unit="m/s", description="ascent speed in SURFACE"),
        ParamDef("PILOT_SPEED", 0.5, 0.05, 2.0, unit="m/s", description="depth rate at full heave stick in ALT_HOLD"),
        ParamDef("PILOT_GAIN", 0.5, 0.1, 1.0, description="fraction of MAN_MAX_* at full stick"),
        ParamDef("MAN_MAX_X", float(manual_max[0]), 0.0, 1e4, unit="N", description="surge force at full stick and gain 1"),
        ParamDef("MAN_MAX_Y", float(manual_max[1]), 0.0, 1e4, unit="N", description="sway force at full stick and gain 1"),
        ParamDef("MAN_MAX_Z", float(manual_max[2]), 0.0, 1e4, unit="N", description="heave force at full stick and gain 1"),
        ParamDef("MAN_MAX_N", float(manual_max[5]), 0.0, 1e4, unit="N m", description="yaw moment at full stick and gain 1"),
        ParamDef("AUTO_TRAJ", auto_default, 0, 3, integer=True, description="AUTO flies: 0 mission, 1 configured trajectory, 2 seed path 1, 3 seed path 2"),
        ParamDef("FS_GCS_ENABLE", FS_SURFACE, 0, 4, integer=True, description="GCS heartbeat lost: 0 off, 1 warn, 2 disarm, 3 depth hold, 4 surface"),
        ParamDef("FS_GCS_TIMEOUT", 5.0, 0.5, 120.0, unit="s", description="GCS heartbeat timeout"),
        ParamDef("FS_EKF_ACTION", FS_SURFACE, 0, 4, integer=True, description="estimator unhealthy: 0 off, 1 warn, 2 disarm, 3 hold, 4 surface"),
        ParamDef("ARMING_CHECK", 1, 0, 1, integer=True, description="1: refuse to arm on an unhealthy estimate, a silent sensor or ESC, an active failsafe"),
        ParamDef("FENCE_DEPTH_MAX", 100.0, 0.0, 11000.0, unit="m", description="deepest target a ground station may set"),
        ParamDef("FENCE_BOX", 500.0, 1.0, 1e5, unit="m", description="targets within this many metres north and east of the origin"),
        ParamDef("FENCE_ACTION", 0, 0, 1, integer=True, description="a target outside the fence: 0 refuse, 1 clamp to it"),
    ]
    return defs


@dataclass
class _Failsafe:
    active: bool = False
    cause_present: bool = False


@dataclass
class _ModeState:
    """What the active mode keeps between cycles."""

    entered_t: float | None = None
    hold_eta: np.ndarray | None = None
    transit: Transit | None = None
    follower: WaypointFollower | None = None
    trajectory: Reference | None = None
    last_t: float | None = None


class Autopilot:
    """The loop for one vehicle. ``navigation`` None feeds the law the state given to
    :meth:`cycle` (truth, for comparison runs); ``actuation`` None sends the wrench as it is
    (ideal actuators)."""

    def __init__(
        self,
        *,
        laws: Sequence[str],
        law_factory: LawFactory,
        axes: Sequence[str],
        dynamics: MatchedDynamics,
        step_s: float,
        navigation: NavigationFilter | None = None,
        actuation: Actuation | None = None,
        trajectory: Reference | None = None,
        params: Params | None = None,
        manual_max: np.ndarray | None = None,
    ):
        self.laws = tuple(laws)
        self.axes = tuple(a for a in AXES if a in axes)
        self._law_factory = law_factory
        self.step_s = float(step_s)
        self.navigation = navigation
        self.actuation = actuation
        self.trajectory = trajectory
        manual = np.full(6, 50.0) if manual_max is None else np.asarray(manual_max, dtype=np.float64)
        self.params = params or Params(
            autopilot_params(self.laws, self.axes, dynamics, manual_max=manual, auto_default=AUTO_CONFIGURED if trajectory is not None else AUTO_MISSION)
        )
        self._base_dynamics = dynamics
        self._law_cache: dict[tuple[str, tuple[str, ...]], ControlLaw] = {}
        self._law_memory: dict[tuple[str, tuple[str, ...]], object] = {}
        self._params_revision = -1
        self.mode = Mode.MANUAL
        self.armed = False
        self.manual = ManualInput()
        self.mission: tuple[Waypoint, ...] = ()
        self.mission_current = 0  # index into self.mission of the waypoint being flown
        self._mode_state = _ModeState()
        self._codec_memory = actuation.codec.initial_memory() if actuation is not None else None
        self.failsafes: dict[str, _Failsafe] = {"gcs": _Failsafe(), "ekf": _Failsafe(), "sensors": _Failsafe(), "watchdog": _Failsafe()}
        self._gcs_last_heartbeat: float | None = None
        self._pending: list[Event] = []
        self._reached: list[int] = []
        self.events: list[Event] = []
        self.t: float | None = None
        self.last: CycleOutput | None = None
        self._capabilities = frozenset({"attitude", "depth", "position"})
        self._mode_axes = {mode: tuple(a for a in axes_ if a in self.axes) for mode, axes_ in MODE_AXES.items()}
        self._capability_sensors = {}
        if navigation is not None:
            for capability, kinds in _CAPABILITY_KINDS.items():
                self._capability_sensors[capability] = [s.name for s in navigation.config.sensors if s.kind in kinds]
        self.guided_target: np.ndarray | None = None
        #: more pre-arm checks from the edges (an ESC that is silent): each returns why not, or None
        self.arming_checks: list[Callable[[], str | None]] = []

    # ----------------------------------------------------------------------------------
    # operator commands (from a ground station, or a scripted run)

    def _announce(self, t: float, severity: Severity, text: str) -> None:
        event = Event(t, severity, text)
        self._pending.append(event)
        self.events.append(event)

    def _now(self) -> float:
        return 0.0 if self.t is None else self.t

    def arm(self, *, force: bool = False) -> tuple[bool, str]:
        """Arm; refused (with the reason) when the estimate is unhealthy or the mode's
        sensors are missing, unless ``force``."""
        if self.armed:
            return True, "already armed"
        if not force and self.params["ARMING_CHECK"] >= 1:
            for check in self.arming_checks:
                reason = check()
                if reason:
                    return False, reason
            missing = MODE_NEEDS[self.mode] - self._capabilities
            if missing:
                return False, f"arming refused: no {', '.join(sorted(missing))} for {self.mode.name}"
            if self.last is not None and self.last.estimate is not None and self.last.estimate.health == Health.UNHEALTHY:
                return False, "arming refused: estimator unhealthy"
            active = self.failsafe_active()
            if active:
                return False, f"arming refused: failsafe {', '.join(active)} active"
        self.armed = True
        self._fresh_mode_state()
        self._announce(self._now(), Severity.INFO, "Armed" + (" (forced)" if force else ""))
        return True, "armed"

    def disarm(self) -> tuple[bool, str]:
        if self.armed:
            self.armed = False
            self._announce(self._now(), Severity.INFO, "Disarmed")
        for failsafe in self.failsafes.values():  # the operator has taken over: unlatch
            if not failsafe.cause_present:
                failsafe.active = False
        return True, "disarmed"

    def set_mode(self, mode: int) -> tuple[bool, str]:
        """Change mode (an ArduSub mode number); refused for unknown modes and for modes
        whose sensors are missing."""
        try:
            new = Mode(int(mode))
        except ValueError:
            return False, f"unknown mode {mode}"
        missing = MODE_NEEDS[new] - self._capabilities
        if missing:
            return False, f"{new.name} refused: no {', '.join(sorted(missing))}"
        if new == Mode.AUTO and self._auto_source() == AUTO_MISSION and not self.mission:
            return False, "AUTO refused: no mission"
        for failsafe in self.failsafes.values():
            if not failsafe.cause_present:
                failsafe.active = False
        self._switch(new, "operator")
        return True, new.name

    def _switch(self, mode: Mode, why: str) -> None:
        changed = mode != self.mode
        self.mode = mode
        self._fresh_mode_state()
        if changed:
            self._announce(self._now(), Severity.INFO, f"Mode {mode.name}" + ("" if why == "operator" else f" ({why})"))

    def set_manual(self, manual: ManualInput) -> None:
        self.manual = manual.clipped()

    def fence(self, position_ned_m: np.ndarray) -> tuple[np.ndarray | None, str]:
        """A target against the fence (``FENCE_DEPTH_MAX``, ``FENCE_BOX``): the target to fly
        (clamped when ``FENCE_ACTION`` = 1) or None, and why."""
        p = np.array(position_ned_m, dtype=np.float64)
        box, deepest = self.params["FENCE_BOX"], self.params["FENCE_DEPTH_MAX"]
        outside = []
        if abs(p[0]) > box or abs(p[1]) > box:
            outside.append(f"more than {box:g} m from the origin")
        if p[2] > deepest:
            outside.append(f"deeper than {deepest:g} m")
        if not outside:
            return p, ""
        if int(self.params["FENCE_ACTION"]) == 1:
            p[0:2] = np.clip(p[0:2], -box, box)
            p[2] = min(p[2], deepest)
            return p, "clamped to the fence: " + ", ".join(outside)
        return None, "target outside the fence: " + ", ".join(outside)

    def set_guided_target(self, position_ned_m: np.ndarray, yaw_rad: float | None = None) -> tuple[bool, str]:
        """A GUIDED target (NED, m; heading rad or None to keep); only in GUIDED, and only
        inside the fence (or clamped to it)."""
        p = np.asarray(position_ned_m, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)) or (yaw_rad is not None and not math.isfinite(yaw_rad)):
            return False, "guided target not finite"
        if self.mode != Mode.GUIDED:
            return False, "not in GUIDED"
        p, fenced = self.fence(p)
        if p is None:
            return False, fenced
        target = self._reference_pose()
        target[0:3] = p
        target[3:5] = 0.0
        if yaw_rad is not None:
            target[5] = yaw_rad
        self.guided_target = target
        self._mode_state.transit = self._plan(self._reference_pose(), target, self._now())
        return True, fenced or "target set"

    def set_mission(self, waypoints: Sequence[Waypoint]) -> None:
        self.mission = tuple(waypoints)
        self.mission_current = 0
        if self.mode == Mode.AUTO and self._auto_source() == AUTO_MISSION:
            self._fresh_mode_state()

    def watchdog_tripped(self, stalled_s: float) -> None:
        """The control loop stood still for ``stalled_s`` while armed (the watchdog has sent
        neutral commands meanwhile): disarm, latch and say so. The operator re-arms."""
        failsafe = self.failsafes["watchdog"]
        failsafe.active = True
        self.armed = False
        self._announce(self._now(), Severity.CRITICAL, f"Failsafe watchdog: control loop stalled {stalled_s:.2f} s: disarmed")

    def gcs_heartbeat(self, link_t: float) -> None:
        """A heartbeat from the ground station arrived at ``link_t`` (link clock, s)."""
        self._gcs_last_heartbeat = link_t

    # ----------------------------------------------------------------------------------
    # the loop

    def push(self, samples, arrived_t: float | None = None) -> None:
        """Sensor samples that arrived (by ``arrived_t``, control time) since the last cycle."""
        if self.navigation is None:
            return
        for sample in samples:
            self.navigation.push(sample, arrived_t)

    def cycle(self, t: float, *, state: VehicleState | None = None, link_t: float | None = None) -> CycleOutput:
        """One control period at time ``t``: estimate, failsafes, reference, law, commands.
        ``state`` is the state to fly on when there is no estimator; ``link_t`` the
        ground-station link's clock (for its heartbeat failsafe)."""
        self.t = t
        self._apply_params()
        if self.navigation is not None:
            estimate = self.navigation.advance(t)
            state = VehicleState(estimate.eta_ned, estimate.nu_body)
            self._update_capabilities(estimate)
        else:
            estimate = None
            if state is None:
                raise ValueError("without an estimator, cycle() needs the state")
        self._state = state
        self._check_failsafes(t, estimate, link_t)
        reference, tau = self._wrench(t, state)
        commands = saturated = None
        if not self.armed:
            tau = np.zeros(6)
        if self.actuation is None:
            tau_commanded = tau
        else:
            if self.armed:
                allocation = self.actuation.allocator.allocate(tau)
                commands, self._codec_memory = self.actuation.codec.encode(allocation.forces_n, self.step_s, self._codec_memory)
                saturated = allocation.saturated
            else:
                commands = self.actuation.codec.neutral_commands()
                self._codec_memory = self.actuation.codec.initial_memory()
                saturated = np.zeros(self.actuation.layout.n, dtype=bool)
            tau_commanded = self.actuation.layout.B @ commands.forces_n
        if self.navigation is not None:
            self.navigation.set_input(t, tau_commanded)
        events, self._pending = tuple(self._pending), []
        reached, self._reached = tuple(self._reached), []
        self.last = CycleOutput(t, self.mode, self.armed, state, estimate, reference, tau, tau_commanded, commands, saturated, events, reached)
        return self.last

    # ----------------------------------------------------------------------------------
    # laws and parameters

    def _apply_params(self) -> None:
        if self.params.revision == self._params_revision:
            return
        self._params_revision = self.params.revision
        self._law_cache.clear()
        self._law_memory.clear()

    @property
    def law_name(self) -> str:
        return self.laws[int(self.params["CTL_LAW"])]

    def dynamics(self) -> MatchedDynamics:
        omega = self._base_dynamics.natural_frequency_rad_s.copy()
        zeta = self._base_dynamics.damping_ratio.copy()
        for i, axis in enumerate(_GAIN_AXES):
            if f"CTL_WN_{axis}" in self.params:
                omega[i] = self.params[f"CTL_WN_{axis}"]
                zeta[i] = self.params[f"CTL_ZETA_{axis}"]
        return MatchedDynamics(omega, zeta)

    def law(self, axes: tuple[str, ...]) -> tuple[ControlLaw, tuple[str, tuple[str, ...]]]:
        key = (self.law_name, axes)
        if key not in self._law_cache:
            law = self._law_factory(self.law_name, axes, self.dynamics())
            self._law_cache[key] = law
            self._law_memory[key] = law.initial_memory()
        return self._law_cache[key], key

    # ----------------------------------------------------------------------------------
    # modes

    def _plan(self, start: np.ndarray, end: np.ndarray, t0: float) -> Transit:
        return Transit.plan(start, end, t0, speed_m_s=self.params["WP_SPEED"], yaw_rate_rad_s=math.radians(self.params["WP_YAW_RATE"]))

    def _reference_pose(self) -> np.ndarray:
        """Where the reference is now (the estimate before the first cycle of a mode)."""
        if self.last is not None and self.last.mode == self.mode and self._mode_state.entered_t is not None and self.last.armed:
            return self.last.reference.eta.copy()
        return self._level(getattr(self, "_state", VehicleState(np.zeros(6), np.zeros(6))).eta_ned)

    @staticmethod
    def _level(eta: np.ndarray) -> np.ndarray:
        pose = np.array(eta, dtype=np.float64)
        pose[3:5] = 0.0
        return pose

    def _auto_source(self) -> int:
        return int(self.params["AUTO_TRAJ"])

    def _fresh_mode_state(self) -> None:
        """Fresh mode state; the mode's targets are taken at its first cycle."""
        self._mode_state = _ModeState()
        self.guided_target = None

    def _first_cycle(self, mode: Mode, t: float, eta: np.ndarray) -> None:
        ms = self._mode_state
        ms.entered_t = t
        ms.hold_eta = self._level(eta)
        if mode == Mode.SURFACE:
            end = ms.hold_eta.copy()
            end[2] = 0.0
            ms.transit = Transit.plan(ms.hold_eta, end, t, speed_m_s=self.params["SURF_SPEED"], yaw_rate_rad_s=1.0)
        elif mode == Mode.AUTO:
            source = self._auto_source()
            if source == AUTO_MISSION:
                if self.mission:
                    self.mission_current = 0
                    ms.follower = WaypointFollower(
                        self.mission, ms.hold_eta, t, speed_m_s=self.params["WP_SPEED"], yaw_rate_rad_s=math.radians(self.params["WP_YAW_RATE"])
                    )
            else:
                ms.trajectory = {AUTO_CONFIGURED: self.trajectory, AUTO_SEED_PATH1: SeedPath1(), AUTO_SEED_PATH2: SeedPath2()}[source]
                if ms.trajectory is None:
                    ms.trajectory = SeedPath1()

    def _wrench(self, t: float, state: VehicleState) -> tuple[ReferenceSample, np.ndarray]:
        """The mode's reference and the wrench for it (law on the mode's axes + sticks)."""
        eta, nu = state
        mode = self.mode
        ms = self._mode_state
        if ms.entered_t is None:
            self._first_cycle(mode, t, eta)
        dt = 0.0 if ms.last_t is None else t - ms.last_t
        ms.last_t = t
        sticks = self.manual if mode in _STICK_MODES else _CENTRED
        if mode == Mode.AUTO and ms.trajectory is not None:  # the hot path of a mission run
            reference = ms.trajectory.sample(t - ms.entered_t)
        elif mode in (Mode.STABILIZE, Mode.ALT_HOLD):
            free = self._level(eta)
            # the sticks move the held heading (and depth in ALT_HOLD)
            target = ms.hold_eta
            rate = np.zeros(6)
            rate[5] = sticks.yaw * math.radians(self.params["WP_YAW_RATE"])
            if mode == Mode.ALT_HOLD:
                rate[2] = sticks.heave * self.params["PILOT_SPEED"]
                sticks = ManualInput(sticks.surge, sticks.sway, 0.0, 0.0)
            else:
                sticks = ManualInput(sticks.surge, sticks.sway, sticks.heave, 0.0)
            target += rate * dt
            target[2] = max(target[2], 0.0)
            target[5] = math.atan2(math.sin(target[5]), math.cos(target[5]))
            pose = free.copy()
            pose[2], pose[5] = (target[2] if mode == Mode.ALT_HOLD else eta[2]), target[5]
            reference = ReferenceSample(pose, rate, np.zeros(6))
        elif mode == Mode.POSHOLD:
            reference = hold(ms.hold_eta)
        elif mode in (Mode.GUIDED, Mode.SURFACE):
            reference = ms.transit.sample(t) if ms.transit is not None else hold(ms.hold_eta)
        elif mode == Mode.AUTO:
            if ms.follower is not None:
                reference, reached = ms.follower.sample(t, eta)
                if reached is not None:
                    self._announce(t, Severity.INFO, f"Reached waypoint #{reached.seq}")
                    self._reached.append(reached.seq)
                self.mission_current = ms.follower.index
            else:
                reference = hold(ms.hold_eta)
        else:  # MANUAL
            reference = hold(self._level(eta))
        axes = self._mode_axes[mode]
        if axes:
            law, key = self.law(axes)
            out = law.compute(t, state, reference, self._law_memory[key])
            self._law_memory[key] = out.memory
            tau = out.tau_body
        else:
            tau = np.zeros(6)
        if mode in _STICK_MODES:
            tau = np.array(tau, dtype=np.float64)
            gain = self.params["PILOT_GAIN"]
            scale = np.array([self.params["MAN_MAX_X"], self.params["MAN_MAX_Y"], self.params["MAN_MAX_Z"], self.params["MAN_MAX_N"]])
            tau[[0, 1, 2, 5]] += gain * scale * np.array([sticks.surge, sticks.sway, sticks.heave, sticks.yaw])
        return reference, tau

    # ----------------------------------------------------------------------------------
    # failsafes

    def _update_capabilities(self, estimate: Estimate) -> None:
        nav = self.navigation
        caps = set()
        counters = nav.counters
        for capability, sensors in self._capability_sensors.items():
            if sensors and any(not counters[name].stale for name in sensors):
                caps.add(capability)
        P = estimate.P
        finite = all_finite(estimate.horizon_x) and all_finite(P)
        if finite and math.sqrt(max(P[0, 0], P[1, 1])) <= nav.config.position_sigma_degraded_m:
            caps.add("position")
        if not finite:
            caps.clear()
        self._capabilities = frozenset(caps)

    @property
    def capabilities(self) -> frozenset[str]:
        return self._capabilities

    def _fallback(self) -> Mode:
        if MODE_NEEDS[Mode.ALT_HOLD] <= self._capabilities:
            return Mode.ALT_HOLD
        return Mode.MANUAL

    def _act(self, t: float, name: str, action: int, what: str) -> None:
        failsafe = self.failsafes[name]
        failsafe.active = True
        if action == FS_DISARM:
            verb = "disarming"
        elif action == FS_HOLD:
            verb = "holding depth"
        elif action == FS_SURFACE:
            verb = "surfacing"
        else:
            verb = "warning only"
        if action in (FS_HOLD, FS_SURFACE):
            wanted = Mode.ALT_HOLD if action == FS_HOLD else Mode.SURFACE
            if not MODE_NEEDS[wanted] <= self._capabilities:
                wanted = self._fallback()
                verb = f"{verb} impossible, {wanted.name}" + (" with no thrust" if wanted == Mode.MANUAL else "")
                if wanted == Mode.MANUAL:
                    self.manual = ManualInput()  # sticks centred: no thrust
            self._announce(t, Severity.CRITICAL, f"Failsafe {what}: {verb}")
            self._switch(wanted, f"failsafe {name}")
            return
        self._announce(t, Severity.CRITICAL, f"Failsafe {what}: {verb}")
        if action == FS_DISARM:
            self.armed = False

    def _check_failsafes(self, t: float, estimate: Estimate | None, link_t: float | None) -> None:
        # ground station heartbeat (only once one has been seen, as ArduSub does)
        gcs = self.failsafes["gcs"]
        lost = (
            link_t is not None
            and self._gcs_last_heartbeat is not None
            and link_t - self._gcs_last_heartbeat > self.params["FS_GCS_TIMEOUT"]
        )
        action = int(self.params["FS_GCS_ENABLE"])
        if lost and not gcs.cause_present and self.armed and action != FS_OFF:
            self._act(t, "gcs", action, f"GCS heartbeat lost {link_t - self._gcs_last_heartbeat:.3f} s")
        if gcs.cause_present and not lost and gcs.active:
            self._announce(t, Severity.NOTICE, "GCS heartbeat back")
        gcs.cause_present = bool(lost and self.armed)  # a cause is new when it is met armed

        ekf = self.failsafes["ekf"]
        unhealthy = estimate is not None and estimate.health == Health.UNHEALTHY
        action = int(self.params["FS_EKF_ACTION"])
        if unhealthy and not ekf.cause_present and self.armed and action != FS_OFF:
            self._act(t, "ekf", action, "estimator unhealthy")
        if ekf.cause_present and not unhealthy and ekf.active:
            self._announce(t, Severity.NOTICE, "Estimator healthy again")
        ekf.cause_present = bool(unhealthy and self.armed)

        sensors = self.failsafes["sensors"]
        missing = MODE_NEEDS[self.mode] - self._capabilities
        if missing and self.armed and not sensors.cause_present:
            sensors.active = True
            fallback = self._fallback()
            self._announce(t, Severity.CRITICAL, f"Failsafe: no {', '.join(sorted(missing))} for {self.mode.name}: {fallback.name}")
            if fallback == Mode.MANUAL:
                self.manual = ManualInput()
            self._switch(fallback, "failsafe sensors")
        sensors.cause_present = bool(missing and self.armed)

    def failsafe_active(self) -> list[str]:
        return [name for name, f in self.failsafes.items() if f.active]
