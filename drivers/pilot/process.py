"""``auvbridge pilot``: the autopilot process of a vehicle, or of the MAVLink SITL.

Two links and an optional bus: the **HIL link** (sensor frames in, ``HIL_ACTUATOR_CONTROLS``
out; control time from the frames, never the wall clock), the **GCS link**, where it is a
MAVLink vehicle (:class:`~drivers.mavlink.gcs.GroundStationServer`), and CAN (thrusters on
DroneCAN ESCs, and sensors). One thread, one ``select`` over the sockets: each closed HIL
frame runs one cycle of the :class:`~autopilot.loop.Autopilot` and is answered at once;
ground-station messages and telemetry are served in between (telemetry and the watches at
most every :data:`HOUSEKEEPING_PERIOD_S`). In lockstep, while frames come soon after the
answers, the loop polls the HIL socket for the next one before it sleeps in ``select``
(:class:`~drivers.mavlink.link.SpinPolicy`, at most :data:`LOCKSTEP_SPIN_S`).

Lockstep or real time is the pilot's to know (``lockstep``): in lockstep the plant waits for
every answer, so every timeout (the ground station's heartbeat, the sticks) runs on control
time and a wall-clock stall is only announced; in real time they run on the wall clock and
the watchdog holds the thrusters neutral and disarms.

The HIL link's tlog is stamped with control time, so two lockstep runs write identical
ones; the GCS link's with the wall clock (Unix µs), as MAVProxy and QGroundControl write.
Records of the HIL link (its tlog, the listeners such as the flight recorder) are stamped as
their packets cross it and written once the frame's answer is out, while the plant steps.
What the autopilot did each period goes to an ``.npz`` record at exit.
"""

from __future__ import annotations

import collections
import itertools
import os
import select
import signal
from pathlib import Path

import numpy as np

from autopilot.build import build_autopilot
from autopilot.configuration import AutopilotConfig
from autopilot.loop import Autopilot, Event, Mode
from autopilot.timebase import usec
from drivers.mavlink.frames import FrameDecoder, FrameLane, LaneFrame
from drivers.mavlink.gcs import GroundStationServer
from drivers.mavlink.hil import ActuatorChannels, Origin, hil_actuator_controls
from drivers.mavlink.link import SpinPolicy, StepProfile, UdpLink
from drivers.mavlink.protocol import SIM_SYSTEM_ID, VEHICLE_SYSTEM_ID, dialect
from drivers.mavlink.tlog import TlogWriter
from drivers.pilot.clock import Clock
from drivers.pilot.links import LinkListener
from drivers.pilot.record import PeriodRecord
from drivers.pilot.warmup import warm_up
from drivers.pilot.watchdog import LoopWatchdog

#: no sensor frame for this long (wall clock) once they flowed: the plant is gone, say so
HIL_SILENT_S = 1.0
#: the log tells of frames the HIL link lost at most once per this much control time (s)
LOST_FRAMES_LOG_S = 5.0
#: the longest a lockstep pilot polls for the next frame before it sleeps (s); it polls at
#: all only while frames come that soon after its answers (:class:`SpinPolicy`)
LOCKSTEP_SPIN_S = 0.0005
#: the loop's housekeeping (telemetry streams, the watches) at most this often (s), however
#: fast lockstep frames come: a stream faster than 1 kHz is sent at 1 kHz
HOUSEKEEPING_PERIOD_S = 0.001


