"""``auvbridge pilot``: the autopilot process of the MAVLink SITL (or of a vehicle whose
plant speaks HIL).

Two links: the **HIL link** to the plant (sensor frames in, ``HIL_ACTUATOR_CONTROLS``
out; control time from the frames, never the wall clock) and the **GCS link**, where it is
a MAVLink vehicle (:class:`~drivers.mavlink.gcs.GroundStationServer`), timed on the wall
clock. One thread, one ``select`` over both sockets: each closed HIL frame runs one cycle
of the :class:`~autopilot.loop.Autopilot` and is answered at once; ground-station messages
and telemetry are served in between.

The HIL link's tlog is stamped with control time, so two lockstep runs write identical
ones; the GCS link's with the wall clock (Unix µs), as MAVProxy and QGroundControl write.
What the autopilot did each period goes to an ``.npz`` record at exit.
"""

from __future__ import annotations

import collections
import itertools
import os
import select
import signal
import threading
import time
from pathlib import Path

import numpy as np

from autopilot.loop import Autopilot, Mode
from drivers.mavlink.frames import FrameDecoder
from drivers.mavlink.gcs import GroundStationServer, statustext
from drivers.can.dronecan_codec import raw_command
from drivers.mavlink.hil import Origin, hil_actuator_controls
from drivers.mavlink.link import UdpLink
from drivers.mavlink.protocol import dialect
from drivers.mavlink.tlog import TlogWriter
from drivers.sim import SIM_SYSTEM_ID
from sitl.scenario import Scenario
from sitl.vehicle_sim import build_autopilot

VEHICLE_SYSTEM_ID = 1
#: no sensor frame for this long (wall clock) once they flowed: the plant is gone, say so
HIL_SILENT_S = 1.0
#: the HIL_SENSOR fields, dated by their sensors' delays
HIL_SENSOR_KINDS = ("pressure", "gyro", "imu")


class _Record:
    """Per control period: what the autopilot estimated, wanted and commanded."""

    def __init__(self, n_thrusters: int):
        self.rows: dict[str, list] = {k: [] for k in ("t", "eta", "nu", "eta_d", "eta_dot_d", "tau", "tau_commanded", "forces", "pwm", "saturated",
                                                      "health", "mode", "armed", "horizon_t", "horizon_x", "P")}

    def add(self, out) -> None:
        r = self.rows
        est = out.estimate
        r["t"].append(out.t)
        r["eta"].append(np.array(out.state.eta_ned))
        r["nu"].append(np.array(out.state.nu_body))
        r["eta_d"].append(out.reference.eta)
        r["eta_dot_d"].append(out.reference.eta_dot)
        r["tau"].append(out.tau_body)
        r["tau_commanded"].append(out.tau_commanded)
        r["forces"].append(out.commands.forces_n)
        r["pwm"].append(out.commands.pwm_us)
        r["saturated"].append(out.saturated)
        r["health"].append(int(est.health))
        r["mode"].append(int(out.mode))
        r["armed"].append(out.armed)
        r["horizon_t"].append(est.horizon_t)
        r["horizon_x"].append(est.horizon_x)
        r["P"].append(est.P)

    def save(self, path: str | Path, extra: dict) -> None:
        arrays = {k: np.array(v) for k, v in self.rows.items()}
        np.savez_compressed(path, **arrays, **extra)


def sensor_delays(scenario: Scenario) -> dict[str, float]:
    """The HIL_SENSOR fields' delays by kind: the scenario's sensor latencies (on a real
    vehicle, the measured ones)."""
    return {s.kind: s.latency_s for s in scenario.estimation.sensors if s.kind in HIL_SENSOR_KINDS}


