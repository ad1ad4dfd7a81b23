"""The autopilot loop: estimator → mode's reference → law → allocator → command codec, with
arming, modes and failsafes. Pure: no sockets, no clock; every call takes its time.

One :class:`Autopilot` serves the in-process closed loop (``auvbridge compare``), the
autopilot process of the MAVLink SITL (``auvbridge pilot``) and, later, the vehicle. Per
control period the caller pushes the sensor samples that arrived (:meth:`Autopilot.push`)
and calls :meth:`Autopilot.cycle`; what it returns is what goes to the thrusters.

The modes, with ArduSub's numbers, are in :mod:`autopilot.modes`; the failsafes, their
actions and latching in :mod:`autopilot.failsafes`; the parameter table in
:mod:`autopilot.param_table`. The law controls, in each mode, the mode's axes among those
the vehicle can control (``axes``); wrench components of the other axes come from the
sticks. MANUAL on an ArduSub frame is ArduSub's: the sticks go through ArduSub's mixer
(``Actuation.manual_mixer``, :mod:`autopilot.allocation.ardusub_mixer`) straight to the
motors' pulses, no wrench and no slew limit; elsewhere, and in every other mode, the wrench
goes through the physics allocator. Disarmed, the thrusters get neutral commands.

What the operator is told is an :class:`Event`. Those of a cycle go out in its
:class:`CycleOutput`; those announced between cycles (by a command: arming, a mode) go out
in the next one, unless the caller takes them first with :meth:`Autopilot.drain_events`
(to answer a ground station at once).

The ground-station heartbeat is timed on the clock of the ground-station link (the wall
clock, where a person is), passed in as ``link_t``; everything else on the control time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from autopilot import failsafes
from autopilot.allocation import Allocator, ThrusterLayout
from autopilot.allocation.ardusub_mixer import ArduSubMixer, demands_from_rc, manual_control_units, mixer_param_defaults, pilot_settings, rc_from_sticks
from autopilot.allocation.commands import CommandCodec, ThrusterCommands
from autopilot.compiled_cycle import CAPABILITY_NAMES, MAX_COMPILED_SENSORS, STATUS_HAND_BACK, STATUS_RECORDED, STATUS_REFUSED, CompiledCycle
from autopilot.control import VehicleState
from autopilot.control.base import AXES, ControlLaw
from autopilot.control.gains import MatchedDynamics
from autopilot.estimation import Health, NavigationFilter
from autopilot.estimation.filter import Estimate
from autopilot.failsafes import FS_DISARM, FS_HOLD, FS_OFF, FS_SURFACE, FS_WARN, Event, Failsafe, Response, Severity
from autopilot.guidance import Transit
from autopilot.mission import Waypoint
from autopilot.modes import (
    AUTO_CONFIGURED,
    AUTO_MISSION,
    AUTO_SEED_PATH1,
    AUTO_SEED_PATH2,
    CENTRED,
    MODE_AXES,
    MODE_NEEDS,
    MODES,
    STICK_MODES,
    FlightMode,
    ManualInput,
    Mode,
    ModeMemory,
    Plan,
    flies_mission,
    level,
    start_sigma_m,
    stick_wrench,
)
from autopilot.param_table import autopilot_params, matched_dynamics
from autopilot.params import Params
from autopilot.reference import Reference, ReferenceSample

__all__ = [
    "AUTO_CONFIGURED",
    "AUTO_MISSION",
    "AUTO_SEED_PATH1",
    "AUTO_SEED_PATH2",
    "FS_DISARM",
    "FS_HOLD",
    "FS_OFF",
    "FS_SURFACE",
    "FS_WARN",
    "MODE_AXES",
    "MODE_NEEDS",
    "STICK_MODES",
    "Actuation",
    "Autopilot",
    "CycleOutput",
    "Event",
    "LawFactory",
    "ManualInput",
    "Mode",
    "Severity",
    "autopilot_params",
]


@dataclass(frozen=True)
class Actuation:
    """The autopilot's half of the actuator chain: allocator and command codec, and
    ``manual_mixer``: ArduSub's mixer that MANUAL flies on an ArduSub frame (None: MANUAL's
    stick wrench goes through ``allocator`` and ``codec`` as the laws' does)."""

    layout: ThrusterLayout
    allocator: Allocator
    codec: CommandCodec
    manual_mixer: ArduSubMixer | None = None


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


