"""MAVSDK-Python (4.x, the native binding), a second ground station we did not write, flies
the MAVLink SITL.

``auvbridge pilot`` (real time) and ``auvbridge sim --realtime --speed 2`` run as
subprocesses on free loopback ports, with the pilot's GCS link pointed at the port MAVSDK
listens on (``udpin://``). MAVSDK is a ground station of system 245, not 255; no
``--gcs-sysid`` is given: the vehicle serves it as ArduSub does with ``SYSID_ENFORCE`` 0
(its default), and MAVSDK itself sets ``SYSID_MYGCS`` to its own id, so its heartbeat is
the one the GCS failsafe listens to.

MAVSDK connects, reads the telemetry it offers (position, attitude, battery, armed, flight
mode, home), downloads the parameter table, gets and sets ``WP_SPEED``, arms, uploads a
mission through MissionRaw (item 0 home; MAV_FRAME_GLOBAL_RELATIVE_ALT_INT waypoints below
the surface), downloads it back, and flies it in AUTO. The vehicle must reach every
waypoint, by MissionRaw's progress and by the position MAVSDK reads.

MAVSDK 4.1 reads an ArduPilot submarine's modes with its copter table (AUTO is its
"Mission", ALT_HOLD "Altctl", MANUAL "Unknown") and cannot set a mode on one:
MissionRaw.start_mission fails ("Cannot translate flight mode to ArduPilot mode, for
MAV_TYPE: 12"). AUTO is then set as ArduSub's ground stations set it, MAV_CMD_DO_SET_MODE
with the custom mode, sent and acknowledged through MAVSDK's MavlinkDirect.

What MAVSDK saw, and what it logged, is written to a transcript under ``tmp_path`` and
copied to ``out/mavsdk-session.txt`` when ``out/`` is writable.
"""

from __future__ import annotations

import ast
import asyncio
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

try:
    import mavsdk
    from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk, Vehicle
    from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
    from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync, MavlinkMessage
    from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawAsync, MissionRawError
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

    MAVSDK_MISSING = None
except Exception as exc:  # not installed, or its native library does not load here
    MAVSDK_MISSING = f"{type(exc).__name__}: {exc}"

from autopilot.modes import Mode
from drivers.mavlink.hil import Origin
from drivers.mavlink.protocol import dialect