def warm_up(scenario: Scenario, law: str) -> None:
    """Run a throwaway copy of the pipeline for a few cycles, so that numba's first-call
    compilation (seconds on a fresh machine) happens before anyone can arm, not in the first
    armed cycle, where the watchdog would rightly call it a stall."""
    from sitl.vehicle_sim import SimulatedVehicle

    vehicle = SimulatedVehicle(scenario)
    autopilot = build_autopilot(scenario, law)
    for _ in range(3):
        t = vehicle.t
        autopilot.push(vehicle.sense(), t)
        out = autopilot.cycle(t)
        vehicle.advance(vehicle.actuate(pwm_wire_us=out.commands.pwm_us))


class LoopWatchdog(threading.Thread):
    """Watches the pilot's loop from a thread of its own. If the loop stands still for
    ``timeout_s`` while armed (a computation gone long, a blocked call), it sends neutral
    thruster commands itself, on its own protocol object, and tells the loop on its return,
    which disarms and latches the watchdog failsafe."""

    def __init__(self, pilot: "Pilot", *, timeout_s: float = 0.5, period_s: float = 0.05):
        super().__init__(name="auvbridge-watchdog", daemon=True)
        self.pilot = pilot
        self.timeout_s = timeout_s
        self.period_s = period_s
        self.tripped_at: float | None = None
        self.neutral_sent = 0
        self._halt = threading.Event()
        self._mav = dialect.MAVLink(None, srcSystem=VEHICLE_SYSTEM_ID, srcComponent=dialect.MAV_COMP_ID_AUTOPILOT1)

    def run(self) -> None:
        while not self._halt.wait(self.period_s):
            self.check(time.monotonic())

    def check(self, now: float) -> None:
        pilot = self.pilot
        if not pilot.autopilot.armed or now - pilot.loop_alive_at <= self.timeout_s:
            return
        if self.tripped_at is None:
            self.tripped_at = now
        n = pilot.autopilot.actuation.layout.n
        # not a lockstep answer (a lockstep plant waits for the loop's own), a command to hold neutral
        packet = hil_actuator_controls(pilot._t_control, np.zeros(n), armed=False, lockstep=False).pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        pilot.hil.send_bytes(packet)
        if pilot.esc is not None and pilot.can_thrusters:
            pilot.esc.link.send(pilot.esc.watchdog_node.encode(raw_command(np.zeros(n))))
        self.neutral_sent += 1

    def stop(self) -> None:
        self._halt.set()


