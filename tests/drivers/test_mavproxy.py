"""MAVProxy, a ground station we did not write, flies the MAVLink SITL.

``auvbridge pilot`` and ``auvbridge sim --realtime`` run as subprocesses on free loopback
ports, and ``mavproxy.py`` is driven as a person drives it, by lines on its standard input
(MAVProxy reads stdin only when interactive: ``--non-interactive`` and ``--daemon`` leave
it unread). What the vehicle does is read apart from MAVProxy's own display: MAVProxy
forwards the vehicle's messages (``--out``) to a listener of ours. MAVProxy's output, with
the commands typed into it, is saved to ``out/mavproxy-session.txt`` (the mission session's
to ``out/mavproxy-mission-session.txt``), with the time the parameter download took.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from drivers.mavlink.link import UdpLink, dialect

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = "bluerov2-heavy-path1"
TRANSCRIPT = ROOT / "out" / "mavproxy-session.txt"
#: the pilot's first start compiles its numba kernels (cached afterwards)
PILOT_START_S = 120.0
#: so does the plant's (its sensors' and thrusters' kernels: seconds on a fresh machine); it
#: says it is ready when they are compiled, before its first step
SIM_START_S = 120.0
OFFSET_BODY_M = (5.0, 0.0, 0.0)  # `position 5 0 0`: 5 m ahead of the vehicle
WP_SPEED_M_S = 0.8


def _mavproxy_script() -> Path | None:
    beside = Path(sys.executable).parent / "mavproxy.py"
    if beside.exists():
        return beside
    found = shutil.which("mavproxy.py")
    return Path(found) if found else None


MAVPROXY = _mavproxy_script()

pytestmark = pytest.mark.skipif(
    MAVPROXY is None, reason="mavproxy.py is not installed (make test installs it: pip install --no-deps 'MAVProxy==1.8.75')"
)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class _Process:
    """A subprocess whose merged stdout/stderr is collected line by line by a thread."""

    def __init__(self, name: str, argv: list[str], *, cwd: Path, env: dict[str, str], stdin: bool = False):
        self.name = name
        self.lines: list[str] = []
        self.stamps: list[float] = []  # time.monotonic() at which each line was read (or noted)
        self._lock = threading.Lock()
        self.proc = subprocess.Popen(
            argv,
            cwd=cwd,
            env=env,
            stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
            start_new_session=True,  # its own group: a child it forks (MAVProxy's logger) goes with it
        )
        self._reader = threading.Thread(target=self._read, name=f"read-{name}", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in iter(self.proc.stdout.readline, ""):
            with self._lock:
                self.lines.append(line)
                self.stamps.append(time.monotonic())

    def mark(self) -> int:
        with self._lock:
            return len(self.lines)

    def note(self, text: str) -> None:
        """Put a line of ours into the transcript (the commands typed; stdin is not echoed)."""
        with self._lock:
            self.lines.append(text + "\n")
            self.stamps.append(time.monotonic())

    def text(self, since: int = 0) -> str:
        with self._lock:
            return "".join(self.lines[since:])

    def stamp_of(self, pattern: str, *, since: int = 0) -> float:
        """When the first line after ``since`` matching ``pattern`` was read (time.monotonic())."""
        regex = re.compile(pattern)
        with self._lock:
            for line, stamp in zip(self.lines[since:], self.stamps[since:]):
                if regex.search(line):
                    return stamp
        raise AssertionError(f"{self.name} printed no line matching {pattern!r}")

    def wait_for(self, pattern: str, timeout_s: float, *, since: int = 0, idle=None) -> re.Match:
        """The first match of ``pattern`` in the output after line ``since``, within ``timeout_s``."""
        regex = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            found = regex.search(self.text(since))
            if found:
                return found
            if self.proc.poll() is not None:
                self._reader.join(timeout=2.0)
                found = regex.search(self.text(since))
                if found:
                    return found
                raise AssertionError(f"{self.name} exited ({self.proc.returncode}) before printing {pattern!r}")
            if idle is not None:
                idle()
            time.sleep(0.05)
        raise AssertionError(f"{self.name} did not print {pattern!r} within {timeout_s:g} s")

    def send(self, line: str) -> int:
        """Type ``line`` into the process; returns the output mark of what answers it."""
        self.note(f"-> {line}")
        mark = self.mark()
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        return mark

    def stop(self) -> None:
        if self.proc.stdin is not None and not self.proc.stdin.closed:
            try:
                self.proc.stdin.close()  # MAVProxy quits at the end of its input
            except OSError:
                pass
        if self.proc.poll() is None:
            try:
                self.proc.wait(timeout=3.0)
            except subprocess.TimeoutExpired:
                self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            pass
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)  # the group we started, stragglers included
        except ProcessLookupError:
            pass
        self.proc.wait(timeout=5.0)
        self._reader.join(timeout=2.0)


class _Listener:
    """What the vehicle says, as MAVProxy forwards it to us: its position estimate and heading."""

    def __init__(self):
        self.link = UdpLink("udpin:127.0.0.1:0", system_id=254, component_id=190)
        self.position_ned: np.ndarray | None = None
        self.yaw: float | None = None
        self.params: dict[str, float] = {}
        self.param_values = 0  # PARAM_VALUE messages heard
        self.reached: list[int] = []  # MISSION_ITEM_REACHED seqs, in order
        self.mission_acks: list[int] = []  # MISSION_ACK results (to MAVProxy's uploads)
        self.unsupported_commands: set[int] = set()
        self.rc_channels = None
        self.servo_output = None

    @property
    def endpoint(self) -> str:
        host, port = self.link.address
        return f"udpout:{host}:{port}"

    def drain(self) -> None:
        for _ in range(50):  # bounded: at most 50 x 256 datagrams a call
            messages = self.link.recv(0.0)
            if not messages:
                return
            for msg in messages:
                kind = msg.get_type()
                if kind == "LOCAL_POSITION_NED":
                    self.position_ned = np.array([msg.x, msg.y, msg.z])
                elif kind == "ATTITUDE":
                    self.yaw = msg.yaw
                elif kind == "PARAM_VALUE":
                    name = msg.param_id.decode() if isinstance(msg.param_id, bytes) else msg.param_id
                    self.params[name.rstrip("\x00")] = msg.param_value
                    self.param_values += 1
                elif kind == "MISSION_ITEM_REACHED":
                    self.reached.append(msg.seq)
                elif kind == "MISSION_ACK":
                    self.mission_acks.append(msg.type)
                elif kind == "COMMAND_ACK" and msg.result == dialect.MAV_RESULT_UNSUPPORTED:
                    self.unsupported_commands.add(msg.command)
                elif kind == "RC_CHANNELS":
                    self.rc_channels = msg
                elif kind == "SERVO_OUTPUT_RAW":
                    self.servo_output = msg

    def close(self) -> None:
        self.link.close()


def _target_of_body_offset(position_ned: np.ndarray, yaw: float, offset_body: tuple[float, float, float]) -> np.ndarray:
    """Where a MAV_FRAME_BODY_NED position target points: the offset turned by the heading
    only (ArduPilot's reading), from the vehicle's position; never above the surface."""
    c, s = math.cos(yaw), math.sin(yaw)
    x, y, z = offset_body
    target = position_ned + np.array([c * x - s * y, s * x + c * y, z])
    target[2] = max(target[2], 0.0)
    return target


def _save(processes: list[_Process], transcript: Path = TRANSCRIPT) -> str:
    mavproxy = next((p for p in processes if p.name == "mavproxy"), None)
    text = mavproxy.text() if mavproxy is not None else "(MAVProxy did not start)\n"
    transcript.parent.mkdir(parents=True, exist_ok=True)
    transcript.write_text("# MAVProxy's output; '-> ' lines are the commands typed into it\n" + text)
    return text


def _parameter_download(mavproxy: _Process, listener: _Listener) -> float:
    """MAVProxy's parameter download at connection, s: from its "Detected vehicle" line to its
    "Received N parameters" line, noted into the transcript (timing goals live in ``make
    bench``, not here). It must come by MAVFTP: MAVProxy marks that "(ftp)", and the vehicle
    sent no PARAM_VALUE, which a fallback to PARAM_REQUEST_LIST (or to fetching the missing
    parameters one by one) would have streamed through MAVProxy to the listener."""
    mark = mavproxy.mark()
    mavproxy.wait_for(r"Detected vehicle 1:1", 60.0, since=mark)
    mavproxy.wait_for(r"MANUAL> |Mode MANUAL", 10.0, since=mark)
    # MAVProxy asks for the parameters by MAVFTP first (then by PARAM_REQUEST_LIST, should that fail)
    received = mavproxy.wait_for(r"Received (\d+) parameters( \(ftp\))?", 45.0, since=mark, idle=listener.drain)
    seconds = mavproxy.stamp_of(r"Received \d+ parameters", since=mark) - mavproxy.stamp_of(r"Detected vehicle 1:1", since=mark)
    listener.drain()
    mavproxy.note(
        f"# parameter download: {seconds:.3f} s from 'Detected vehicle' to '{received.group(0)}'; "
        f"PARAM_VALUE messages the vehicle sent meanwhile: {listener.param_values}"
    )
    assert received.group(2), f"the parameters did not come by MAVFTP: {received.group(0)!r}"
    assert listener.param_values == 0, f"the vehicle streamed {listener.param_values} PARAM_VALUE: a fallback from MAVFTP"
    return seconds


def test_mavproxy_flies_the_sitl(tmp_path):
    hil_port, gcs_port = _free_udp_port(), _free_udp_port()
    env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")
    cli = [sys.executable, "-m", "drivers.cli"]
    processes: list[_Process] = []
    listener = _Listener()
    started = time.monotonic()
    try:
        pilot = _Process(
            "pilot",
            [*cli, "pilot", SCENARIO, "--law", "computed-torque", "--hil", f"udpin:127.0.0.1:{hil_port}", "--gcs", f"udpout:127.0.0.1:{gcs_port}"],
            cwd=tmp_path,
            env=env,
        )
        processes.append(pilot)
        pilot.wait_for(r"pilot: " + SCENARIO, PILOT_START_S)
        sim = _Process(
            "sim",
            [*cli, "sim", SCENARIO, "--realtime", "--speed", "2", "--duration", "120", "--hil", f"udpout:127.0.0.1:{hil_port}"],
            cwd=tmp_path,
            env=env,
        )
        processes.append(sim)
        sim.wait_for(r"sim: " + SCENARIO + r", real time; ready", SIM_START_S)  # its frames flow from here on
        # HOME in tmp_path: no ~/.mavinit.scr or other state of whoever runs the tests
        mavproxy = _Process(
            "mavproxy",
            [sys.executable, str(MAVPROXY), f"--master=udpin:127.0.0.1:{gcs_port}", f"--out={listener.endpoint}"],
            cwd=tmp_path,
            env=dict(env, HOME=str(tmp_path)),
            stdin=True,
        )
        processes.append(mavproxy)

        params_s = _parameter_download(mavproxy, listener)

        mark = mavproxy.send("param show WP_SPEED")
        shown = mavproxy.wait_for(r"WP_SPEED[ \t]+([-+.0-9eE]+)", 10.0, since=mark)
        assert float(shown.group(1)) != pytest.approx(WP_SPEED_M_S)
        mavproxy.send(f"param set WP_SPEED {WP_SPEED_M_S}")
        for _ in range(100):  # the vehicle's PARAM_VALUE, as the listener hears it
            listener.drain()
            if listener.params.get("WP_SPEED") == pytest.approx(WP_SPEED_M_S):
                break
            time.sleep(0.05)
        assert listener.params.get("WP_SPEED") == pytest.approx(WP_SPEED_M_S), listener.params.get("WP_SPEED")
        mark = mavproxy.send("param show WP_SPEED")
        shown = mavproxy.wait_for(r"WP_SPEED[ \t]+([-+.0-9eE]+)", 10.0, since=mark)
        assert float(shown.group(1)) == pytest.approx(WP_SPEED_M_S)

        mark = mavproxy.send("mode GUIDED")
        mavproxy.wait_for(r"Mode GUIDED", 10.0, since=mark)

        armed = False
        for _ in range(10):  # the arming checks wait for the estimator to settle
            mark = mavproxy.send("arm throttle")
            try:
                mavproxy.wait_for(r"\bARMED\b", 3.0, since=mark)
                armed = True
                break
            except AssertionError:
                continue
        assert armed, "the vehicle did not arm after 10 tries"

        position = yaw = None
        for _ in range(100):
            listener.drain()
            position, yaw = listener.position_ned, listener.yaw
            if position is not None and yaw is not None:
                break
            time.sleep(0.05)
        assert position is not None and yaw is not None, "no LOCAL_POSITION_NED or ATTITUDE forwarded by MAVProxy"
        target = _target_of_body_offset(position, yaw, OFFSET_BODY_M)
        start_distance = float(np.linalg.norm(target - position))
        mark = mavproxy.send("position " + " ".join(f"{v:g}" for v in OFFSET_BODY_M))
        mavproxy.wait_for(r"x:5\.0+, y:0\.0+, z:0\.0+", 5.0, since=mark)

        # 5 m at 0.8 m/s is about 7 simulated seconds, 3.5 s of wall time at --speed 2
        distances = [start_distance]
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and distances[-1] > 0.5:
            time.sleep(0.2)
            listener.drain()
            distances.append(float(np.linalg.norm(target - listener.position_ned)))
        mavproxy.send("status LOCAL_POSITION_NED")
        time.sleep(0.5)
        print(
            f"\nmavproxy: from {np.round(position, 2)} (yaw {math.degrees(yaw):.1f} deg) to {np.round(target, 2)}: "
            f"distance {start_distance:.2f} m -> {distances[-1]:.2f} m in {len(distances) - 1} polls; "
            f"session {time.monotonic() - started:.1f} s; commands the vehicle called unsupported: {sorted(listener.unsupported_commands)}"
        )
        assert distances[-1] < 0.5, f"the vehicle did not close on the target: distances {np.round(distances, 2).tolist()}"

        # RC override as ArduSub maps it: 3 throttle, 4 yaw; MAVProxy sends 0 (release) on the
        # channels it has not set, and repeats the override while one is set. Throttle and yaw
        # because they put no moment on the hull: the vertical thrusters share the throttle
        # alike, and the horizontal ones' yaw forces cancel. Forward or lateral would (the
        # horizontal thrusters sit 8.5 cm below the origin against a 1 cm righting arm): in
        # MANUAL, with nothing holding the attitude, the vehicle would pitch or roll over.
        mark = mavproxy.send("mode MANUAL")
        mavproxy.wait_for(r"Mode MANUAL", 10.0, since=mark)
        mavproxy.send("rc 3 1700")
        mavproxy.send("rc 4 1600")

        def rc_is(throttle: int, yaw: int, timeout_s: float = 5.0) -> bool:
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                listener.drain()
                rc = listener.rc_channels
                if rc is not None and (rc.chan3_raw, rc.chan4_raw) == (throttle, yaw):
                    return True
                time.sleep(0.05)
            return False

        assert rc_is(1700, 1600), listener.rc_channels
        # the first SERVO_OUTPUT_RAW (2 Hz) after the override: yaw on the horizontal
        # thrusters (1-4), throttle on the vertical ones (5, 6 of the six it carries)
        moving: list[int] = []
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            listener.drain()
            out = listener.servo_output
            if out is None:
                time.sleep(0.05)
                continue
            moving = [out.servo1_raw, out.servo2_raw, out.servo3_raw, out.servo4_raw, out.servo5_raw, out.servo6_raw]
            if all(abs(pwm - 1500) > 25 for pwm in moving):
                break
            time.sleep(0.05)
        assert all(abs(pwm - 1500) > 25 for pwm in moving), moving  # the sticks drive the thrusters in MANUAL
        mavproxy.send("rc clear")
        assert rc_is(1500, 1500), listener.rc_channels

        # who we are: MAVProxy's `version` asks for AUTOPILOT_VERSION
        from drivers.mavlink import telemetry

        mavproxy.send("version")
        time.sleep(1.0)
        mark = mavproxy.send("status AUTOPILOT_VERSION")
        shown = mavproxy.wait_for(r"AUTOPILOT_VERSION \{capabilities : (\d+), flight_sw_version : (\d+).*?flight_custom_version : \[([0-9, ]+)\]", 10.0, since=mark)
        assert int(shown.group(2)) == telemetry.version_number(telemetry.package_version())
        assert bytes(int(v) for v in shown.group(3).split(",")).decode() == telemetry.git_hash()
        assert int(shown.group(1)) & dialect.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        print(f"mavproxy: parameter download {params_s:.2f} s; RC override 3 1700, 4 1600 -> outputs {moving}")
    except BaseException:
        for process in processes:
            if process.name != "mavproxy":
                print(f"\n----- {process.name} -----\n{process.text()}")
        print(f"\n----- mavproxy (saved to {TRANSCRIPT}) -----\n{_save(processes)}")
        raise
    finally:
        for process in reversed(processes):
            process.stop()
        listener.close()
        _save(processes)


#: the mission session's transcript, beside the first session's
MISSION_TRANSCRIPT = ROOT / "out" / "mavproxy-mission-session.txt"
#: the waypoints after home: (north, east, depth) m from the origin (home, at the surface)
MISSION_NED = ((2.0, 0.0, 1.0), (2.0, 2.0, 1.5), (0.0, 2.0, 1.0))
MISSION_RADIUS_M = 0.5  # each waypoint's acceptance radius (param2)


def _write_qgc_wpl(path: Path, origin, waypoints_ned) -> None:
    """A QGC WPL 110 file as MAVProxy's `wp save` writes one for ArduPilot: item 0 home
    (MAV_FRAME_GLOBAL, altitude above MSL), then MAV_CMD_NAV_WAYPOINT items in
    MAV_FRAME_GLOBAL_RELATIVE_ALT, depth as negative altitude (ArduSub's convention)."""
    # columns: INDEX CURRENT_WP COORD_FRAME COMMAND PARAM1..4 LAT LON ALT AUTOCONTINUE, tab-separated
    rows = [(0, 1, dialect.MAV_FRAME_GLOBAL, dialect.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, origin.lat_deg, origin.lon_deg, origin.alt_m, 1)]
    for seq, (north, east, depth) in enumerate(waypoints_ned, start=1):
        lat, lon = origin.to_global(north, east)
        # hold 0 s, acceptance radius, pass radius 0, yaw 0 deg (north)
        rows.append((seq, 0, dialect.MAV_FRAME_GLOBAL_RELATIVE_ALT, dialect.MAV_CMD_NAV_WAYPOINT, 0, MISSION_RADIUS_M, 0, 0, lat, lon, -depth, 1))
    lines = ["QGC WPL 110"]
    for row in rows:
        *head, lat, lon, alt, autocontinue = row
        lines.append("\t".join([*(f"{v:g}" for v in head), f"{lat:.8f}", f"{lon:.8f}", f"{alt:g}", str(autocontinue)]))
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.timing  # a real-time (wall-paced) flight
def test_mavproxy_flies_a_loaded_mission(tmp_path):
    """`wp load` of a QGC WPL file, `arm throttle`, `mode AUTO`: the vehicle flies the uploaded
    mission (not its built-in path) and says so waypoint by waypoint, as ArduSub does."""
    from drivers.sim import origin_of
    from sitl.scenario import load_scenario

    origin = origin_of(load_scenario(SCENARIO))
    mission_file = tmp_path / "dive.waypoints"
    _write_qgc_wpl(mission_file, origin, MISSION_NED)
    hil_port, gcs_port = _free_udp_port(), _free_udp_port()
    env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")
    cli = [sys.executable, "-m", "drivers.cli"]
    processes: list[_Process] = []
    listener = _Listener()
    started = time.monotonic()
    try:
        pilot = _Process(
            "pilot",
            [*cli, "pilot", SCENARIO, "--law", "computed-torque", "--hil", f"udpin:127.0.0.1:{hil_port}", "--gcs", f"udpout:127.0.0.1:{gcs_port}"],
            cwd=tmp_path,
            env=env,
        )
        processes.append(pilot)
        pilot.wait_for(r"pilot: " + SCENARIO, PILOT_START_S)
        sim = _Process(
            "sim",
            [*cli, "sim", SCENARIO, "--realtime", "--speed", "2", "--duration", "120", "--hil", f"udpout:127.0.0.1:{hil_port}"],
            cwd=tmp_path,
            env=env,
        )
        processes.append(sim)
        sim.wait_for(r"sim: " + SCENARIO + r", real time; ready", SIM_START_S)  # its frames flow from here on
        mavproxy = _Process(
            "mavproxy",
            [sys.executable, str(MAVPROXY), f"--master=udpin:127.0.0.1:{gcs_port}", f"--out={listener.endpoint}"],
            cwd=tmp_path,
            env=dict(env, HOME=str(tmp_path)),
            stdin=True,
        )
        processes.append(mavproxy)
        params_s = _parameter_download(mavproxy, listener)

        count = len(MISSION_NED) + 1
        mark = mavproxy.send(f"wp load {mission_file}")
        mavproxy.wait_for(rf"Loaded {count} waypoints from ", 5.0, since=mark)
        mavproxy.wait_for(rf"Loaded {count} waypoints in [.0-9]+s", 10.0, since=mark)  # the last item requested and sent
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not listener.mission_acks:
            listener.drain()
            time.sleep(0.05)
        assert listener.mission_acks == [dialect.MAV_MISSION_ACCEPTED], listener.mission_acks
        assert "Mission rejected" not in mavproxy.text(mark)

        armed = False
        for _ in range(10):  # the arming checks wait for the estimator to settle
            mark = mavproxy.send("arm throttle")
            try:
                mavproxy.wait_for(r"\bARMED\b", 3.0, since=mark)
                armed = True
                break
            except AssertionError:
                continue
        assert armed, "the vehicle did not arm after 10 tries"

        mark = mavproxy.send("mode AUTO")
        mavproxy.wait_for(r"Mode AUTO", 10.0, since=mark)
        # about 6.5 m at WP_SPEED 0.5 m/s, with the turns: some 15 simulated s, 8 s of wall at --speed 2
        deadline = time.monotonic() + 40.0
        for seq in range(1, count):
            mavproxy.wait_for(rf"Reached waypoint #{seq}\b", max(deadline - time.monotonic(), 0.1), since=mark, idle=listener.drain)
        while time.monotonic() < deadline and len(listener.reached) < count - 1:
            listener.drain()
            time.sleep(0.05)
        assert listener.reached == list(range(1, count)), listener.reached
        auto_at = mavproxy.stamp_of(r"Mode AUTO", since=mark)
        after = [mavproxy.stamp_of(rf"Reached waypoint #{seq}\b", since=mark) - auto_at for seq in range(1, count)]
        mavproxy.note(
            "# mission: " + ", ".join(f"#{seq} reached {t:.1f} s" for seq, t in enumerate(after, start=1))
            + f" after 'Mode AUTO'; MISSION_ITEM_REACHED {listener.reached}"
        )

        mark = mavproxy.send("status LOCAL_POSITION_NED")
        shown = mavproxy.wait_for(r"LOCAL_POSITION_NED \{.*?x : ([-+.0-9eE]+), y : ([-+.0-9eE]+), z : ([-+.0-9eE]+)", 5.0, since=mark)
        position = np.array([float(v) for v in shown.groups()])
        last = np.array(MISSION_NED[-1])
        print(
            f"\nmavproxy: mission {MISSION_NED} flown; reached {listener.reached}; at {np.round(position, 2)}, "
            f"{np.linalg.norm(position - last):.2f} m from the last waypoint; parameter download {params_s:.2f} s; "
            f"session {time.monotonic() - started:.1f} s"
        )
        # reached within its radius; AUTO then holds it
        assert np.linalg.norm(position - last) < MISSION_RADIUS_M + 0.3, (position, last)
        assert "Mission rejected" not in mavproxy.text()
    except BaseException:
        for process in processes:
            if process.name != "mavproxy":
                print(f"\n----- {process.name} -----\n{process.text()}")
        print(f"\n----- mavproxy (saved to {MISSION_TRANSCRIPT}) -----\n{_save(processes, MISSION_TRANSCRIPT)}")
        raise
    finally:
        for process in reversed(processes):
            process.stop()
        listener.close()
        _save(processes, MISSION_TRANSCRIPT)


#: SECURITY.md's instructions, read from it: the key file's passphrase and the MAVProxy line
SECURITY_MD = ROOT / "SECURITY.md"


def _security_md_lines() -> tuple[str, str]:
    text = SECURITY_MD.read_text()
    passphrase = re.search(r"printf '%s\\n' '([^']+)' > ", text).group(1)
    typed = re.search(r"^(signing key .+?)\s*$", text, re.M).group(1).strip("`")
    return passphrase, typed


def test_mavproxy_signs_as_security_md_says(tmp_path):
    """SECURITY.md's key file and its MAVProxy line, as typed: MAVProxy splits its command
    line at spaces and hashes only the first word of an unquoted passphrase, so the vehicle
    refuses it; the quoted line (the one SECURITY.md gives) signs with the vehicle's key."""
    passphrase, typed = _security_md_lines()
    assert " " in passphrase and f'"{passphrase}"' in typed
    key = tmp_path / "gcs.key"
    key.write_text(passphrase + "\n")
    gcs_port = _free_udp_port()
    env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")
    processes: list[_Process] = []
    listener = _Listener()
    try:
        pilot = _Process(
            "pilot",
            [sys.executable, "-m", "drivers.cli", "pilot", SCENARIO, "--hil", f"udpin:127.0.0.1:{_free_udp_port()}",
             "--gcs", f"udpout:127.0.0.1:{gcs_port}", "--signing-key", str(key)],
            cwd=tmp_path, env=env,
        )
        processes.append(pilot)
        pilot.wait_for(r"pilot: " + SCENARIO, PILOT_START_S)
        mavproxy = _Process(
            "mavproxy", [sys.executable, str(MAVPROXY), f"--master=udpin:127.0.0.1:{gcs_port}", f"--out={listener.endpoint}"],
            cwd=tmp_path, env=dict(env, HOME=str(tmp_path)), stdin=True,
        )
        processes.append(mavproxy)
        mavproxy.wait_for(r"Detected vehicle 1:1", 60.0)

        def vehicle_says(value: float, timeout_s: float) -> bool:
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                listener.drain()
                if listener.params.get("WP_SPEED") == pytest.approx(value):
                    return True
                time.sleep(0.05)
            return False

        mavproxy.send("signing key " + passphrase)  # unquoted: the key of its first word
        mavproxy.send("param fetch WP_SPEED")
        assert not vehicle_says(0.5, 3.0), "a key from the first word alone was accepted"
        mavproxy.send(typed)  # SECURITY.md's line, as typed
        mavproxy.send("param fetch WP_SPEED")
        assert vehicle_says(0.5, 10.0), "the vehicle did not answer the ground station signing with its key"
        mavproxy.send("param set WP_SPEED 0.8")
        assert vehicle_says(0.8, 10.0), listener.params.get("WP_SPEED")
    except BaseException:
        for process in processes:
            print(f"\n----- {process.name} -----\n{process.text()}")
        raise
    finally:
        for process in reversed(processes):
            process.stop()
        listener.close()
