"""``auvbridge run``: the MAVLink SITL as two processes on loopback, flown by a scripted
ground station, with the same report as ``compare``.

1. ``auvbridge pilot`` starts (HIL link ``udpin`` on a free port, GCS link ``udpout`` to
   the scripted ground station's port).
2. The ground station (:class:`ScriptedGcs`, pymavlink's dialect on our UDP link) waits for
   the vehicle's heartbeat, uploads the scenario's mission if it has one, sets AUTO and
   arms, each confirmed by its ``COMMAND_ACK``, heartbeating at 1 Hz throughout.
3. ``auvbridge sim`` starts and flies the scenario in lockstep; the pilot's setup is
   complete before the first frame, so the run is deterministic.
4. When the simulator has finished, the ground station disarms and the pilot is stopped
   (SIGTERM); both write their records, which become the run's
   :class:`~sitl.runner.RunResult`, and the report.
"""

from __future__ import annotations

import select
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from autopilot.errors import AuvbridgeError
from autopilot.loop import Mode
from drivers.mavlink.link import UdpLink
from drivers.mavlink.protocol import GCS_SYSTEM_ID, dialect
from drivers.mavlink.statustext import Reassembler
from sitl.runner import EstimationRecord, RunResult, ThrusterRecord, nees_at_horizon
from sitl.scenario import Scenario
from sitl.verdict import FlightLog, events_from_record


#: how long a process may take to compile before it says it is ready (s)
COMPILE_WAIT_S = 600.0