class Pilot:
    def __init__(
        self,
        scenario: Scenario,
        law: str,
        *,
        hil: str,
        gcs: str | None,
        params_path: str | Path | None = None,
        hil_tlog: str | Path | None = None,
        gcs_tlog: str | Path | None = None,
        clock=time.time,
        log=print,
        links=None,
        record_dir: str | Path | None = None,
        hil_link=None,
        gcs_link=None,
        can_link=None,
        params_text: str | None = None,
        gcs_system_ids: tuple[int, ...] = (255,),
        signing=None,
        keep_record: bool = True,
    ):
        self.scenario = scenario
        self.clock = clock
        self._last_us = 0
        self.log = log
        self.autopilot: Autopilot = build_autopilot(scenario, law, mode=Mode.MANUAL, armed=False)
        self.origin = Origin(*scenario.origin)
        nav = self.autopilot.navigation
        names: dict[str, str] = {}
        for spec in nav.config.sensors:
            names.setdefault(spec.kind, spec.name)
        # sensors the links put on CAN are not read from the HIL link
        on_can = set()
        if links is not None:
            if links.sensors["pressure"] == "can":
                on_can.add("pressure")
            if links.sensors["ahrs"] == "can":
                on_can |= {"ahrs", "gyro"}  # ahrs.Solution carries both
        self.can_names = {k: v for k, v in names.items() if k in on_can}
        self.delays = {s.kind: s.latency_s for s in scenario.estimation.sensors}
        self.decoder = FrameDecoder(self.origin, {k: v for k, v in names.items() if k not in on_can}, sensor_delays(scenario))
        self._t_control = 0.0
        hil_log = TlogWriter(hil_tlog, lambda: self._t_control) if hil_tlog else None
        # the plant is system 1 (it simulates this vehicle); nobody else may take the HIL link
        self.hil = hil_link or UdpLink(hil, system_id=VEHICLE_SYSTEM_ID, component_id=dialect.MAV_COMP_ID_AUTOPILOT1, tlog=hil_log, peer_system=SIM_SYSTEM_ID)
        self.params_path = Path(params_path) if params_path else None
        self._startup_problems: list[str] = []
        if params_text is None and self.params_path is not None and self.params_path.exists():
            params_text = self.params_path.read_text()
        if params_text:
            self._startup_problems = self.autopilot.params.load_text(params_text, source=str(self.params_path or "params"))
        self.server = GroundStationServer(self.autopilot, self.origin, system_id=VEHICLE_SYSTEM_ID, store_params=self._store_params,
                                          gcs_system_ids=gcs_system_ids)
        self.gcs = gcs_link
        if gcs and gcs_link is None:
            gcs_log = TlogWriter(gcs_tlog, time.time) if gcs_tlog else None
            self.gcs = UdpLink(gcs, system_id=VEHICLE_SYSTEM_ID, component_id=dialect.MAV_COMP_ID_AUTOPILOT1, tlog=gcs_log)
        self.signing = signing
        self._signing_saved_at = -1e9
        if signing is not None and self.gcs is not None:
            from drivers.mavlink.signing import sign_link

            sign_link(self.gcs, signing, clock=clock)
        self.record = _Record(self.autopilot.actuation.layout.n)
        #: keep every period's outputs in memory for save() (a run's report, a replay); off on a
        #: vehicle that flies for hours (the flight recorder keeps everything on disk instead)
        self.keep_record = keep_record
        self.esc = None
        self.can_thrusters = links is not None and links.thrusters == "can"
        self._can_sensor_msgs: list = []
        if links is not None and links.uses_can:
            from drivers.can.thrusters import PilotEscLink

            self.esc = PilotEscLink(links, self.autopilot.actuation.layout.n, scenario.step_s, clock=clock, link=can_link)
            self.esc.sent_hook = self._sent_can
            if self.can_thrusters:
                self.autopilot.arming_checks.append(self.esc.arming_check)
                self.server.esc_telemetry = lambda: self.esc.telemetry
        self._hil_beat_at = -1e9
        self._last_frame_at = -1e9
        self._hil_silent = False
        self._esc_check_at = -1e9
        self._silent_escs: set[int] = set(self.esc.esc_ids) if self.esc is not None else set()
        self._escs_seen = False
        self.cycles = 0
        self.cycle_s: collections.deque[float] = collections.deque(maxlen=100_000)  # the newest, for statistics
        self._stop = False
        self._mission_index = -1
        self._last_actuator: bytes | None = None
        self._pending: list = []
        self.spin_s = 0.002
        self._spin_until = 0.0
        self.loop_alive_at = time.monotonic()
        self.watchdog = LoopWatchdog(self)
        if hil_link is None:  # a live pilot: compile the pipeline now, not in its first armed cycle
            warm_up(scenario, law)
        self.recorder = None
        if record_dir is not None:
            from drivers.recorder import Recorder

            self.recorder = Recorder(record_dir, clock=clock)
            self.recorder.write_meta(
                {"scenario": scenario.source, "law": law, "links": links.source if links is not None and links.source else "",
                 "params": self.autopilot.params.to_text(), "started_unix_s": clock(), "gcs_system_ids": list(gcs_system_ids)}
            )
        self.resent = 0

    # ----------------------------------------------------------------------------------

    def _store_params(self, text: str) -> None:
        if self.params_path is None:
            return
        tmp = self.params_path.with_suffix(self.params_path.suffix + ".tmp")
        tmp.write_text(text)
        os.replace(tmp, self.params_path)  # atomic: a crash leaves the old file or the new one

    def stamp(self) -> float:
        """The time a message is handled at: the clock in whole µs, strictly increasing (the
        recorder writes the same times, so a replay hands them back)."""
        if self.recorder is not None:
            return self.recorder.stamp()
        us = max(int(self.clock() * 1e6), self._last_us + 1)
        self._last_us = us
        return us / 1e6

    def _send_hil(self, msg):
        packet = self.hil.send(msg)
        if packet is not None and self.recorder is not None:
            self.recorder.mavlink("hil", packet, self.stamp())
        return packet

    def _sent_can(self, frames) -> None:
        if self.recorder is not None:
            self.recorder.can(frames, self.stamp())

    def stop(self, *_args) -> None:
        self._stop = True

    def _send_gcs(self, messages) -> None:
        if self.gcs is None:
            return
        for msg in messages:
            packet = self.gcs.send(msg)
            if packet is not None and self.recorder is not None:
                self.recorder.mavlink("gcs", packet, self.stamp())

    def _inbound(self, link: str, msg) -> float:
        now = self.stamp()
        if self.recorder is not None:
            self.recorder.mavlink(link, bytes(msg.get_msgbuf()), now)
        return now

    def _on_can(self) -> None:
        for frame in self.esc.link.recv(0.0):
            now = self.stamp()
            if self.recorder is not None:
                self.recorder.can([frame], now)
            self.on_can_frame(frame, now)

    def on_can_frame(self, frame, now: float) -> None:
        """One CAN frame, received at ``now``."""
        got = self.esc.handle_frame(frame, now)
        if got is not None:
            self._can_sensor_msgs.append(got)

    def _on_hil(self) -> bool:
        """Handle what the HIL link has; whether a frame was answered."""
        if self.esc is not None:
            self._on_can()  # what came on the bus before this frame belongs to it
        answered = False
        for msg in self.hil.recv(0.0):
            answered |= self.on_hil_message(msg, self._inbound("hil", msg))
        return answered

    def on_hil_message(self, msg, now: float) -> bool:
        """One message from the plant, received at ``now``; whether it closed a frame."""
        if msg.get_type() == "HIL_SENSOR" and msg.time_usec == self.decoder.last_tick_usec and self._last_actuator is not None:
            self.hil.send_bytes(self._last_actuator)  # the plant re-sent a frame: our answer was lost
            self.resent += 1
            return False
        samples, tick = self.decoder.decode(msg)
        self._pending.extend(samples)
        if tick is None:
            return False
        if self._can_sensor_msgs:  # CAN sensors: dated by their arrival, this tick
            from drivers.can.dronecan_codec import samples_from

            for got in self._can_sensor_msgs:
                self._pending.extend(samples_from(got, tick, delays_s=self.delays, names=self.can_names))
            self._can_sensor_msgs.clear()
        # the frame's samples arrived with it: at its time
        self.autopilot.push(self._pending, tick)
        self._pending.clear()
        started = time.perf_counter()
        self._t_control = tick
        self.server.check_timeouts(now)
        self._last_frame_at = now
        out = self.autopilot.cycle(tick, link_t=now)
        if self.can_thrusters:  # thrusters on CAN: the HIL message then only closes the step
            self.esc.command(self.cycles, out.commands.raw_command)
        self._last_actuator = self._send_hil(hil_actuator_controls(tick, out.commands.normalised, armed=out.armed, lockstep=True))
        self.cycle_s.append(time.perf_counter() - started)
        self.cycles += 1
        if self.keep_record:
            self.record.add(out)
        replies = self.server.on_cycle(out)
        if self.autopilot.mission and self.autopilot.mission_current != self._mission_index:
            self._mission_index = self.autopilot.mission_current
            try:
                self.server.missions.set_current(self.autopilot.mission[self._mission_index].seq)
                replies.append(self.server.missions.mission_current())
            except ValueError:
                pass
        for event in out.events:
            self.log(f"[{event.t:9.3f}] {event.severity.name}: {event.text}")
        self._send_gcs(replies)
        return True

    def _watch_escs(self, now: float) -> None:
        """Tell the operator when an ESC falls silent or comes back."""
        silent = set(self.esc.silent(now))
        if silent == self._silent_escs:
            return
        gone, back = sorted(silent - self._silent_escs), sorted(self._silent_escs - silent)
        messages = []
        if gone and self._escs_seen:
            messages.append(statustext(dialect.MAV_SEVERITY_CRITICAL if self.autopilot.armed else dialect.MAV_SEVERITY_WARNING,
                                       f"ESC node {', '.join(map(str, gone))} silent"))
        if back:
            messages.append(statustext(dialect.MAV_SEVERITY_INFO, f"ESC node {', '.join(map(str, back))} heard"))
            self._escs_seen = True
        self._silent_escs = silent
        for msg in messages:
            self.log(f"ESCs: {msg.text}")
        self._send_gcs(messages)

    def _on_gcs(self) -> None:
        for msg in self.gcs.recv(0.0):
            self.on_gcs_message(msg, self._inbound("gcs", msg))

    def on_gcs_message(self, msg, now: float) -> None:
        """One message from a ground station, received at ``now``."""
        refused = self.server.counters.unauthorised
        self._send_gcs(self.server.handle(msg, now))
        if self.server.counters.unauthorised > refused:
            sender = msg.get_srcSystem()
            n = self.server.refused_senders[sender]
            if n == 1 or n % 1000 == 0:  # logged, not flooded
                self.log(f"GCS link: ignored {msg.get_type()} from system {sender}, not a configured ground station ({n} so far)")
        # a command may have produced events (arming, modes): tell the operator now
        pending = self.autopilot._pending
        if pending:
            self._send_gcs([statustext(int(e.severity), e.text) for e in pending])
            for e in pending:
                self.log(f"[{e.t:9.3f}] {e.severity.name}: {e.text}")
            pending.clear()

    def alive(self) -> None:
        """The loop is turning: tell the watchdog, and hear from it if it had to step in."""
        self.loop_alive_at = time.monotonic()
        tripped = self.watchdog.tripped_at
        if tripped is not None:
            self.watchdog.tripped_at = None
            self.autopilot.watchdog_tripped(self.loop_alive_at - tripped + self.watchdog.timeout_s)
            pending = self.autopilot._pending
            self._send_gcs([statustext(int(e.severity), e.text) for e in pending])
            for e in pending:
                self.log(f"[{e.t:9.3f}] {e.severity.name}: {e.text}")
            pending.clear()

    def housekeeping(self, now: float) -> None:
        """What the pilot does on its own between messages: telemetry, the ESC watch, the
        pre-start heartbeat to the plant, the HIL watch. It sends, and changes nothing a
        cycle reads."""
        if self.recorder is not None:
            self.recorder.flush_due(self.recorder.stamp())
        if self.cycles:
            silent = now - self._last_frame_at
            if silent > HIL_SILENT_S and not self._hil_silent:
                self._hil_silent = True
                text = f"HIL link silent {silent:.1f} s: no sensor frames"
                self.log(f"pilot: {text}")
                self._send_gcs([statustext(dialect.MAV_SEVERITY_CRITICAL, text)])
            elif silent <= HIL_SILENT_S and self._hil_silent:
                self._hil_silent = False
                self.log("pilot: HIL link back")
                self._send_gcs([statustext(dialect.MAV_SEVERITY_NOTICE, "HIL link back")])
        if self.esc is not None:
            self.esc.housekeeping(now)
            if self.can_thrusters and now - self._esc_check_at >= 0.5:
                self._esc_check_at = now
                self._watch_escs(now)
            if self.can_thrusters and self.cycles == 0 and self.hil.peer is not None and now - self._hil_beat_at >= 0.5:
                # before the first frame, tell the plant whether we are armed (it waits for it)
                self._hil_beat_at = now
                self._send_hil(self.server.heartbeat())
        if self.signing is not None and self.gcs is not None and now - self._signing_saved_at >= 5.0:
            from drivers.mavlink.signing import save_timestamp

            save_timestamp(self.gcs.mav, self.signing)
            self._signing_saved_at = now
        if self.gcs is not None:
            if self.cycles and self.cycles % 100 == 0:
                self.server.load_permille = int(1000 * np.median(list(itertools.islice(reversed(self.cycle_s), 100))) / self.scenario.step_s)
                self.server.link_errors = self.gcs.parser.counters.bad + self.hil.parser.counters.bad
            self._send_gcs(self.server.poll(now))

    def serve(self, *, duration_s: float | None = None) -> None:
        """Run until :meth:`stop` (SIGINT, SIGTERM) or ``duration_s`` of wall time."""
        ends = None if duration_s is None else self.clock() + duration_s
        for problem in self._startup_problems:
            self._send_gcs([statustext(dialect.MAV_SEVERITY_WARNING, problem[-50:])])
            self.log(f"params: {problem}")
        sockets = [self.hil.sock] + ([self.gcs.sock] if self.gcs is not None else [])
        self.alive()
        self.watchdog.start()
        while not self._stop:
            self.alive()
            now = self.clock()
            if ends is not None and now >= ends:
                break
            if self.esc is not None:
                self._on_can()
            self.housekeeping(now)
            if self._spin_until > time.perf_counter():
                # lockstep: the next frame comes within a fraction of a millisecond; polling
                # for it is cheaper than waking up from select
                if self._on_hil():
                    self._spin_until = time.perf_counter() + self.spin_s
                ready, _, _ = select.select(sockets[1:], [], [], 0.0) if len(sockets) > 1 else ([], [], [])
            else:
                try:
                    ready, _, _ = select.select(sockets, [], [], 0.02)
                except InterruptedError:
                    continue
            if self.hil.sock in ready and self._on_hil():
                self._spin_until = time.perf_counter() + self.spin_s
            if self.gcs is not None and self.gcs.sock in ready:
                self._on_gcs()

    def save(self, path: str | Path) -> None:
        events = self.autopilot.events
        self.record.save(
            path,
            {
                "event_t": np.array([e.t for e in events]),
                "event_severity": np.array([int(e.severity) for e in events], dtype=np.int64),
                "event_text": np.array([e.text for e in events]),
                "cycle_s": np.array(self.cycle_s),
                "law": np.array(self.autopilot.law_name),
            },
        )

    def counters(self) -> dict[str, dict[str, int]]:
        out = {"hil_link": self.hil.counters.as_dict(), "hil_parser": self.hil.parser.counters.as_dict(), "frames": self.decoder.counters.as_dict()}
        if self.gcs is not None:
            out |= {"gcs_link": self.gcs.counters.as_dict(), "gcs_parser": self.gcs.parser.counters.as_dict(), "gcs": self.server.counters.as_dict(),
                    "params": self.server.params.counters.as_dict(), "missions": self.server.missions.counters.as_dict()}
        if self.signing is not None and self.gcs is not None:
            out["signing"] = self.gcs.mav.signing_counters.as_dict()
        if self.esc is not None:
            out |= {"can_bus": self.esc.link.counters.as_dict(), "dronecan": self.esc.node.counters.as_dict(),
                    "escs": {"commands_sent": self.esc.commands_sent, "unknown_nodes": self.esc.unknown_nodes,
                             "foreign_frames": self.esc.foreign_frames}}
        return out

    def close(self) -> None:
        self.watchdog.stop()
        if self.signing is not None and self.gcs is not None:
            from drivers.mavlink.signing import save_timestamp

            save_timestamp(self.gcs.mav, self.signing)
        if self.recorder is not None:
            self.recorder.close()
        self.hil.close()
        if self.esc is not None:
            self.esc.close()
        if self.gcs is not None:
            self.gcs.close()


def install_signal_handlers(pilot: Pilot) -> None:
    signal.signal(signal.SIGTERM, pilot.stop)
    signal.signal(signal.SIGINT, pilot.stop)


__all__ = ["Pilot", "install_signal_handlers", "sensor_delays"]
