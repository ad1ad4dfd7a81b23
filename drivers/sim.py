"""``auvbridge sim``: the plant as a MAVLink peer on the HIL link.

Per step it sends the lockstep frame of :mod:`drivers.mavlink.frames` (sensor messages,
truth, and the ``HIL_SENSOR`` clock tick) in one datagram and applies the normalised
thruster commands of the ``HIL_ACTUATOR_CONTROLS`` that answers it, each thruster's from
``controls[channel - 1]`` (a layout on channels above 16 is refused when the scenario loads).

- **Lockstep** (default): the plant steps once per actuator message carrying the frame's
  time; the frame is re-sent each ``resend_s`` without an answer (UDP may drop it), and the
  run stops with an error after ``reply_timeout_s`` of silence. Each wait polls briefly
  while answers come fast, then sleeps. Deterministic, as fast as the CPU.
- **Real time** (``--realtime``): steps are paced to the wall clock, the newest command is
  held, and when commands stop for ``actuator_timeout_s`` the thrusters go to neutral.

A command that is not armed drives the thrusters to neutral. The truth (and what reached
the thrusters) is written to an ``.npz`` for the run's report.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from autopilot.counters import Counters
from autopilot.errors import AuvbridgeError
from autopilot.timebase import usec
from drivers.mavlink import frames
from drivers.mavlink.frames import AHRS_COMPONENT, FrameEncoder
from drivers.mavlink.hil import LOCKSTEP_FLAG, ActuatorChannels, AnswerFrame, AnswerLane, Origin, actuator_command
from drivers.mavlink.link import SpinPolicy, StepProfile, UdpLink
from drivers.mavlink.protocol import dialect
from drivers.mavlink.tlog import TlogWriter
from sitl.scenario import Scenario
from sitl.sensors import specific_force_body
from sitl.vehicle_sim import SimulatedVehicle

SIM_SYSTEM_ID = 1


class SimError(AuvbridgeError, RuntimeError):
    """The simulation cannot go on (no autopilot answering, a scenario the HIL link cannot carry)."""


@dataclass
class SimCounters(Counters):
    frames: int = 0
    resent: int = 0
    commands: int = 0
    stale_commands: int = 0
    neutral_steps: int = 0


@dataclass
class SimResult:
    steps: int
    wall_s: float
    counters: SimCounters
    link: dict[str, int] = field(default_factory=dict)
    parser: dict[str, int] = field(default_factory=dict)


def check_hil_scenario(scenario: Scenario) -> None:
    """The HIL link carries thruster commands and sensor messages: refuse what it cannot."""
    if scenario.actuators.mode != "thrusters":
        raise SimError(
            f"scenario {scenario.name!r} has ideal actuators; the HIL link carries thruster commands "
            "(HIL_ACTUATOR_CONTROLS): use a scenario with [actuators] mode = \"thrusters\" (e.g. seed-path1-t200)"
        )
    if scenario.estimation.mode != "ekf":
        raise SimError(f"scenario {scenario.name!r} feeds the law the truth; over the HIL link the autopilot estimates ([estimation] mode = \"ekf\")")
    kinds = [s.kind for s in scenario.estimation.sensors]
    doubled = sorted({k for k in kinds if kinds.count(k) > 1})
    if doubled:
        raise SimError(f"scenario {scenario.name!r} has more than one {', '.join(doubled)} sensor; the HIL messages carry one of each")
    from autopilot.allocation import ThrusterLayout

    ActuatorChannels.from_layout(ThrusterLayout.from_specs(scenario.vehicle.thrusters), source=scenario.vehicle.source or None)


def origin_of(scenario: Scenario) -> Origin:
    return Origin(*scenario.origin)


class Simulator:
    """One simulated vehicle on a HIL link (``endpoint``, e.g. ``udpout:127.0.0.1:14560``)."""

    def __init__(
        self,
        scenario: Scenario,
        endpoint: str,
        *,
        tlog_path: str | Path | None = None,
        truth_rate_hz: float = 10.0,
        links=None,
    ):
        check_hil_scenario(scenario)
        self.scenario = scenario
        self.vehicle = SimulatedVehicle(scenario)
        layout = self.vehicle.layout
        self.channels = ActuatorChannels.from_layout(layout, source=scenario.vehicle.source or None)
        self.neutral = self.channels.neutral_pwm_us.copy()
        dvl = [s for s in scenario.estimation.sensors if s.kind == "dvl"]
        truth_every = max(1, int(round(1.0 / (truth_rate_hz * scenario.step_s))))
        self.truth_every = truth_every  # the encoder's: every truth_every-th frame has HIL_STATE_QUATERNION
        self._origin = np.zeros(3)
        self.encoder = FrameEncoder(origin_of(scenario), dvl_period_s=1.0 / dvl[0].rate_hz if dvl else 0.125, truth_every=truth_every)
        frames.warm_up()  # the frame's compiled close, before the first frame
        tlog = TlogWriter(tlog_path, lambda: self.vehicle.t) if tlog_path is not None else None
        # every HIL message comes from the sensor component (the AHRS's ATTITUDE must)
        self.link = UdpLink(endpoint, system_id=SIM_SYSTEM_ID, component_id=AHRS_COMPONENT, tlog=tlog)
        self._answer_lane = AnswerLane(self.link.parser, self.channels)  # made (and compiled) now, used in lockstep
        self.counters = SimCounters()
        #: where each lockstep step's wall time goes (None: not measured)
        self.profile = StepProfile.from_environment("sim")
        self.link.profile = self.profile
        n = scenario.steps + 1
        self.t = np.empty(n)
        self.eta = np.empty((n, 6))
        self.nu = np.empty((n, 6))
        self.applied = np.empty((n, 6))
        self.thrust = np.empty((n, layout.n))
        self.pwm = np.empty((n, layout.n))
        self.armed = np.zeros(n, dtype=bool)
        self.k = 0
        self._commands_lost = False
        self.can = None
        self.can_sensors = None
        if links is not None and links.thrusters == "can":
            from drivers.can.sim_nodes import SimEscNodes

            self.can = SimEscNodes(links, layout, scenario.step_s)
        if links is not None and "can" in links.sensors.values():
            from drivers.can.bus import CanLink
            from drivers.can.sim_nodes import SimCanSensors

            bus = self.can.link if self.can is not None else CanLink(links.can)
            self.can_sensors = SimCanSensors(bus, links.sensors["pressure"] == "can", links.sensors["ahrs"] == "can")

    def _pwm(self, command) -> np.ndarray:
        """The pulses a command asks for: an ActuatorCommand's, or an AnswerFrame's (the
        answer lane's, already in pulses); neutral while disarmed."""
        if not command.armed:
            self.counters.neutral_steps += 1
            return self.neutral.copy()
        if type(command) is AnswerFrame:
            return command.pwm_us
        return self.channels.pwm_us(command.commands_norm)

    def _frame(self, *, measured: bool = True, first_part=None) -> tuple[int, bytes]:
        """Send the frame of the present step. ``measured`` False: this step's measurements
        are not taken yet (:meth:`_lockstep_frame` takes them after the frame is out);
        ``first_part``: the frame's samples, already delivered and made into messages."""
        prof = self.profile
        v = self.vehicle
        t = v.t
        if first_part is None:
            samples = v.sense() if measured else v.deliver()
            if prof is not None:
                prof.lap("sensors")
            if self.can_sensors is not None:  # on the bus first: they arrive before the frame's tick
                on_can = [s for s in samples if self.can_sensors.takes(s)]
                self.can_sensors.publish(on_can)
                samples = [s for s in samples if not self.can_sensors.takes(s)]
                if prof is not None:
                    prof.lap("CAN sensors")
        accel = None
        if self.counters.frames % self.truth_every == 0:  # only a frame with the truth message carries it
            accel = specific_force_body(v.eta_ned, v.nu_body, v.nu_dot_body, self._origin)  # at the origin
            if prof is not None:
                prof.lap("sensors")
        encoder = self.encoder
        eta, nu = v.eta_ned, v.nu_body
        encoder.remember(t, eta, nu)
        part = encoder.sample_fields(samples) if first_part is None else first_part
        if prof is not None:
            prof.lap("encode")
        # the truth message and the closing HIL_SENSOR packed in one compiled call (the same bytes as their fields)
        datagram = self.link.send_many_fields(part.messages, closing=lambda mav: encoder.close_packets(mav, t, part, eta, nu, accel))
        k = self.k  # the truth recorded while the autopilot works on the frame
        self.t[k], self.eta[k], self.nu[k] = t, v.eta_ned, v.nu_body
        if prof is not None:
            prof.lap("record")
        self.counters.frames += 1
        return usec(t), datagram

    def _lockstep_frame(self, late: bool, first_part=None):
        """One lockstep step's frame out; with ``late`` (every sensor at least half a step
        late), the step's measurements after it, and the next frame's samples delivered and
        made into messages (without CAN sensors, which publish at the frame's time): the
        work off the path from an answer to the next frame. (frame µs, datagram, the next
        frame's first part or None)."""
        frame_usec, datagram = self._frame(measured=not late, first_part=first_part)
        if not late:
            return frame_usec, datagram, None
        prof = self.profile
        v = self.vehicle
        v.measure()
        if prof is not None:
            prof.lap("sensors")
        if self.can_sensors is not None or self.k >= self.scenario.steps:
            return frame_usec, datagram, None
        first_part = self.encoder.sample_fields(v.deliver_next())
        if prof is not None:
            prof.lap("encode")
        return frame_usec, datagram, first_part

    def _apply(self, pwm: np.ndarray, armed: bool) -> None:
        prof = self.profile
        k = self.k
        self.pwm[k] = pwm
        self.armed[k] = armed
        self.thrust[k] = self.vehicle.bank.thrust_n
        if prof is not None:
            prof.lap("record")
        wrench = self.vehicle.actuate(pwm_wire_us=pwm)
        self.applied[k] = wrench
        if k < self.scenario.steps:
            self.vehicle.advance(wrench)
        if prof is not None:
            prof.lap("plant")
            prof.step()
        self.k += 1

    def wait_for_armed(self, timeout_s: float = 120.0) -> None:
        """Before the first frame (thrusters on CAN): heartbeat on the HIL link and announce
        the ESCs on the bus until the autopilot heartbeats armed, so that it can see its ESCs
        and arm before the run's clock starts."""
        end = time.monotonic() + timeout_s
        beat_at = -1e9
        while time.monotonic() < end:
            now = time.monotonic()
            if now - beat_at >= 0.5:
                self.link.send(dialect.MAVLink_heartbeat_message(dialect.MAV_TYPE_GENERIC, dialect.MAV_AUTOPILOT_INVALID, 0, 0, dialect.MAV_STATE_STANDBY, 3))
                if self.can is not None:
                    self.can.announce(self.vehicle.bank.thrust_n)
                beat_at = now
            if self.can is not None:
                self.can.poll(0.0)
                self.can.commands = 0
            for msg in self.link.recv(0.05):
                if msg.get_type() == "HEARTBEAT" and msg.base_mode & dialect.MAV_MODE_FLAG_SAFETY_ARMED:
                    return
        raise SimError(f"the autopilot did not arm within {timeout_s:g} s")

    def run_lockstep(self, *, reply_timeout_s: float = 10.0, resend_s: float = 0.25, spin_s: float = 0.0005) -> SimResult:
        """Step once per answer; each wait for an answer polls for up to ``spin_s`` first
        while answers come that soon (:class:`~drivers.mavlink.link.SpinPolicy`), then sleeps."""
        if self.can is not None:
            self.wait_for_armed()
        prof = self.profile
        spin = SpinPolicy(spin_s)
        started = time.perf_counter()
        if prof is not None:
            prof.restart()
        # the tlog's records are written after each frame is out, while the autopilot works
        self.link.defer_records = self.link.tlog is not None
        # with every sensor's latency at least half a step, the step's measurements wait
        # until its frame is out, off the path from an answer to the next frame
        late = self.vehicle.measures_late
        first_part = None
        # an answer alone in its datagram is read without a message (the same command)
        self.link.lane = self._answer_lane.take
        for _ in range(self.scenario.steps + 1):
            frame_usec, datagram, first_part = self._lockstep_frame(late, first_part)
            if self.link.defer_records:
                self.link.write_records()
                if prof is not None:
                    prof.lap("record")
            command = None
            silent_since = sent_at = time.monotonic()
            while command is None:
                until_resend = max(1e-3, resend_s - (time.monotonic() - sent_at))
                for msg in self.link.recv(until_resend, spin=spin, max_datagrams=1):
                    lane = type(msg) is AnswerFrame
                    if not lane and msg.get_type() != "HIL_ACTUATOR_CONTROLS":
                        continue
                    if msg.time_usec != frame_usec or not msg.flags & LOCKSTEP_FLAG:
                        self.counters.stale_commands += 1  # an answer to an older frame, or not an answer
                        continue
                    command = msg if lane else actuator_command(msg)
                if prof is not None:
                    prof.lap("decode")
                if command is None:
                    now = time.monotonic()
                    if now - silent_since > reply_timeout_s:
                        raise SimError(f"no HIL_ACTUATOR_CONTROLS for the frame at t = {frame_usec / 1e6:.3f} s in {reply_timeout_s:g} s")
                    # resent only after resend_s without an answer, not for whatever else came
                    if now - sent_at >= resend_s and datagram is not None and self.link.peer is not None:
                        self.link.send_bytes(datagram)  # the same bytes: a resend, not a new frame
                        self.counters.resent += 1
                        sent_at = now
            self.counters.commands += 1
            if self.can is None:
                self._apply(self._pwm(command), command.armed)
                continue
            t = self.vehicle.t
            if self.k % self.can.every == 0 and not self.can.wait_command(t, reply_timeout_s):
                raise SimError(f"no RawCommand on CAN for the frame at t = {t:.3f} s in {reply_timeout_s:g} s")
            if prof is not None:
                prof.lap("CAN commands")
            self._apply(self.can.escs.pwm_us(t), command.armed)
            self.can.publish(self.vehicle.bank.thrust_n, t, t)
            if prof is not None:
                prof.lap("CAN telemetry")
        self.link.write_records()
        self.link.defer_records = False
        self.link.lane = None
        return self._result(started)

    def run_realtime(self, *, actuator_timeout_s: float = 0.5, speed: float = 1.0, clock=time.monotonic, sleep=time.sleep) -> SimResult:
        started_wall = time.perf_counter()
        start = clock()
        dt = self.scenario.step_s
        command = None
        command_at = -float("inf")
        for k in range(self.scenario.steps + 1):
            due = start + k * dt / speed
            wait = due - clock()
            if wait > 0:
                sleep(wait)
            self._frame()
            for msg in self.link.recv(0.0):
                if msg.get_type() == "HIL_ACTUATOR_CONTROLS":
                    command = actuator_command(msg)
                    command_at = clock()
                    self.counters.commands += 1
            if self.can is not None:  # the ESCs keep their own timeout
                t = self.vehicle.t
                self.can.poll(t)
                self._apply(self.can.escs.pwm_us(t), True)
                self.can.publish(self.vehicle.bank.thrust_n, t, t)
                continue
            lost = command is None or clock() - command_at > actuator_timeout_s
            if lost != self._commands_lost and command is not None:
                self._commands_lost = lost
                print(f"sim: {'no actuator commands for ' + format(actuator_timeout_s, 'g') + ' s: thrusters to neutral' if lost else 'actuator commands back'} "
                      f"(t = {self.vehicle.t:.2f} s)", flush=True)
            if lost:
                self.counters.neutral_steps += 1
                self._apply(self.neutral.copy(), False)
            else:
                self._apply(self._pwm(command), command.armed)
        return self._result(started_wall)

    def _result(self, started: float) -> SimResult:
        return SimResult(self.k, time.perf_counter() - started, self.counters, self.link.counters.as_dict(), self.link.parser.counters.as_dict())

    def save_truth(self, path: str | Path, *, wall_s: float = float("nan")) -> None:
        k = self.k
        layout = self.vehicle.layout
        np.savez_compressed(
            path,
            t=self.t[:k],
            eta_ned=self.eta[:k],
            nu_body=self.nu[:k],
            tau_applied=self.applied[:k],
            thrust_n=self.thrust[:k],
            pwm_us=self.pwm[:k],
            armed=self.armed[:k],
            names=np.array(layout.names),
            f_min=layout.f_min,
            f_max=layout.f_max,
            wall_s=wall_s,  # the stepping's wall time (not the process's start-up)
        )

    def close(self) -> None:
        if self.profile is not None:
            self.profile.save()
        self.link.close()
        if self.can is not None:
            self.can.close()
        elif self.can_sensors is not None:
            self.can_sensors.link.close()