class RunError(AuvbridgeError, RuntimeError):
    """The two-process run failed (a process died, the vehicle did not answer)."""


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class ScriptedGcs:
    """A ground station on ``udpin:127.0.0.1:port`` that speaks to system ``target``."""

    port: int = 0
    target: int = 1
    link: UdpLink = field(init=False)
    texts: list[str] = field(default_factory=list)
    last_heartbeat: object = None
    heartbeating: bool = True
    last_beat_sent: float | None = None
    _hb_at: float = -1e9
    #: the vehicle's time (ms since boot, from its telemetry) at our last heartbeat: in
    #: lockstep its heartbeat failsafe runs on simulated time, so we beat on it too
    _hb_vehicle_ms: int | None = None
    vehicle_ms: int | None = None
    system_id: int = GCS_SYSTEM_ID
    #: STATUSTEXT chunks (MAVLink 2's id, chunk_seq) joined back: ``texts`` holds whole texts
    _texts: Reassembler = field(default_factory=Reassembler)

    def __post_init__(self) -> None:
        self.link = UdpLink(f"udpin:127.0.0.1:{self.port}", system_id=self.system_id, component_id=dialect.MAV_COMP_ID_MISSIONPLANNER)
        self.port = self.link.address[1]

    def beat(self) -> None:
        """Our heartbeat, once a second of wall time or of the vehicle's time, whichever
        comes first (a lockstep vehicle's second can be a few wall milliseconds)."""
        now = time.monotonic()
        vehicle_due = self.vehicle_ms is not None and (self._hb_vehicle_ms is None or self.vehicle_ms - self._hb_vehicle_ms >= 1000)
        if self.heartbeating and (now - self._hb_at >= 1.0 or vehicle_due) and self.link.peer is not None:
            self.link.send(dialect.MAVLink_heartbeat_message(dialect.MAV_TYPE_GCS, dialect.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
            self._hb_at = now
            self._hb_vehicle_ms = self.vehicle_ms
            self.last_beat_sent = now

    def pump(self, timeout_s: float = 0.05) -> list:
        self.beat()
        messages = self.link.recv(timeout_s)
        for msg in messages:
            kind = msg.get_type()
            if kind == "HEARTBEAT" and msg.get_srcSystem() == self.target:
                self.last_heartbeat = msg
            elif kind == "STATUSTEXT":
                whole = self._texts.add(msg)
                if whole is not None:
                    self.texts.append(whole)
            elif kind == "ATTITUDE" and msg.get_srcSystem() == self.target:
                self.vehicle_ms = msg.time_boot_ms
        if self.vehicle_ms is not None:
            self.beat()
        return messages

    def request_interval(self, message_id: int, rate_hz: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL; the COMMAND_ACK result."""
        return self.command(dialect.MAV_CMD_SET_MESSAGE_INTERVAL, message_id, 1e6 / rate_hz)

    def wait_for(self, kind: str, timeout_s: float, predicate=lambda m: True, *, alive: Callable[[], bool] | None = None):
        """The first ``kind`` message that ``predicate`` accepts; RunError after ``timeout_s``
        or as soon as ``alive`` says the vehicle's process has gone."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if alive is not None and not alive():
                raise RunError(f"the vehicle's process exited while waiting for {kind}")
            for msg in self.pump(0.05):
                if msg.get_type() == kind and predicate(msg):
                    return msg
        raise RunError(f"no {kind} from the vehicle in {timeout_s:g} s")

    def command(self, command: int, *params: float, timeout_s: float = 5.0) -> int:
        """Send a COMMAND_LONG; its COMMAND_ACK result."""
        p = list(params) + [0.0] * (7 - len(params))
        self.link.send(dialect.MAVLink_command_long_message(self.target, dialect.MAV_COMP_ID_AUTOPILOT1, command, 0, *p))
        # the target's answer: with several vehicles on the link, another's ACK is not ours
        ack = self.wait_for("COMMAND_ACK", timeout_s, lambda m: m.command == command and m.get_srcSystem() == self.target)
        return ack.result

    def set_mode(self, mode: int) -> int:
        return self.command(dialect.MAV_CMD_DO_SET_MODE, dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)

    def arm(self, arm: bool = True) -> int:
        return self.command(dialect.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0)

    def set_param(self, name: str, value: float, timeout_s: float = 5.0) -> float:
        self.link.send(dialect.MAVLink_param_set_message(self.target, dialect.MAV_COMP_ID_AUTOPILOT1, name.encode(), value, dialect.MAV_PARAM_TYPE_REAL32))
        return self.wait_for("PARAM_VALUE", timeout_s, lambda m: m.param_id == name and m.get_srcSystem() == self.target).param_value

    def close(self) -> None:
        self.link.close()


def _cli() -> list[str]:
    return [sys.executable, "-m", "drivers.cli"]


@dataclass
class TwoProcessRun:
    result: RunResult
    wall_s: float
    files: dict[str, Path]
    texts: list[str]
    pilot_output: str
    sim_output: str


def run_two_process(
    scenario_arg: str,
    scenario: Scenario,
    law: str,
    out_dir: Path,
    *,
    timeout_s: float = 600.0,
    log=print,
    on_running: Callable[[dict[str, tuple[str, int]]], None] | None = None,
    links: str | None = None,
    pilot_args: tuple[str, ...] = (),
) -> TwoProcessRun:
    """Fly ``law`` on ``scenario`` (``scenario_arg`` is how the processes load it) as two
    processes in lockstep; ``on_running`` is called with the pilot's addresses
    ({"hil": ..., "gcs": ...}) once the simulator steps.

    Both processes compile before the vehicle is armed: the pilot heartbeats only once it
    has, the simulator says "ready" and waits for a line on its standard input, which it is
    given once the vehicle is armed (with CAN thrusters: before, since the vehicle must hear
    the plant's ESCs to arm)."""
    if scenario.actuators.mode != "thrusters":
        raise RunError(f"{scenario.name} flies ideal actuators, which only the in-process loop has; "
                       f"fly it with `auvbridge compare {scenario_arg}`, or give the scenario [actuators] mode = \"thrusters\"")
    out_dir.mkdir(parents=True, exist_ok=True)
    files = {
        "hil_tlog": out_dir / "hil.tlog",
        "gcs_tlog": out_dir / "gcs.tlog",
        "pilot_record": out_dir / "pilot.npz",
        "truth": out_dir / "truth.npz",
        "params": out_dir / "params.parm",
        "record": out_dir / "record",
    }
    for path in files.values():
        if path.is_dir():
            for child in path.iterdir():
                child.unlink()
        else:
            path.unlink(missing_ok=True)
    gcs = ScriptedGcs()
    hil_port = free_udp_port()
    pilot_cmd = _cli() + [
        "pilot", scenario_arg, "--law", law, "--lockstep", "--hil", f"udpin:127.0.0.1:{hil_port}", "--gcs", f"udpout:127.0.0.1:{gcs.port}",
        "--record", str(files["pilot_record"]), "--hil-tlog", str(files["hil_tlog"]), "--gcs-tlog", str(files["gcs_tlog"]),
        "--params", str(files["params"]), "--record-dir", str(files["record"]), *pilot_args,
    ]
    sim_cmd = _cli() + ["sim", scenario_arg, "--hil", f"udpout:127.0.0.1:{hil_port}", "--truth", str(files["truth"]), "--wait-start"]
    can_thrusters = False
    if links is not None:
        from drivers.can.links import load_links

        can_thrusters = load_links(links).thrusters == "can"
        pilot_cmd += ["--links", links]
        sim_cmd += ["--links", links]
    started = time.perf_counter()
    pilot = subprocess.Popen(pilot_cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    sim = None
    try:
        try:
            # the pilot heartbeats once compiled: on an empty numba cache and a busy machine that
            # can take minutes, so the wait is long (it ends at once if the pilot exits)
            gcs.wait_for("HEARTBEAT", COMPILE_WAIT_S, lambda m: m.get_srcSystem() == gcs.target, alive=lambda: pilot.poll() is None)
        except RunError as exc:
            output = pilot.communicate(timeout=10)[0] if pilot.poll() is not None else ""
            raise RunError(f"{exc}; the pilot said:\n{output[-2000:]}") from None
        # a lockstep vehicle's second can be a few wall milliseconds: hear its clock often
        gcs.request_interval(dialect.MAVLINK_MSG_ID_ATTITUDE, 50.0)
        sim = subprocess.Popen(sim_cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        _wait_ready(sim, gcs, COMPILE_WAIT_S)
        if scenario.mission:
            upload_mission(gcs, scenario)
        if gcs.set_mode(Mode.AUTO) != dialect.MAV_RESULT_ACCEPTED:
            raise RunError(f"the vehicle refused AUTO; it said: {gcs.texts[-3:]}")
        if can_thrusters:
            # the plant's ESCs must be heard on the bus before the vehicle arms; the plant waits
            # for the armed heartbeat before its first step, so the run is still deterministic
            _start(sim)
            arm_until = time.monotonic() + 60.0
            while (result := gcs.arm(True)) != dialect.MAV_RESULT_ACCEPTED:
                if time.monotonic() > arm_until or sim.poll() is not None:
                    raise RunError(f"the vehicle would not arm (result {result}); it said: {gcs.texts[-3:]}")
                gcs.pump(0.5)
        else:
            if (result := gcs.arm(True)) != dialect.MAV_RESULT_ACCEPTED:
                raise RunError(f"the vehicle refused to arm (result {result}); it said: {gcs.texts[-3:]}")
            _start(sim)
        log(f"run: {law}: vehicle armed in AUTO; simulating {scenario.duration_s:g} s in lockstep")
        if on_running is not None:
            on_running({"hil": ("127.0.0.1", hil_port), "gcs": gcs.link.peer, "pilot_pid": pilot.pid, "sim_pid": sim.pid,
                        "vehicle_ms": lambda: gcs.vehicle_ms})
        deadline = time.monotonic() + timeout_s
        while sim.poll() is None:
            if pilot.poll() is not None:
                raise RunError(f"the pilot exited early ({pilot.returncode})")
            if time.monotonic() > deadline:
                raise RunError(f"the simulation took longer than {timeout_s:g} s")
            gcs.pump(0.1)
        sim_output = sim.stdout.read()
        if sim.returncode != 0:
            raise RunError(f"the simulator failed ({sim.returncode}):\n{sim_output}")
        gcs.arm(False)
        pilot.terminate()
        pilot_output, _ = pilot.communicate(timeout=60)
        if pilot.returncode != 0:
            raise RunError(f"the pilot failed ({pilot.returncode}):\n{pilot_output}")
    finally:
        for proc in (sim, pilot):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
        gcs.close()
    stepping_wall = float(np.load(files["truth"])["wall_s"])
    result = result_from_records(scenario, law, files["truth"], files["pilot_record"], wall_s=stepping_wall, mission_flown=bool(scenario.mission))
    return TwoProcessRun(result, time.perf_counter() - started, files, gcs.texts, pilot_output, sim_output)


def _wait_ready(sim: subprocess.Popen, gcs: ScriptedGcs, timeout_s: float) -> None:
    """Until the simulator says it is ready (compiled), heartbeating to the vehicle meanwhile."""
    deadline = time.monotonic() + timeout_s
    said = []
    while time.monotonic() < deadline:
        if sim.poll() is not None:
            raise RunError(f"the simulator exited before it was ready ({sim.returncode}):\n{''.join(said)}{sim.stdout.read()[-2000:]}")
        ready, _, _ = select.select([sim.stdout], [], [], 0.05)
        if ready:
            line = sim.stdout.readline()
            said.append(line)
            if line.rstrip().endswith("ready"):
                return
        gcs.pump(0.0)
    raise RunError(f"the simulator was not ready in {timeout_s:g} s")


def _start(sim: subprocess.Popen) -> None:
    sim.stdin.write("start\n")
    sim.stdin.flush()
    sim.stdin.close()


def upload_mission(gcs: ScriptedGcs, scenario: Scenario, timeout_s: float = 10.0) -> None:
    """The scenario's waypoints as a mission (item 0 home, then MAV_FRAME_LOCAL_NED items),
    by the mission protocol; AUTO then flies it."""
    from drivers.mavlink.hil import Origin

    origin = Origin(*scenario.origin)
    items = [(origin.lat_deg, origin.lon_deg, 0.0, dialect.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0.0)]
    for north, east, down in scenario.mission:
        lat, lon = origin.to_global(north, east)
        items.append((lat, lon, -down, dialect.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, scenario.mission_hold_s))
    target = (gcs.target, dialect.MAV_COMP_ID_AUTOPILOT1)
    gcs.link.send(dialect.MAVLink_mission_count_message(*target, len(items), dialect.MAV_MISSION_TYPE_MISSION))
    sent = set()
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for msg in gcs.pump(0.05):
            kind = msg.get_type()
            if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
                lat, lon, alt, frame, hold_s = items[msg.seq]
                gcs.link.send(
                    dialect.MAVLink_mission_item_int_message(
                        *target, msg.seq, frame, dialect.MAV_CMD_NAV_WAYPOINT, 0, 1, hold_s, 0.0, 0.0, float("nan"),
                        int(round(lat * 1e7)), int(round(lon * 1e7)), alt, dialect.MAV_MISSION_TYPE_MISSION,
                    )
                )
                sent.add(msg.seq)
            elif kind == "MISSION_ACK":
                if msg.type != dialect.MAV_MISSION_ACCEPTED:
                    raise RunError(f"mission refused (MAV_MISSION_RESULT {msg.type})")
                gcs.set_param("AUTO_TRAJ", 0)
                return
    raise RunError(f"mission upload did not finish in {timeout_s:g} s ({len(sent)} of {len(items)} items requested)")


def result_from_records(scenario: Scenario, law: str, truth_path: Path, pilot_path: Path, *, wall_s: float = 0.0,
                        mission_flown: bool = False) -> RunResult:
    """The run as :func:`sitl.runner.run_closed_loop` would have returned it, from the
    simulator's truth and the pilot's record (matched by time). Arming is what reached the
    plant; the events are the pilot's."""
    truth = np.load(truth_path)
    pilot = np.load(pilot_path)
    t = truth["t"]
    index = {round(v * 1e6): i for i, v in enumerate(pilot["t"])}
    rows = np.array([index.get(round(v * 1e6), -1) for v in t])
    if np.any(rows < 0):
        missing = int(np.sum(rows < 0))
        raise RunError(f"the pilot's record lacks {missing} of the simulator's {len(t)} steps")

    def p(key):
        return pilot[key][rows]

    x_truth = np.concatenate((truth["eta_ned"], truth["nu_body"]), axis=1)
    dt = scenario.step_s
    nees = np.empty(len(t))
    P = p("P")
    horizon_t = p("horizon_t")
    horizon_x = p("horizon_x")
    for k in range(len(t)):
        nees[k] = nees_at_horizon(_HorizonView(horizon_t[k], horizon_x[k].copy(), P[k]), x_truth, k, dt)
    estimation = EstimationRecord(p("eta"), p("nu"), np.diagonal(P, axis1=1, axis2=2).copy(), nees, p("health").astype(np.int8), {}, {})
    thrusters = ThrusterRecord(
        tuple(str(n) for n in truth["names"]), p("forces"), truth["pwm_us"], truth["thrust_n"], p("saturated"), truth["f_min"], truth["f_max"]
    )
    law_model = scenario.law(law)
    return RunResult(
        scenario=scenario.name,
        law=law,
        gains=law_model.gains(),
        t=t,
        eta_ned=truth["eta_ned"],
        nu_body=truth["nu_body"],
        eta_d_ned=p("eta_d"),
        eta_dot_d_ned=p("eta_dot_d"),
        tau_body=p("tau"),
        tau_applied=truth["tau_applied"],
        actuators="thrusters",
        thrusters=thrusters,
        estimation=estimation,
        wall_s=wall_s,
        flight=FlightLog(truth["armed"].astype(bool), events_from_record(pilot["event_t"], pilot["event_severity"], pilot["event_text"]),
                         mission_total=len(scenario.mission) if mission_flown else 0),
    )


@dataclass(frozen=True)
class _HorizonView:
    horizon_t: float
    horizon_x: np.ndarray
    P: np.ndarray