class Pilot:
    """One vehicle's autopilot on its links. ``config`` is what it runs; ``x0`` where its
    filter starts ([eta, nu], (12,); default: the configuration's ``initial_eta``)."""

    def __init__(
        self,
        config: AutopilotConfig,
        law: str,
        *,
        hil_link,
        gcs_link=None,
        can_link=None,
        links=None,
        x0: np.ndarray | None = None,
        lockstep: bool = False,
        clock: Clock | None = None,
        log=print,
        params_text: str | None = None,
        params_path: str | Path | None = None,
        gcs_system_ids: tuple[int, ...] = (255,),
        signing=None,
        keep_record: bool = True,
        listeners: list[LinkListener] | None = None,
        system_id: int = VEHICLE_SYSTEM_ID,
    ):
        self.config = config
        #: our MAVLink system id on both links (a swarm's vehicles are 1..N)
        self.system_id = system_id
        self.clock = clock or Clock()
        self.log = log
        self.lockstep = lockstep
        self.autopilot: Autopilot = build_autopilot(config, law, x0=x0, mode=Mode.MANUAL, armed=False)
        self.origin = Origin(*config.origin)
        self.listeners: list[LinkListener] = list(listeners or [])
        self._last_us = 0
        self._t_control = 0.0
        # sensors the links put on CAN are not read from the HIL link
        names: dict[str, str] = {}
        for spec in self.autopilot.navigation.config.sensors if self.autopilot.navigation is not None else ():
            names.setdefault(spec.kind, spec.name)
        on_can = set()
        if links is not None:
            if links.sensors["pressure"] == "can":
                on_can.add("pressure")
            if links.sensors["ahrs"] == "can":
                on_can |= {"ahrs", "gyro"}  # ahrs.Solution carries both
        self.can_names = {k: v for k, v in names.items() if k in on_can}
        self.delays = config.sensor_delays()
        self.decoder = FrameDecoder(self.origin, {k: v for k, v in names.items() if k not in on_can}, self.delays, step_usec=usec(config.step_s))
        #: the decoder's lost-frame count the log has told of, and when (control time) it last did
        self._lost_told = (0, -1e9)
        self.hil = hil_link
        self.hil.defer_records = True  # written by _tell_listeners, after the answer
        self.gcs = gcs_link
        #: what the listeners have yet to hear, in order: (link, packet, stamp)
        self._unheard: list[tuple[str, bytes, float]] = []
        self.params_path = Path(params_path) if params_path else None
        self._startup_problems: list[str] = []
        if params_text is None and self.params_path is not None and self.params_path.exists():
            params_text = self.params_path.read_text()
        if params_text:
            self._startup_problems = self.autopilot.params.load_text(params_text, source=str(self.params_path or "params"))
        self.server = GroundStationServer(self.autopilot, self.origin, system_id=system_id, store_params=self._store_params,
                                          gcs_system_ids=gcs_system_ids)
        self.signing = signing
        self._signing_saved_at = -1e9
        if signing is not None and self.gcs is not None:
            from drivers.mavlink.signing import sign_link

            sign_link(self.gcs, signing, clock=self.clock.wall)
        n = self.autopilot.actuation.layout.n if self.autopilot.actuation is not None else 0
        # the cycle's PWM µs in each wire's unit, made by that wire's codec; a layout the HIL
        # message cannot carry (a channel above 16) is refused here, as the config loads
        layout = self.autopilot.actuation.layout if self.autopilot.actuation is not None else None
        self.hil_channels = ActuatorChannels.from_layout(layout, source=config.vehicle.source or None) if layout is not None else None
        self.raw_units = None
        if layout is not None and links is not None and links.uses_can:
            # only a pilot with CAN imports dronecan (0.4 s of every other pilot's start);
            # here, not in the watchdog's thread when it must stop the thrusters
            from drivers.can.dronecan_codec import RawCommandUnits, raw_command

            self.raw_units = RawCommandUnits.from_layout(layout)
            self._raw_command = raw_command
        self.record = PeriodRecord()
        #: keep every period's outputs in memory for save() (a run's report, a replay); off on a
        #: vehicle that flies for hours (the flight recorder keeps everything on disk instead)
        self.keep_record = keep_record
        self.esc = None
        self.can_thrusters = links is not None and links.thrusters == "can"
        self._can_sensor_msgs: list = []
        if links is not None and links.uses_can:
            from drivers.can.thrusters import PilotEscLink

            self.esc = PilotEscLink(links, n, config.step_s, clock=self.clock.wall, link=can_link)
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
        #: in lockstep, how long to poll the HIL link for the next frame before sleeping
        self.spin = SpinPolicy(LOCKSTEP_SPIN_S)
        self._answered_at = 0.0
        self._housekept_at = -1e9
        self.loop_alive_at = self.clock.monotonic()
        self.watchdog = LoopWatchdog(
            n_thrusters=n, armed=lambda: self.autopilot.armed, alive_at=lambda: self.loop_alive_at, neutral=self._watchdog_neutral,
            control_t=lambda: self._t_control, monotonic=self.clock.monotonic, lockstep=lockstep,
        )
        self.resent = 0
        #: the HIL link's lockstep frames read without messages (:class:`FrameLane`), when
        #: the filter takes rows (its compiled acceptance) and this class reads no message itself
        self.lane: FrameLane | None = None
        nav = self.autopilot.navigation
        if self.reads_frames_by_lane and nav is not None and nav.config.backend == "compiled" and hasattr(self.hil, "lane"):
            lane = FrameLane(self.decoder, self.hil.parser, {s.name: i for i, s in enumerate(nav.config.sensors)})
            if lane.usable:
                self.lane = lane
                self.hil.lane = lane.take

    #: whether the HIL link's frames may be read by a :class:`FrameLane` (False for a pilot
    #: that looks at each message in ``on_hil_message``)
    reads_frames_by_lane = True

    @classmethod
    def open(cls, config: AutopilotConfig, law: str, *, hil: str, gcs: str | None, hil_tlog=None, gcs_tlog=None, record_dir=None,
             meta: dict | None = None, warm: bool = True, **kwargs) -> "Pilot":
        """A live pilot on UDP (and CAN, by ``links``): compiled before it can be armed, with
        its flight recorder in ``record_dir`` (``meta`` adds to what ``record.toml`` says)."""
        clock = kwargs.pop("clock", None) or Clock()
        if warm:
            warm_up(config, law)
        holder: list[Pilot] = []
        hil_log = TlogWriter(hil_tlog, lambda: holder[0]._t_control if holder else 0.0) if hil_tlog else None
        # the plant simulates this vehicle, so it speaks as our system id (1 alone); nobody
        # else may take the HIL link
        system_id = kwargs.get("system_id", VEHICLE_SYSTEM_ID)
        plant_system = SIM_SYSTEM_ID if system_id == VEHICLE_SYSTEM_ID else system_id
        hil_link = UdpLink(hil, system_id=system_id, component_id=dialect.MAV_COMP_ID_AUTOPILOT1, tlog=hil_log, peer_system=plant_system)
        gcs_link = None
        if gcs:
            gcs_log = TlogWriter(gcs_tlog, clock.wall) if gcs_tlog else None
            gcs_link = UdpLink(gcs, system_id=system_id, component_id=dialect.MAV_COMP_ID_AUTOPILOT1, tlog=gcs_log)
            gcs_link.parser.fast = False  # a ground station's link is pymavlink's alone
        listeners = []
        recorder = None
        if record_dir is not None:
            from drivers.recorder import Recorder

            recorder = Recorder(record_dir, clock=clock.wall)
            listeners.append(recorder)
        pilot = cls(config, law, hil_link=hil_link, gcs_link=gcs_link, clock=clock, listeners=listeners, **kwargs)
        pilot.profile = hil_link.profile = StepProfile.from_environment("pilot")
        holder.append(pilot)
        pilot.recorder = recorder
        if recorder is not None:
            links = kwargs.get("links")
            recorder.write_meta(
                {"autopilot": config.source, "scenario": "", "law": law, "links": links.source if links is not None and links.source else "",
                 "params": pilot.autopilot.params.to_text(), "started_unix_s": clock.wall(),
                 "gcs_system_ids": list(kwargs.get("gcs_system_ids", (255,))), "lockstep": bool(kwargs.get("lockstep", False))} | (meta or {})
            )
        return pilot

    recorder = None
    #: where each lockstep step's wall time goes (None: not measured)
    profile: StepProfile | None = None

    # ----------------------------------------------------------------------------------
    # what crosses the links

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
        us = max(int(self.clock.wall() * 1e6), self._last_us + 1)
        self._last_us = us
        return us / 1e6

    def _heard(self, link: str, packet: bytes) -> float:
        """A packet taken from ``link``, stamped for the listeners (who hear it at
        :meth:`_tell_listeners`); the stamp."""
        now = self.stamp()
        if self.listeners:
            self._unheard.append((link, packet, now))
        return now

    def _said(self, link: str, packet: bytes | None) -> None:
        if packet is not None and self.listeners:
            self._unheard.append((link, packet, self.stamp()))

    def _tell_listeners(self) -> None:
        """The packets heard and said since the last call, to the listeners and the HIL
        link's tlog, in order and with their stamps."""
        if self._unheard:
            for link, packet, t in self._unheard:
                for listener in self.listeners:
                    listener.mavlink(link, packet, t)
            self._unheard.clear()
        self.hil.write_records()

    def _sent_can(self, frames) -> None:
        if self.listeners:
            now = self.stamp()
            for listener in self.listeners:
                listener.can(frames, now, is_rx=False)

    def _send_hil(self, msg):
        packet = self.hil.send(msg)
        self._said("hil", packet)
        return packet

    #: the commands go out before the period's accounting (``Autopilot.cycle``'s ``answer``);
    #: False: after the whole cycle, with ``autopilot.last`` this period's output
    answer_first = True

    def _send_actuators(self, tick: float, pwm_us: np.ndarray | None, armed: bool) -> bytes | None:
        """HIL_ACTUATOR_CONTROLS answering the frame at ``tick``: the thrusters' pulses on
        their channels (none without actuators). The packet sent, or None."""
        if pwm_us is None:
            return self._send_hil(hil_actuator_controls(tick, np.zeros(0), armed=armed, lockstep=True))
        packet = self.hil.send_packed(self.hil_channels.pack(self.hil.mav, tick, pwm_us, armed=armed, lockstep=True))
        self._said("hil", packet)
        return packet

    def _send_gcs(self, messages) -> None:
        if self.gcs is None:
            return
        for msg in messages:
            self._said("gcs", self.gcs.send(msg))

    def _tell(self, events) -> None:
        """Events to the operator: STATUSTEXT on the GCS link, and the log."""
        events = tuple(events)
        if not events:
            return
        self._send_gcs([msg for e in events for msg in self.server.statustexts(int(e.severity), e.text)])
        for e in events:
            self.log(f"[{e.t:9.3f}] {e.severity.name}: {e.text}")

    def _watchdog_neutral(self, packet: bytes) -> None:
        self.hil.send_bytes(packet)
        if self.esc is not None and self.can_thrusters:
            n = self.autopilot.actuation.layout.n
            self.esc.link.send(self.esc.watchdog_node.encode(self._raw_command(np.zeros(n))))

    def stop(self, *_args) -> None:
        self._stop = True

    # ----------------------------------------------------------------------------------
    # handlers: one per link

    def _on_can(self) -> None:
        for frame in self.esc.link.recv(0.0):
            now = self.stamp()
            for listener in self.listeners:
                listener.can([frame], now)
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
            if type(msg) is LaneFrame:
                answered |= self.on_lane_frame(msg)
            else:
                answered |= self.on_hil_message(msg, self._heard("hil", bytes(msg.get_msgbuf())))
        return answered

    def on_lane_frame(self, frame: LaneFrame) -> bool:
        """A frame the lane read: what :meth:`on_hil_message` does with its messages in
        turn (the attitudes pending, the HIL_SENSOR closing the frame); whether it closed one."""
        prof = self.profile
        now = 0.0
        for packet in frame.packets:
            now = self._heard("hil", packet)  # the closing HIL_SENSOR's stamp last
        if prof is not None:
            prof.lap("record")
        if len(frame.rows):
            self._pending.append(frame.rows)
        t_usec = frame.sensor_time_usec
        if t_usec == self.decoder.last_tick_usec and self._last_actuator is not None:
            self.hil.send_bytes(self._last_actuator)  # the plant re-sent a frame: our answer was lost
            self.resent += 1
            return False
        if not self.decoder.accept_tick(t_usec):
            return False
        sensor = self.lane.sensor_rows(frame)
        pending = self._pending
        if len(frame.rows) and pending[-1] is frame.rows:
            pending[-1] = frame.all_rows  # the attitudes and the HIL_SENSOR's samples in one push, in order
        else:
            pending.append(sensor)
        if prof is not None:
            prof.lap("decode")
        return self._close_frame(t_usec / 1e6, now)

    def _push_pending(self, tick: float) -> None:
        """The samples that came since the last frame, in order: decoded ones and the lane's rows."""
        samples: list = []
        for item in self._pending:
            if type(item) is not np.ndarray:
                samples.append(item)
                continue
            if samples:
                self.autopilot.push(samples, tick)
                samples = []
            self.autopilot.push_rows(item, len(item), tick)
        if samples:
            self.autopilot.push(samples, tick)
        self._pending.clear()

    def on_hil_message(self, msg, now: float) -> bool:
        """One message from the plant, received at ``now``; whether it closed a frame."""
        prof = self.profile
        if prof is not None:
            prof.lap("record")  # the stamp and the listeners (_heard)
        if msg.get_type() == "HIL_SENSOR" and msg.time_usec == self.decoder.last_tick_usec and self._last_actuator is not None:
            self.hil.send_bytes(self._last_actuator)  # the plant re-sent a frame: our answer was lost
            self.resent += 1
            return False
        samples, tick = self.decoder.decode(msg)
        self._pending.extend(samples)
        if prof is not None:
            prof.lap("decode")
        if tick is None:
            return False
        return self._close_frame(tick, now)

    def _close_frame(self, tick: float, now: float) -> bool:
        """The frame at ``tick`` (its HIL_SENSOR handled at ``now``) is whole: push what
        came with it, cycle, answer, tell; True."""
        prof = self.profile
        if prof is not None and self.cycles == 0:
            prof.restart()  # the steps start with the first frame
        if self._can_sensor_msgs:  # CAN sensors: dated by their arrival, this tick
            from drivers.can.dronecan_codec import samples_from

            for got in self._can_sensor_msgs:
                self._pending.extend(samples_from(got, tick, delays_s=self.delays, names=self.can_names))
            self._can_sensor_msgs.clear()
        # the frame's samples arrived with it: at its time
        self._push_pending(tick)
        started = self.clock.perf()
        self._t_control = tick
        self.server.check_timeouts(tick if self.lockstep else now)
        self._last_frame_at = now

        def answer(pwm_us, armed: bool) -> None:
            """The commands out as soon as they are final: the plant steps while the
            period's accounting is done."""
            if prof is not None:
                prof.lap("cycle")
            if self.can_thrusters:  # thrusters on CAN: the HIL message then only closes the step
                self.esc.command(self.cycles, self.raw_units.raw(pwm_us))
                if prof is not None:
                    prof.lap("CAN commands")
            self._last_actuator = self._send_actuators(tick, pwm_us, armed)
            self.cycle_s.append(self.clock.perf() - started)

        out = self.autopilot.cycle(tick, link_t=tick if self.lockstep else now, answer=answer if self.answer_first else None)
        if not self.answer_first:
            answer(None if out.commands is None else out.commands.pwm_us, out.armed)
        if prof is not None:
            prof.lap("accounting")  # the cycle's rest, after its answer
        self._tell_listeners()  # the plant steps meanwhile
        self.cycles += 1
        if self.keep_record:
            self.record.add(out)
        if prof is not None:
            prof.lap("record")
            prof.step()
        replies = self.server.on_cycle(out)
        if self.autopilot.mission and self.autopilot.mission_current != self._mission_index:
            self._mission_index = self.autopilot.mission_current
            try:
                self.server.missions.set_current(self.autopilot.mission[self._mission_index].seq)
                replies.append(self.server.missions.mission_current())
            except ValueError:
                pass
        lost = self.decoder.counters.lost
        if lost > self._lost_told[0] and tick - self._lost_told[1] >= LOST_FRAMES_LOG_S:
            self.log(f"pilot: HIL link lost {lost - self._lost_told[0]} sensor frames by t = {tick:.2f} s ({lost} in all)")
            self._lost_told = (lost, tick)
        for event in out.events:
            self.log(f"[{event.t:9.3f}] {event.severity.name}: {event.text}")
            if event.text.startswith("Failsafe estimator") and self.autopilot.navigation is not None:
                stale = [name for name, c in self.autopilot.navigation.counters.items() if c.stale]
                self.log(f"pilot: estimator: stale sensors {', '.join(stale) or 'none'}; HIL frames lost so far {lost}")
        self._send_gcs(replies)
        if prof is not None:
            prof.lap("telemetry")
        return True

    def _on_gcs(self) -> None:
        for msg in self.gcs.recv(0.0):
            self.on_gcs_message(msg, self._heard("gcs", bytes(msg.get_msgbuf())))

    def on_gcs_message(self, msg, now: float) -> None:
        """One message from a ground station, received at ``now``."""
        refused = self.server.counters.unauthorised
        self._send_gcs(self.server.handle(msg, now, control_t=self._t_control if self.lockstep else None))
        if self.server.counters.unauthorised > refused:
            sender = msg.get_srcSystem()
            n = self.server.refused_senders[sender]
            if n == 1 or n % 1000 == 0:  # logged, not flooded
                self.log(f"GCS link: {msg.get_type()} from system {sender}, not SYSID_MYGCS: its heartbeats keep no failsafe away and "
                         f"its sticks are refused ({n} messages so far)")
        # a command may have produced events (arming, modes): tell the operator now
        self._tell(self.autopilot.drain_events())

    # ----------------------------------------------------------------------------------
    # the loop

    def alive(self) -> None:
        """The loop is turning: tell the watchdog, and hear from it if it saw a stall."""
        now = self.clock.monotonic()
        gap = now - self.loop_alive_at
        self.loop_alive_at = now
        stalled = self.watchdog.turned(now)
        if stalled is None and self.lockstep and self.autopilot.armed and gap > self.watchdog.timeout_s:
            stalled = gap  # the loop saw it itself: the watchdog thread stood still too (a paused process)
        if stalled is not None:
            self.autopilot.watchdog_tripped(stalled, disarm=not self.lockstep)
            self._tell(self.autopilot.drain_events())

    def _watch_escs(self, now: float) -> None:
        """Tell the operator when an ESC falls silent or comes back."""
        silent = set(self.esc.silent(now))
        if silent == self._silent_escs:
            return
        gone, back = sorted(silent - self._silent_escs), sorted(self._silent_escs - silent)
        messages = []
        if gone and self._escs_seen:
            messages += self.server.statustexts(dialect.MAV_SEVERITY_CRITICAL if self.autopilot.armed else dialect.MAV_SEVERITY_WARNING,
                                                f"ESC node {', '.join(map(str, gone))} silent")
        if back:
            messages += self.server.statustexts(dialect.MAV_SEVERITY_INFO, f"ESC node {', '.join(map(str, back))} heard")
            self._escs_seen = True
        self._silent_escs = silent
        for msg in messages:
            self.log(f"ESCs: {msg.text}")
        self._send_gcs(messages)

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
                self._send_gcs(self.server.statustexts(dialect.MAV_SEVERITY_CRITICAL, text))
            elif silent <= HIL_SILENT_S and self._hil_silent:
                self._hil_silent = False
                self.log("pilot: HIL link back")
                self._send_gcs(self.server.statustexts(dialect.MAV_SEVERITY_NOTICE, "HIL link back"))
        if self.esc is not None:
            self.esc.housekeeping(now)
            if self.can_thrusters and now - self._esc_check_at >= 0.5:
                self._esc_check_at = now
                self._watch_escs(now)
            if self.can_thrusters and self.cycles == 0 and self.hil.peer is not None and now - self._hil_beat_at >= 0.5:
                # before the first frame, tell the plant whether we are armed (it waits for it,
                # announcing its ESCs, which the vehicle must hear before it may arm)
                self._hil_beat_at = now
                self._send_hil(self.server.heartbeat())
        if self.signing is not None and self.gcs is not None and now - self._signing_saved_at >= 5.0:
            from drivers.mavlink.signing import save_timestamp

            save_timestamp(self.gcs.mav, self.signing)
            self._signing_saved_at = now
        if self.gcs is not None:
            if self.cycles and self.cycles % 100 == 0:
                self.server.load_permille = int(1000 * np.median(list(itertools.islice(reversed(self.cycle_s), 100))) / self.config.step_s)
                self.server.link_errors = self.gcs.parser.counters.bad + self.hil.parser.counters.bad
            self._send_gcs(self.server.poll(now))

    def serve(self, *, duration_s: float | None = None) -> None:
        """Run until :meth:`stop` (SIGINT, SIGTERM) or ``duration_s`` of wall time."""
        wall = self.clock.wall
        ends = None if duration_s is None else wall() + duration_s
        for problem in self._startup_problems:
            self._send_gcs(self.server.statustexts(dialect.MAV_SEVERITY_WARNING, problem))
            self.log(f"params: {problem}")
        sockets = [self.hil.sock] + ([self.gcs.sock] if self.gcs is not None else [])
        self.alive()
        self.watchdog.start()
        perf = self.clock.perf
        prof = self.profile
        if prof is not None:
            prof.restart()
        while not self._stop:
            self.alive()
            now = wall()
            if ends is not None and now >= ends:
                break
            if prof is not None:
                prof.lap("loop")
            if self.esc is not None:
                self._on_can()
                if prof is not None:
                    prof.lap("CAN")
            # not every turn: a lockstep turn is a step (on the monotonic clock alive() just read)
            if self.loop_alive_at - self._housekept_at >= HOUSEKEEPING_PERIOD_S:
                self._housekept_at = self.loop_alive_at
                self.housekeeping(now)
                if prof is not None:
                    prof.lap("housekeeping")
            hil_ready = False
            if self.lockstep and self.cycles and (window := self.spin.window()) > 0.0:
                # the next frame comes soon after our answer: polling for it is cheaper than
                # waking up from select (bounded: the policy stops when frames come slowly)
                deadline = perf() + window
                poll = self.hil.poll
                while not (hil_ready := poll(0.0)) and perf() < deadline:
                    pass
            if hil_ready:
                ready = [self.hil.sock] + ([self.gcs.sock] if self.gcs is not None and self.gcs.poll(0.0) else [])
            else:
                try:
                    ready, _, _ = select.select(sockets, [], [], 0.02)
                except InterruptedError:
                    continue
            if prof is not None:
                prof.lap("wait")
            if self.hil.sock in ready:
                arrived = perf()
                if self._on_hil():
                    if self._answered_at:  # how soon after our last answer this frame came
                        self.spin.waited(arrived - self._answered_at)
                    self._answered_at = perf()
            if self.gcs is not None and self.gcs.sock in ready:
                self._on_gcs()
                if prof is not None:
                    prof.lap("ground station")
            self._tell_listeners()

    # ----------------------------------------------------------------------------------
    # at the end

    def save(self, path: str | Path) -> None:
        self.record.save(path, self.autopilot.events, np.array(self.cycle_s), self.autopilot.law_name)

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
        if self.profile is not None:
            self.profile.save()
        self.watchdog.stop()
        if self.signing is not None and self.gcs is not None:
            from drivers.mavlink.signing import save_timestamp

            save_timestamp(self.gcs.mav, self.signing)
        self._tell_listeners()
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


__all__ = ["HIL_SILENT_S", "LOCKSTEP_SPIN_S", "Event", "Pilot", "install_signal_handlers"]