#: the values of ``Autopilot(cycle_path=...)``
CYCLE_PATHS = ("compiled", "readable")

#: builds a law: (name, axes, matched dynamics) → law
LawFactory = Callable[[str, tuple[str, ...], MatchedDynamics], ControlLaw]

#: told a period's commands as soon as they are final: (pulses (n,) µs or None, armed)
Answer = Callable[[np.ndarray | None, bool], None]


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
        cycle_path: str = "compiled",
    ):
        self.laws = tuple(laws)
        self.axes = tuple(a for a in AXES if a in axes)
        self._law_factory = law_factory
        self.step_s = float(step_s)
        self.navigation = navigation
        self.actuation = actuation
        self.trajectory = trajectory
        manual = np.full(6, 50.0) if manual_max is None else np.asarray(manual_max, dtype=np.float64)
        self._mixer = actuation.manual_mixer if actuation is not None else None
        self._mixer_settings = None  # (params revision, PilotSettings, MixerSettings) the mixer last read
        self.params = params or Params(
            autopilot_params(
                self.laws, self.axes, dynamics, manual_max=manual, auto_default=AUTO_CONFIGURED if trajectory is not None else AUTO_MISSION,
                mixer_defaults=mixer_param_defaults(self._mixer.directions) if self._mixer is not None else None,
            )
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
        self._modes: dict[Mode, FlightMode] = {mode: MODES.build(mode) for mode in Mode}
        self._mode_memory = ModeMemory()
        self._codec_memory = actuation.codec.initial_memory() if actuation is not None else None
        self.failsafes: dict[str, Failsafe] = {name: Failsafe() for name in failsafes.NAMES}
        self._gcs_last_heartbeat: float | None = None
        self._pending: list[Event] = []  # announced, not yet out in a CycleOutput nor drained
        self._reached: list[int] = []
        self.events: list[Event] = []  # everything announced, for the log
        self.t: float | None = None
        self.last: CycleOutput | None = None
        self._state: VehicleState | None = None  # what the latest cycle flew on
        self._capabilities = failsafes.ALL_CAPABILITIES
        self._mode_axes = {mode: tuple(a for a in axes_ if a in self.axes) for mode, axes_ in MODE_AXES.items()}
        self._capability_sensors = failsafes.capability_sensors(navigation.config.sensors) if navigation is not None else {}
        self.guided_target: np.ndarray | None = None
        #: more pre-arm checks from the edges (an ESC that is silent): each returns why not, or None
        self.arming_checks: list[Callable[[], str | None]] = []
        #: the path the latest cycle took ("compiled" or "readable"; None before the first)
        self.last_path: str | None = None
        self._law_forms: dict[tuple[str, ...], tuple | None] = {}  # by the mode's axes, for the current parameters
        self._cause_latches = tuple(self.failsafes[name] for name in ("gcs", "ekf", "sensors"))
        self._needs_bits = {mode: sum(bit for bit, name in CAPABILITY_NAMES if name in MODE_NEEDS[mode]) for mode in Mode}
        self.cycle_path = cycle_path

    # ----------------------------------------------------------------------------------
    # what the operator is told

    def announce(self, severity: Severity, text: str) -> Event:
        """Tell the operator ``text``, stamped with the autopilot's time (that of the latest
        cycle; 0 before the first). It goes out in the next cycle's output unless
        :meth:`drain_events` takes it first; :attr:`events` keeps it for the log."""
        event = Event(self._now(), Severity(severity), text)
        self._pending.append(event)
        self.events.append(event)
        return event

    def drain_events(self) -> tuple[Event, ...]:
        """The events announced since the latest cycle (by commands: arming, modes, the
        watchdog) that have not gone out yet, oldest first; they will not go out again."""
        events = tuple(self._pending)
        self._pending.clear()
        return events

    def _now(self) -> float:
        return 0.0 if self.t is None else self.t

    # ----------------------------------------------------------------------------------
    # operator commands (from a ground station, or a scripted run)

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
            missing = failsafes.missing(self.mode, self._capabilities)
            if missing:
                return False, f"arming refused: no {', '.join(sorted(missing))} for {self.mode.name}"
            if self.last is not None and self.last.estimate is not None and self.last.estimate.health == Health.UNHEALTHY:
                return False, "arming refused: estimator unhealthy"
            active = self.failsafe_active()
            if active:
                return False, f"arming refused: failsafe {', '.join(active)} active"
        self.armed = True
        self._fresh_mode_memory()
        self.announce(Severity.INFO, "Armed" + (" (forced)" if force else ""))
        return True, "armed"

    def disarm(self) -> tuple[bool, str]:
        if self.armed:
            self.armed = False
            self.announce(Severity.INFO, "Disarmed")
        failsafes.unlatch(self.failsafes.values())  # the operator has taken over
        return True, "disarmed"

    def set_mode(self, mode: int) -> tuple[bool, str]:
        """Change mode (an ArduSub mode number); refused for unknown modes and for modes
        whose sensors are missing."""
        try:
            new = Mode(int(mode))
        except ValueError:
            return False, f"unknown mode {mode}"
        missing = failsafes.missing(new, self._capabilities)
        if missing:
            return False, f"{new.name} refused: no {', '.join(sorted(missing))}"
        if new == Mode.AUTO and self._auto_source() == AUTO_MISSION and not self.mission:
            return False, "AUTO refused: no mission"
        failsafes.unlatch(self.failsafes.values())
        self._switch(new, "operator")
        return True, new.name

    def _switch(self, mode: Mode, why: str) -> None:
        changed = mode != self.mode
        self.mode = mode
        self._fresh_mode_memory()
        if changed:
            self.announce(Severity.INFO, f"Mode {mode.name}" + ("" if why == "operator" else f" ({why})"))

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
        self._mode_memory.transit = self._plan(self._reference_pose(), target, self._now())
        return True, fenced or "target set"

    def set_mission(self, waypoints: Sequence[Waypoint]) -> None:
        flew_mission = flies_mission(self._auto_source(), self.mission)
        self.mission = tuple(waypoints)
        self.mission_current = 0
        if self.mode == Mode.AUTO and (flew_mission or flies_mission(self._auto_source(), self.mission)):
            self._fresh_mode_memory()  # AUTO starts the new mission (or its trajectory, the mission cleared)

    def watchdog_tripped(self, stalled_s: float, *, disarm: bool = True) -> None:
        """The control loop stood still for ``stalled_s`` (wall clock) while armed; the
        watchdog has sent neutral commands meanwhile. ``disarm``: the vehicle was at risk
        (real time): disarm, latch the watchdog failsafe and say so; the operator re-arms.
        ``disarm=False`` (lockstep: the plant waited for the loop, nothing was at risk): a
        warning only, still armed, nothing latched."""
        self._carry_out("watchdog", failsafes.watchdog(stalled_s, disarm=disarm))

    def gcs_heartbeat(self, link_t: float) -> None:
        """A heartbeat from the ground station arrived at ``link_t`` (link clock, s)."""
        self._gcs_last_heartbeat = link_t

    # ----------------------------------------------------------------------------------
    # the loop

    def push(self, samples, arrived_t: float | None = None) -> None:
        """Sensor samples that arrived (by ``arrived_t``, control time) since the last cycle."""
        if self.navigation is None:
            return
        if self._compiled is not None:  # the compiled acceptance: the same outcomes and counts
            self.navigation.push_many(samples, arrived_t)
            return
        for sample in samples:
            self.navigation.push(sample, arrived_t)

    def push_rows(self, rows: np.ndarray, n: int, arrived_t: float | None = None) -> None:
        """:meth:`push` for samples given as rows of plain numbers (the filter's
        :meth:`~autopilot.estimation.NavigationFilter.push_rows`)."""
        if self.navigation is not None:
            self.navigation.push_rows(rows, n, arrived_t)

    def cycle(self, t: float, *, state: VehicleState | None = None, link_t: float | None = None, answer: Answer | None = None) -> CycleOutput:
        """One control period at time ``t``: estimate, failsafes, reference, law, commands.
        ``state`` is the state to fly on when there is no estimator; ``link_t`` the
        ground-station link's clock (for its heartbeat failsafe).

        ``answer`` is called once per period with the commands' pulses (n,) µs (None
        without actuators) and whether armed, as soon as they are final: on the compiled
        path before the period's accounting (the filter's counters, the estimate and the
        output record), so that a lockstep plant can step while it is done; on the
        readable path at the end. What it is given is what the output carries.

        Where the compiled path covers the period (:meth:`compiled_cover`) it computes the
        same outputs in one compiled call; :attr:`last_path` says which path ran."""
        self.t = t
        self._apply_params()
        if self._compiled is not None:
            done = self._compiled_cycle(t, link_t, answer)
            if isinstance(done, CycleOutput):
                self.last_path = "compiled"
                return done
            self.last_path = "readable"
            out = self._readable_cycle(t, state, link_t, done)
        else:
            self.last_path = "readable"
            out = self._readable_cycle(t, state, link_t, None)
        if answer is not None:
            answer(None if out.commands is None else out.commands.pwm_us, out.armed)
        return out

    def _readable_cycle(self, t: float, state: VehicleState | None, link_t: float | None, estimate: Estimate | None) -> CycleOutput:
        """The cycle step by step; from ``estimate`` when the compiled path has advanced the
        filter already and handed the rest of the period over."""
        if self.navigation is not None:
            if estimate is None:
                estimate = self.navigation.advance(t)
            state = VehicleState(estimate.eta_ned, estimate.nu_body)
            self._update_capabilities(estimate)
            # what the mode knows of the estimate's horizontal uncertainty (AUTO starts a
            # mission once it can place the vehicle)
            north, east = float(estimate.P[0, 0]), float(estimate.P[1, 1])
            self._mode_memory.position_sigma_m = math.sqrt(max(north, east)) if north >= 0.0 and east >= 0.0 else math.nan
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
            if self.armed and self.mode == Mode.MANUAL and self._mixer is not None:
                # ArduSub's MANUAL: the sticks through ArduSub's mixer, not a wrench
                mixed = self._manual_mix()
                commands, saturated = mixed.commands, mixed.saturated
                self._codec_memory = commands.forces_n.copy()  # a law taking over ramps from here
                tau = self.actuation.layout.B @ commands.forces_n
            elif self.armed:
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
    # the compiled path

    @property
    def cycle_path(self) -> str:
        """``"compiled"``: the compiled path wherever it covers a period (the default);
        ``"readable"``: the readable path always. Either may be set between cycles."""
        return self._cycle_path

    @cycle_path.setter
    def cycle_path(self, path: str) -> None:
        if path not in CYCLE_PATHS:
            raise ValueError(f"cycle_path must be one of {', '.join(CYCLE_PATHS)}, got {path!r}")
        self._cycle_path = path
        self._compiled = self._compiled_twin() if path == "compiled" else None

    def _compiled_twin(self) -> CompiledCycle | None:
        nav, act = self.navigation, self.actuation
        if nav is None or act is None or nav.config.backend != "compiled" or act.allocator.compiled_form() is None:
            return None
        if len(nav.config.sensors) > MAX_COMPILED_SENSORS:  # their stale bits share one int64 status word
            return None
        return CompiledCycle(nav, act)

    def compiled_cover(self, t: float, link_t: float | None = None) -> str | None:
        """Why the compiled path would not take a period at ``t`` now, or None when it
        would (its failsafe check on the new estimate may still hand the period back)."""
        if self._compiled is None:
            if self.cycle_path == "readable":
                return "the readable path is forced"
            return "no compiled twin for this estimator and allocator"
        if not (math.isfinite(t) and t >= self.navigation._newest):
            return "time not after the filter's newest (the readable path says why)"
        axes = self._mode_axes[self.mode]
        if not axes:
            return f"no law in {self.mode.name}"
        gcs, ekf, sensors = self._cause_latches
        if gcs.cause_present or ekf.cause_present or sensors.cause_present:
            return "a failsafe cause is present"
        if link_t is not None and self._gcs_last_heartbeat is not None and link_t - self._gcs_last_heartbeat > self.params["FS_GCS_TIMEOUT"]:
            return "ground-station heartbeat lost"
        if self._mode_memory.entered_t is None:
            return f"first cycle of {self.mode.name}"
        if self._law_form(axes) is None:
            return f"law {self.law_name} has no compiled form"
        return None

    def _law_form(self, axes: tuple[str, ...]) -> tuple | None:
        form = self._law_forms.get(axes, False)
        if form is False:  # the parameters changed since (the cache is cleared with the laws')
            law, _ = self.law(axes)
            form = self._law_forms[axes] = law.compiled_form()
        return form

    def _compiled_cycle(self, t: float, link_t: float | None, answer: Answer | None = None) -> CycleOutput | Estimate | None:
        """The period through :mod:`autopilot.compiled_cycle`: its CycleOutput, ``answer``
        called with its commands before the accounting; or the new estimate, when a
        failsafe cause is met on it or the law or the allocator refuse its input (the
        readable path goes on from there, and answers); or None, when the compiled path
        does not cover the period (nothing done)."""
        if self.compiled_cover(t, link_t) is not None:
            return None
        mode, memory = self._modes[self.mode], self._mode_memory
        ahead = mode.reference_ahead(memory, t)
        if ahead is None:
            return None
        axes = self._mode_axes[self.mode]
        memory.advance(t)
        if ahead.waypoint_index is not None:
            self.mission_current = ahead.waypoint_index
        compiled = self._compiled
        armed = self.armed
        status, result = compiled.compute(t, ahead.reference, self._law_form(axes), armed, self._codec_memory, self.step_s, self._needs_bits[self.mode])
        self._capabilities = compiled.capabilities(status)
        if status & (STATUS_REFUSED | STATUS_HAND_BACK):
            return compiled.account(t, status)
        n = compiled.n
        pwm = result[18 + n : 18 + 2 * n].copy()
        try:
            if answer is not None:
                answer(pwm, armed)
        finally:  # the filter is left whole whatever the answer does
            estimate = compiled.account(t, status)
        state = VehicleState(estimate.eta_ned, estimate.nu_body)
        self._state = state
        act = self.actuation
        forces = result[18 : 18 + n].copy()
        commands = ThrusterCommands(forces, pwm)
        saturated = result[18 + 2 * n : 18 + 3 * n] != 0.0
        if armed:
            tau = result[12:18].copy()
            self._codec_memory = forces
        else:
            tau = np.zeros(6)
            self._codec_memory = act.codec.initial_memory()
        if compiled.records_input:  # the kernel's B f is numpy's (and recorded, unless it could not append)
            at = compiled.tau_commanded_at
            tau_commanded = result[at : at + 6].copy()
        else:
            tau_commanded = act.layout.B @ commands.forces_n
        if not status & STATUS_RECORDED:
            self.navigation._record_input(t, tau_commanded)
        events, self._pending = tuple(self._pending), []
        reached, self._reached = tuple(self._reached), []
        self.last = CycleOutput(t, self.mode, armed, state, estimate, ahead.reference, tau, tau_commanded, commands, saturated, events, reached)
        return self.last

    def _manual_mix(self):
        """The sticks as ArduSub's MANUAL mode mixes them (its joystick transform and gains
        for MANUAL_CONTROL's sticks, RC override pulses as they are; then its mixer), with
        ArduSub's parameters from the table."""
        if self._mixer_settings is None or self._mixer_settings[0] != self.params.revision:
            self._mixer_settings = (self.params.revision, pilot_settings(self.params), self._mixer.settings(self.params))
        _, pilot, settings = self._mixer_settings
        manual = self.manual
        if manual.rc_us is not None:  # RC override: the channels as they are (ArduSub 1..6 → our demand order)
            pitch, roll, throttle, yaw, forward, lateral = manual.rc_us
            rc = np.array([roll, pitch, yaw, throttle, forward, lateral])
        else:
            rc = rc_from_sticks(*manual_control_units(manual.surge, manual.sway, manual.heave, manual.yaw), pilot)
        return self._mixer.mix_demands(demands_from_rc(rc, pilot), settings)

    # ----------------------------------------------------------------------------------
    # laws and parameters

    def _apply_params(self) -> None:
        if self.params.revision == self._params_revision:
            return
        self._params_revision = self.params.revision
        self._law_cache.clear()
        self._law_memory.clear()
        self._law_forms.clear()

    @property
    def law_name(self) -> str:
        return self.laws[int(self.params["CTL_LAW"])]

    def dynamics(self) -> MatchedDynamics:
        return matched_dynamics(self._base_dynamics, self.params)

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
        if self.last is not None and self.last.mode == self.mode and self._mode_memory.entered_t is not None and self.last.armed:
            return self.last.reference.eta.copy()
        return level(self._state.eta_ned if self._state is not None else np.zeros(6))

    def _auto_source(self) -> int:
        return int(self.params["AUTO_TRAJ"])

    def _fresh_mode_memory(self) -> None:
        """Fresh mode memory; the mode's targets are taken at its first cycle."""
        self._mode_memory = ModeMemory()
        self.guided_target = None

    def _tell_auto_wait(self, memory: ModeMemory) -> None:
        """Tell the operator once that AUTO waits for the estimate before its mission, and
        when the mission starts after that wait (a mission that starts at once says nothing)."""
        if memory.pending and not memory.waiting_told:
            memory.waiting_told = True
            self.announce(Severity.INFO, f"AUTO: waiting for the position estimate (sigma {memory.position_sigma_m:.2f} m, "
                                         f"starts within {start_sigma_m(memory.pending):.2f} m)")
        elif not memory.pending and memory.waiting_told:
            memory.waiting_told = False
            self.announce(Severity.INFO, f"AUTO: position estimate within {memory.position_sigma_m:.2f} m, mission started")

    def _wrench(self, t: float, state: VehicleState) -> tuple[ReferenceSample, np.ndarray]:
        """The mode's reference and the wrench for it (law on the mode's axes + sticks)."""
        eta, _ = state
        mode = self._modes[self.mode]
        memory = self._mode_memory
        if memory.entered_t is None:
            mode.enter(memory, t, eta, self.params, Plan(self.mission, self.trajectory))
        dt = memory.advance(t)
        waiting = bool(memory.pending)
        out = mode.reference(memory, t, dt, eta, self.manual if mode.sticks_apply else CENTRED, self.params)
        if waiting:
            self._tell_auto_wait(memory)
        if out.reached is not None:
            self.announce(Severity.INFO, f"Reached waypoint #{out.reached.seq}")
            self._reached.append(out.reached.seq)
        if out.waypoint_index is not None:
            self.mission_current = out.waypoint_index
        axes = self._mode_axes[self.mode]
        if axes:
            law, key = self.law(axes)
            result = law.compute(t, state, out.reference, self._law_memory[key])
            self._law_memory[key] = result.memory
            tau = result.tau_body
        else:
            tau = np.zeros(6)
        if mode.sticks_apply:
            tau = stick_wrench(tau, out.sticks, self.params)
        return out.reference, tau

    # ----------------------------------------------------------------------------------
    # failsafes

    def _update_capabilities(self, estimate: Estimate) -> None:
        nav = self.navigation
        self._capabilities = failsafes.capabilities(estimate, nav.counters, self._capability_sensors, nav.config.position_sigma_degraded_m)

    @property
    def capabilities(self) -> frozenset[str]:
        return self._capabilities

    def _carry_out(self, name: str, response: Response) -> None:
        """Do what failsafe ``name`` asks."""
        if response.latch:
            self.failsafes[name].active = True
        if response.centre_sticks:
            self.manual = CENTRED  # no thrust
        self.announce(response.severity, response.text)
        if response.mode is not None:
            self._switch(response.mode, response.why)
        if response.disarm:
            self.armed = False

    def _check_failsafes(self, t: float, estimate: Estimate | None, link_t: float | None) -> None:
        # in this order: a failsafe that disarms or switches modes changes what the next sees
        silence = failsafes.heartbeat_silence(link_t, self._gcs_last_heartbeat)
        lost = silence is not None and silence > self.params["FS_GCS_TIMEOUT"]
        action = int(self.params["FS_GCS_ENABLE"])
        gcs = self.failsafes["gcs"]
        verdict = failsafes.judge(gcs, cause=lost, armed=self.armed, action=action)
        if verdict.trips:
            self._carry_out("gcs", failsafes.respond("gcs", action, f"GCS heartbeat lost {silence:.3f} s", self._capabilities))
        if verdict.recovered:
            self.announce(Severity.NOTICE, "GCS heartbeat back")
        gcs.cause_present = verdict.cause_present

        unhealthy = estimate is not None and estimate.health == Health.UNHEALTHY
        action = int(self.params["FS_EKF_ACTION"])
        ekf = self.failsafes["ekf"]
        verdict = failsafes.judge(ekf, cause=unhealthy, armed=self.armed, action=action)
        if verdict.trips:
            self._carry_out("ekf", failsafes.respond("ekf", action, "estimator unhealthy", self._capabilities))
        if verdict.recovered:
            self.announce(Severity.NOTICE, "Estimator healthy again")
        ekf.cause_present = verdict.cause_present

        missing = failsafes.missing(self.mode, self._capabilities)
        sensors = self.failsafes["sensors"]
        verdict = failsafes.judge(sensors, cause=bool(missing), armed=self.armed)
        if verdict.trips:
            self._carry_out("sensors", failsafes.fall_back(self.mode, missing, self._capabilities))
        sensors.cause_present = verdict.cause_present

    def failsafe_active(self) -> list[str]:
        return [name for name, f in self.failsafes.items() if f.active]