pytestmark = [
    pytest.mark.skipif(
        MAVSDK_MISSING is not None,
        reason=f"MAVSDK-Python cannot be imported ({MAVSDK_MISSING}); install it: .venv/bin/pip install 'mavsdk==4.1.0'",
    ),
    pytest.mark.timing,  # a real-time (wall-paced) flight
]

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = "bluerov2-heavy-mission"  # the plant starts 1 m deep; the pilot flies its autopilot
TRANSCRIPT = ROOT / "out" / "mavsdk-session.txt"
SPEED = 2  # simulated seconds per wall second
PILOT_START_S = 120.0  # the pilot's first start compiles its numba kernels (cached afterwards)
SIM_START_S = 120.0  # and so does the plant's, before it says it is ready
MAVSDK_SYSTEM_ID = 245  # MAVSDK's ground station, by default
WP_SPEED_M_S = 0.8
#: the mission after home, (north, east, depth) m from the vehicle's home, hold s at each
WAYPOINTS_NED = ((3.0, 0.0, 1.5), (3.0, 2.5, 2.0))
HOLD_S = 1.0
#: how close the position MAVSDK reads must come to each waypoint (m, horizontal and depth)
REACHED_M = 0.5


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class _Process:
    """A subprocess of ours, its merged output collected by a thread; stopped by its group."""

    def __init__(self, name: str, argv: list[str], *, cwd: Path, env: dict[str, str]):
        self.name = name
        self.lines: list[str] = []
        self._lock = threading.Lock()
        self.proc = subprocess.Popen(argv, cwd=cwd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, bufsize=1, start_new_session=True)
        self._reader = threading.Thread(target=self._read, name=f"read-{name}", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in iter(self.proc.stdout.readline, ""):
            with self._lock:
                self.lines.append(line)

    def text(self) -> str:
        with self._lock:
            return "".join(self.lines)

    def wait_for(self, needle: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if needle in self.text():
                return
            if self.proc.poll() is not None:
                self._reader.join(timeout=2.0)
                if needle in self.text():
                    return
                raise AssertionError(f"{self.name} exited ({self.proc.returncode}) before saying {needle!r}:\n{self.text()[-2000:]}")
            time.sleep(0.05)
        raise AssertionError(f"{self.name} did not say {needle!r} within {timeout_s:g} s:\n{self.text()[-2000:]}")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                pass
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)  # the group we started, stragglers included
        except ProcessLookupError:
            pass
        self.proc.wait(timeout=5.0)
        self._reader.join(timeout=2.0)


class _Transcript:
    """What MAVSDK saw, one line per event, timed from the start of the session."""

    def __init__(self):
        self.started = time.monotonic()
        self.lines: list[str] = []
        self._lock = threading.Lock()

    def __call__(self, text: str) -> None:
        with self._lock:
            self.lines.append(f"{time.monotonic() - self.started:7.2f} s  {text}")

    def text(self) -> str:
        with self._lock:
            return "\n".join(self.lines) + "\n"


async def _bounded(awaitable, timeout_s: float, what: str):
    """``awaitable`` within ``timeout_s`` of wall time, or a failure that says what timed out."""
    try:
        return await asyncio.wait_for(awaitable, timeout_s)
    except asyncio.TimeoutError:
        raise AssertionError(f"MAVSDK: {what} did not finish within {timeout_s:g} s") from None


async def _first(generator, timeout_s: float, what: str, predicate=lambda _: True):
    """The first value of a MAVSDK subscription that ``predicate`` accepts, within ``timeout_s``."""

    async def first():
        async for value in generator:
            if predicate(value):
                return value

    try:
        return await _bounded(first(), timeout_s, what)
    finally:
        await generator.aclose()


def _depth_m(position) -> float:
    return -float(position.relative_altitude_m)


async def _session(port: int, say: _Transcript, seen: dict) -> None:
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    seen["our_system_id"] = config.system_id
    say(f"MAVSDK {mavsdk.__version__}, ground station system {config.system_id}, component {config.component_id}")
    async with Mavsdk(config) as sdk:
        url = f"udpin://127.0.0.1:{port}"
        await _bounded(sdk.add_any_connection(url), 5.0, f"add_any_connection({url})")
        say(f"listening on {url}")
        system = await _bounded(sdk.first_autopilot(timeout_s=30.0), 35.0, "first_autopilot")
        assert system is not None, "MAVSDK found no autopilot in 30 s"
        seen["system_id"] = await system.get_system_id()
        seen["autopilot"] = await system.autopilot_type()
        seen["vehicle"] = await system.vehicle_type()
        say(f"autopilot found: system {seen['system_id']}, {seen['autopilot']!r}, {seen['vehicle']!r}, "
            f"components {await _bounded(system.component_ids(), 5.0, 'component_ids')}")

        telemetry, param, action, mission = TelemetryAsync(system), ParamAsync(system), ActionAsync(system), MissionRawAsync(system)
        texts: list[str] = []

        async def collect_texts():
            async for text in telemetry.subscribe_status_text():
                texts.append(text.text)
                say(f"STATUSTEXT {text.type.name}: {text.text}")

        text_task = asyncio.create_task(collect_texts())
        try:
            await _fly(system, telemetry, param, action, mission, say, seen, texts)
        finally:
            text_task.cancel()
            await asyncio.gather(text_task, return_exceptions=True)
            seen["texts"] = texts
            for plugin in (telemetry, param, action, mission):
                plugin.destroy()


async def _fly(system, telemetry, param, action, mission, say, seen, texts: list[str]) -> None:
    # --- telemetry -----------------------------------------------------------------------
    position = await _first(telemetry.subscribe_position(), 15.0, "a position")
    say(f"position: lat {position.latitude_deg:.7f} lon {position.longitude_deg:.7f}, "
        f"relative altitude {position.relative_altitude_m:.2f} m, absolute {position.absolute_altitude_m:.2f} m")
    attitude = await _first(telemetry.subscribe_attitude_euler(), 10.0, "an attitude")
    say(f"attitude: roll {attitude.roll_deg:.2f} pitch {attitude.pitch_deg:.2f} yaw {attitude.yaw_deg:.2f} deg")
    battery = await _first(telemetry.subscribe_battery(), 10.0, "a battery reading")
    say(f"battery: {battery.voltage_v:.2f} V, {battery.remaining_percent:.1f} %")
    armed = await _first(telemetry.subscribe_armed(), 10.0, "armed")
    say(f"armed: {armed}")
    mode = await _first(telemetry.subscribe_flight_mode(), 10.0, "a flight mode")
    say(f"flight mode: {mode.name}")
    # the vehicle sends HOME_POSITION when asked (MAVSDK asks once, on connecting), as ArduPilot
    # does: its subscription may have nothing new to say, the last value is what counts
    home = await _bounded(telemetry.home(), 10.0, "home")
    if home.latitude_deg == 0.0 and home.longitude_deg == 0.0:
        home = await _first(telemetry.subscribe_home(), 15.0, "the home position")
    say(f"home: lat {home.latitude_deg:.7f} lon {home.longitude_deg:.7f}, absolute altitude {home.absolute_altitude_m:.2f} m")
    seen.update(position=position, attitude=attitude, battery=battery, armed=armed, mode=mode, home=home)

    # --- parameters ----------------------------------------------------------------------
    asked = time.monotonic()
    table = await _bounded(param.get_all_params(), 30.0, "get_all_params")
    seen["all_params"] = {p.name: p.value for p in (*table.int_params, *table.float_params)}
    seen["all_params_s"] = time.monotonic() - asked
    say(f"all parameters: {len(table.int_params)} int, {len(table.float_params)} float, {len(table.custom_params)} custom, "
        f"in {seen['all_params_s']:.2f} s")
    before = await _bounded(param.get_param_float("WP_SPEED"), 10.0, "get_param_float(WP_SPEED)")
    say(f"param WP_SPEED = {before:g}")
    await _bounded(param.set_param_float("WP_SPEED", WP_SPEED_M_S), 10.0, "set_param_float(WP_SPEED)")
    after = await _bounded(param.get_param_float("WP_SPEED"), 10.0, "get_param_float(WP_SPEED) again")
    say(f"param WP_SPEED set to {WP_SPEED_M_S:g}, read back {after:g}")
    seen.update(wp_speed_before=before, wp_speed_after=after)
    # as an ArduSub user does for MAVSDK: make its system the ground station the GCS failsafe hears
    await _bounded(param.set_param_int("SYSID_MYGCS", seen["our_system_id"]), 10.0, "set_param_int(SYSID_MYGCS)")
    seen["sysid_mygcs"] = await _bounded(param.get_param_int("SYSID_MYGCS"), 10.0, "get_param_int(SYSID_MYGCS)")
    say(f"param SYSID_MYGCS set to {seen['sysid_mygcs']}")

    # --- mission -------------------------------------------------------------------------
    origin = Origin(home.latitude_deg, home.longitude_deg, home.absolute_altitude_m)
    items = [_item(0, home.latitude_deg, home.longitude_deg, 0.0, hold_s=0.0, current=1)]
    targets = []
    for seq, (north, east, depth) in enumerate(WAYPOINTS_NED, start=1):
        lat, lon = origin.to_global(north, east)
        items.append(_item(seq, lat, lon, -depth, hold_s=HOLD_S))
        targets.append((north, east, depth))
    await _bounded(mission.upload_mission(items), 15.0, "upload_mission")
    say(f"mission uploaded: {len(items)} items (0 home, then {len(WAYPOINTS_NED)} waypoints, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)")
    for north, east, depth in targets:
        say(f"  waypoint {north:g} m N, {east:g} m E, {depth:g} m deep")
    downloaded = await _bounded(mission.download_mission(), 15.0, "download_mission")
    seen["downloaded"] = [(i.seq, i.frame, i.command, i.x, i.y, round(i.z, 3)) for i in downloaded]
    say(f"mission downloaded back: {seen['downloaded']}")

    # --- arm -----------------------------------------------------------------------------
    deadline = time.monotonic() + 20.0
    while True:  # the arming checks wait for the estimator to settle
        try:
            await _bounded(action.arm(), 10.0, "arm")
            break
        except ActionError as exc:
            say(f"arm refused: {exc}")
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(1.0)
    seen["armed_after"] = await _first(telemetry.subscribe_armed(), 5.0, "armed true", lambda a: a)
    say("armed")

    # --- AUTO: fly it ----------------------------------------------------------------------
    progress_seen: list[tuple[int, int]] = []
    closest = [math.inf] * len(targets)

    async def follow_progress():
        async for progress in mission.subscribe_mission_progress():
            if not progress_seen or progress_seen[-1] != (progress.current, progress.total):
                progress_seen.append((progress.current, progress.total))
                say(f"mission progress: {progress.current}/{progress.total}")

    async def follow_position():
        last_said = -math.inf
        async for p in telemetry.subscribe_position():
            north, east = origin.to_local(p.latitude_deg, p.longitude_deg)
            depth = _depth_m(p)
            for i, (tn, te, td) in enumerate(targets):
                closest[i] = min(closest[i], math.hypot(math.hypot(north - tn, east - te), depth - td))
            if time.monotonic() - last_said >= 1.0:
                last_said = time.monotonic()
                say(f"position: {north:6.2f} m N {east:6.2f} m E {depth:5.2f} m deep")

    progress_task = asyncio.create_task(follow_progress())
    position_task = asyncio.create_task(follow_position())
    try:
        try:
            await _bounded(mission.start_mission(), 10.0, "start_mission")
            seen["started_by"] = "MissionRaw.start_mission"
        except MissionRawError as exc:
            # MAVSDK 4.1 maps its "Mission" mode to ArduPilot's for copters, planes and rovers
            # only (a submarine, MAV_TYPE 12, it cannot translate): ArduSub's AUTO by MAVLink
            say(f"start_mission failed: {exc}; setting AUTO by COMMAND_LONG MAV_CMD_DO_SET_MODE instead")
            ack = await _set_mode(system, seen["system_id"], Mode.AUTO)
            say(f"COMMAND_ACK: {ack}")
            assert ack.get("result") == dialect.MAV_RESULT_ACCEPTED, ack
            seen["started_by"] = "MAV_CMD_DO_SET_MODE AUTO (MavlinkDirect.send_command)"
        say(f"AUTO by {seen['started_by']}")
        mode = await _first(telemetry.subscribe_flight_mode(), 5.0, "flight mode MISSION", lambda m: m == FlightMode.MISSION)
        say(f"mission started; flight mode {mode.name}")
        seen["mode_after_start"] = mode

        async def finished():
            while not await mission.is_mission_finished():
                failsafes = [t for t in texts if "Failsafe" in t]
                # a real-time pilot starved of CPU for 0.5 s disarms (its watchdog): say so now
                assert not failsafes, f"the vehicle failed safe mid-mission: {failsafes}"
                await asyncio.sleep(0.2)

        # 3 m then 2.5 m at 0.8 m/s with a hold at each: about 15 simulated seconds, ~8 s of wall time
        await _bounded(finished(), 40.0, "the mission (is_mission_finished)")
        say("mission finished (is_mission_finished)")
        await asyncio.sleep(0.5)
    finally:
        for task in (progress_task, position_task):
            task.cancel()
        await asyncio.gather(progress_task, position_task, return_exceptions=True)
    seen.update(progress=progress_seen, closest=closest)
    say("closest approach to each waypoint: " + ", ".join(f"{d:.2f} m" for d in closest))

    await _bounded(action.disarm(), 10.0, "disarm")
    seen["armed_end"] = await _first(telemetry.subscribe_armed(), 5.0, "armed false", lambda a: not a)
    say("disarmed")


async def _set_mode(system, target: int, mode: int) -> dict:
    """ArduSub's custom mode by MAV_CMD_DO_SET_MODE, sent and acknowledged through MAVSDK's
    MavlinkDirect (MAVSDK retransmits until the COMMAND_ACK); the ack's fields."""
    direct = MavlinkDirectAsync(system)
    try:
        fields = {"target_system": target, "target_component": dialect.MAV_COMP_ID_AUTOPILOT1, "command": dialect.MAV_CMD_DO_SET_MODE,
                  "confirmation": 0, "param1": float(dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), "param2": float(int(mode)),
                  "param3": 0.0, "param4": 0.0, "param5": 0.0, "param6": 0.0, "param7": 0.0}
        command = MavlinkMessage(message_name="COMMAND_LONG", target_system_id=target, target_component_id=dialect.MAV_COMP_ID_AUTOPILOT1,
                                 fields_json=json.dumps(fields))
        ack = await _bounded(direct.send_command(command), 10.0, "send_command(MAV_CMD_DO_SET_MODE)")
        return json.loads(ack.fields_json) if ack.fields_json else {}
    finally:
        direct.destroy()


def _item(seq: int, lat: float, lon: float, altitude_m: float, *, hold_s: float, current: int = 0):
    return MissionItem(
        seq=seq, frame=dialect.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command=dialect.MAV_CMD_NAV_WAYPOINT, current=current,
        autocontinue=1, param1=hold_s, param2=0.0, param3=0.0, param4=float("nan"),
        x=int(round(lat * 1e7)), y=int(round(lon * 1e7)), z=altitude_m, mission_type=dialect.MAV_MISSION_TYPE_MISSION,
    )


def _run(coroutine, timeout_s: float) -> None:
    """``coroutine`` on a loop of its own, within ``timeout_s``. MAVSDK's blocking calls run
    on the loop's executor; one still stuck in MAVSDK after a timeout is not waited for."""
    loop = asyncio.new_event_loop()
    executor = ThreadPoolExecutor(max_workers=8, thread_name_prefix="mavsdk")
    loop.set_default_executor(executor)
    try:
        loop.run_until_complete(asyncio.wait_for(coroutine, timeout_s))
    finally:
        try:
            loop.run_until_complete(loop.shutdown_asyncgens())
        finally:
            loop.close()
            executor.shutdown(wait=False, cancel_futures=True)


def _save(transcript: str, tmp_path: Path) -> None:
    (tmp_path / "mavsdk-session.txt").write_text(transcript)
    try:
        TRANSCRIPT.parent.mkdir(parents=True, exist_ok=True)
        TRANSCRIPT.write_text(transcript)
    except OSError:
        pass  # out/ is not writable here: the copy under tmp_path is the record


def test_mavsdk_flies_a_mission_on_the_sitl(tmp_path):
    hil_port, gcs_port = _free_udp_port(), _free_udp_port()
    env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")
    cli = [sys.executable, "-m", "drivers.cli"]
    say = _Transcript()

    def on_log(level, message, file, line):
        if level >= mavsdk.LogLevel.INFO:
            say(f"[MAVSDK {level.name}] {message}")
        return True  # MAVSDK prints nothing of its own

    mavsdk.log_subscribe(on_log)
    processes: list[_Process] = []
    seen: dict = {}
    try:
        pilot = _Process("pilot", [*cli, "pilot", SCENARIO, "--hil", f"udpin:127.0.0.1:{hil_port}", "--gcs", f"udpout:127.0.0.1:{gcs_port}",
                                  "--params", str(tmp_path / "params.parm")],
                         cwd=tmp_path, env=env)
        processes.append(pilot)
        pilot.wait_for(f"pilot: {SCENARIO}", PILOT_START_S)
        say(f"pilot up (GCS link udpout:127.0.0.1:{gcs_port}, no --gcs-sysid)")
        sim = _Process("sim", [*cli, "sim", SCENARIO, "--realtime", "--speed", str(SPEED), "--duration", "120",
                               "--hil", f"udpout:127.0.0.1:{hil_port}"], cwd=tmp_path, env=env)
        processes.append(sim)
        sim.wait_for(f"sim: {SCENARIO}, real time; ready", SIM_START_S)  # its frames flow from here on
        _run(_session(gcs_port, say, seen), 90.0)
    except BaseException as exc:
        say(f"FAILED: {type(exc).__name__}: {exc}")
        raise
    finally:
        mavsdk.log_unsubscribe()
        for process in reversed(processes):
            process.stop()
        for process in processes:
            said = [line for line in process.lines if not line.startswith("pilot: counters ")]
            say(f"{process.name} exited {process.proc.returncode}; its last lines:\n" + "".join(said[-8:]).rstrip())
        counters = _pilot_counters(processes[0].text()) if processes else {}
        for name in ("gcs", "params", "missions"):
            say(f"pilot counters {name}: {counters.get(name)}")
        _save(say.text(), tmp_path)

    assert seen["system_id"] == 1
    assert seen["our_system_id"] == MAVSDK_SYSTEM_ID
    assert seen["autopilot"] == Autopilot.ARDUPILOT and seen["vehicle"] == Vehicle.SUBMARINE, (seen["autopilot"], seen["vehicle"])
    assert 0.0 < _depth_m(seen["position"]) < 1.5, seen["position"]  # the plant starts 1 m deep (and floats up, disarmed)
    assert abs(seen["attitude"].roll_deg) < 10 and abs(seen["attitude"].pitch_deg) < 10, seen["attitude"]
    assert seen["battery"].voltage_v > 10.0, seen["battery"]  # a 4S pack, simulated
    assert seen["armed"] is False
    assert seen["wp_speed_after"] == pytest.approx(WP_SPEED_M_S, abs=1e-4) and seen["wp_speed_before"] != pytest.approx(WP_SPEED_M_S, abs=1e-4)
    assert seen["sysid_mygcs"] == MAVSDK_SYSTEM_ID
    assert {"WP_SPEED", "SYSID_MYGCS", "SYSID_ENFORCE"} <= set(seen["all_params"]), sorted(seen["all_params"])
    assert seen["all_params"]["SYSID_ENFORCE"] == 0  # ArduSub's default: MAVSDK's system is served
    # the whole table, as the vehicle wrote it to its parameter file on the first change
    table = dict(line.split(",", 1) for line in (tmp_path / "params.parm").read_text().splitlines() if line and not line.startswith("#"))
    assert set(seen["all_params"]) == set(table), set(table) ^ set(seen["all_params"])
    assert [row[0] for row in seen["downloaded"]] == list(range(len(WAYPOINTS_NED) + 1))
    assert seen["mode_after_start"] == FlightMode.MISSION
    # MAVSDK counts home among the items: the current item went 1, 2, then 3 of 3 (finished)
    n = len(WAYPOINTS_NED) + 1
    currents = [current for current, _ in seen["progress"]]
    assert currents[-n:] == list(range(1, n + 1)) and all(total == n for _, total in seen["progress"]), seen["progress"]
    assert all(d < REACHED_M for d in seen["closest"]), seen["closest"]
    assert seen["armed_end"] is False
    assert not any("Failsafe" in t for t in seen["texts"]), seen["texts"]
    # once SYSID_MYGCS was MAVSDK's system, its heartbeats were the ground station's
    gcs = counters.get("gcs", {})
    assert gcs.get("heartbeats", 0) > 0 and gcs.get("refused", 0) == 0, gcs


def _pilot_counters(output: str) -> dict:
    """The counters the pilot prints as it exits ({} if it did not)."""
    for line in reversed(output.splitlines()):
        if line.startswith("pilot: counters "):
            return ast.literal_eval(line.removeprefix("pilot: counters "))
    return {}
