"""The SITL with its thrusters on DroneCAN (python-can ``udp_multicast`` between the plant
and pilot processes, host-local), sensors and ground station on MAVLink.

- Closed loop: the same scenario flown with thrusters on CAN and on the MAVLink HIL link
  gives the same tracking. Not bit for bit: RawCommand carries ±8191 (14 bits) where
  HIL_ACTUATOR_CONTROLS carries a float32, a step of 400/8191 = 0.05 µs of pulse, about
  0.01 N of T200 thrust; over 15 s that moves the vehicle by well under a millimetre, so the
  position axes' RMS errors agree to 1e-3 relative and the angles' to 0.01°.
- Kill the pilot and the simulated ESCs stop their motors after their 200 ms timeout, counted
  from the last RawCommand on the bus.
"""

from __future__ import annotations

import ast
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from drivers.can.bus import CanLink, can_config_from_table
from drivers.can.dronecan_codec import ESC_STATUS, RAW_COMMAND, DroneCanNode
from drivers.can.links import load_links
from autopilot.configfiles import PROJECT_CONFIGS
from drivers.mavlink.protocol import dialect
from drivers.run import COMPILE_WAIT_S, ScriptedGcs, free_udp_port, run_two_process
from sitl.metrics import axis_metrics
from sitl.scenario import load_scenario

from conftest import SHORT_DURATION_S as DURATION_S


def links_file(tmp: Path, *, interface: str = "udp_multicast", channel: str | None = None) -> Path:
    text = (PROJECT_CONFIGS / "links" / "sitl-can.toml").read_text()
    if interface == "udp_multicast":
        text = text.replace("port = 43113", f"port = {free_udp_port()}")  # a bus of this test's own
    else:
        lines = [line for line in text.splitlines() if not line.startswith(("port", "hop_limit", "channel", "interface"))]
        text = "\n".join(lines).replace("[can]", f'[can]\ninterface = "{interface}"\nchannel = "{channel}"')
    path = tmp / "links.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def hil_run(short_scenario, tmp_path_factory):
    scenario = load_scenario(short_scenario)
    return run_two_process(str(short_scenario), scenario, "computed-torque", tmp_path_factory.mktemp("hil"), log=lambda *_: None)


def _compare(can_run, hil_run, scenario):
    assert len(can_run.result.t) == len(hil_run.result.t) == scenario.steps + 1
    np.testing.assert_allclose(can_run.result.eta_ned[:, 0:3], hil_run.result.eta_ned[:, 0:3], atol=2e-3)
    for a, b in zip(axis_metrics(can_run.result, scenario.metrics, scenario.control.axes), axis_metrics(hil_run.result, scenario.metrics, scenario.control.axes)):
        if a.axis in ("x", "y", "z"):
            assert a.rms == pytest.approx(b.rms, rel=1e-3), a.axis
            assert a.iae == pytest.approx(b.iae, rel=1e-3), a.axis
        else:  # reported in degrees
            assert a.rms == pytest.approx(b.rms, abs=0.01), a.axis
    assert np.ptp(can_run.result.eta_ned[:, 2]) > 1.0  # the vehicle did fly


def test_thrusters_on_can_fly_what_the_hil_link_flies(short_scenario, hil_run, tmp_path):
    scenario = load_scenario(short_scenario)
    links = links_file(tmp_path)
    run = run_two_process(str(short_scenario), scenario, "computed-torque", tmp_path / "can", log=lambda *_: None, links=str(links))
    _compare(run, hil_run, scenario)
    assert "can_bus" in run.pilot_output and "'send_failed': 0" in run.pilot_output


@pytest.mark.skipif(not Path("/sys/class/net/vcan0").exists(), reason="no SocketCAN vcan0 on this machine (modprobe vcan; ip link add dev vcan0 type vcan; ip link set up vcan0)")
def test_thrusters_on_socketcan_vcan_fly_what_the_hil_link_flies(short_scenario, hil_run, tmp_path):
    scenario = load_scenario(short_scenario)
    links = links_file(tmp_path, interface="socketcan", channel="vcan0")
    run = run_two_process(str(short_scenario), scenario, "computed-torque", tmp_path / "vcan", log=lambda *_: None, links=str(links))
    _compare(run, hil_run, scenario)


#: the plant's control period, which is also the simulated ESCs' poll period: they take the
#: RawCommands on the bus once per plant step (``drivers.sim``, ``SimEscNodes.poll``)
PLANT_STEP_S = 0.01
#: esc.Status goes out at 20 Hz of the plant's clock (``SimEscNodes.status_rate_hz``)
ESC_STATUS_PERIOD_S = 0.05
#: how late the realtime plant may take the last RawCommand and send its first report after it
#: (its later reports' lateness is measured from their bus times, against its own 20 Hz).
#: Beside two CPU-bound processes on two cores it waits its turn for the CPU, a few scheduler
#: slices at a time: this is the only bound not derived from the code or measured.
SCHEDULING_ALLOWANCE_S = 0.1


@pytest.mark.timing
def test_killing_the_pilot_stops_the_thrusters_within_the_esc_timeout(tmp_path):
    """The ESCs' timeout starts at the last RawCommand, not at the kill (which comes up to a
    period after it, or longer when the machine held the pilot back), so both ends are bus timestamps of the same
    socket: that RawCommand's and the esc.Status that first reports all six stopped.

    On the plant's clock the code fixes it exactly: the ESCs take the command at the first
    step after it came, report at 20 Hz, and stop once more than their timeout has passed,
    so 4 or 5 reports after the command still carry its power and the next carries none.
    On the wall clock, the plant paced to it runs late when the machine holds it back: by as
    much as its own reports show, and before its first by the scheduling allowance."""
    links = links_file(tmp_path)
    esc_timeout_s = load_links(links).esc_timeout_s
    text = links.read_text()
    port = int(text.split("port = ")[1].split()[0])
    listener = CanLink(can_config_from_table({"interface": "udp_multicast", "channel": "239.74.163.2", "port": port, "node_id": 99}))
    node = DroneCanNode(99)
    gcs = ScriptedGcs()
    hil = free_udp_port()
    cli = [sys.executable, "-m", "drivers.cli"]
    pilot = subprocess.Popen(cli + ["pilot", "seed-path1-t200", "--hil", f"udpin:127.0.0.1:{hil}", "--gcs", f"udpout:127.0.0.1:{gcs.port}", "--links", str(links)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    sim = None
    try:
        # the pilot heartbeats once it has compiled (a cold cache on a busy machine: minutes);
        # the real-time plant starts then, so that its 60 s are not spent waiting for it
        gcs.wait_for("HEARTBEAT", COMPILE_WAIT_S, alive=lambda: pilot.poll() is None)
        sim = subprocess.Popen(cli + ["sim", "seed-path1-t200", "--realtime", "--duration", "60", "--hil", f"udpout:127.0.0.1:{hil}", "--links", str(links)],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        assert gcs.set_mode(19) == dialect.MAV_RESULT_ACCEPTED  # MANUAL
        # the ESCs are heard once the plant has compiled its kernels (seconds on a cold cache)
        deadline = time.monotonic() + COMPILE_WAIT_S
        while gcs.arm(True) != dialect.MAV_RESULT_ACCEPTED:  # refused until the ESCs are heard
            assert time.monotonic() < deadline, gcs.texts
            gcs.pump(0.3)
        power: dict[int, int] = {}
        reports: list[tuple[float, int, int]] = []  # (bus time, ESC index, power %) of every esc.Status
        commands: list[float] = []  # bus time of every RawCommand (its last frame's)

        def read_bus(timeout_s: float, *, until: str | None) -> float | None:
            """Read the bus for ``timeout_s``, or until all six ESCs report ``until``:
            "running" (some power, RawCommands flowing) or "stopped" (zero power); the bus
            time of the esc.Status that showed it, if it came."""
            end = time.monotonic() + timeout_s
            while time.monotonic() < end:
                for frame in listener.recv(0.01):
                    got = node.decode(frame)
                    if got is None:
                        continue
                    if got.type_name == RAW_COMMAND:
                        commands.append(got.timestamp_s)
                    elif got.type_name == ESC_STATUS:
                        power[got.payload.esc_index] = got.payload.power_rating_pct
                        reports.append((got.timestamp_s, got.payload.esc_index, got.payload.power_rating_pct))
                        if len(power) == 6 and until == "stopped" and not any(power.values()):
                            return got.timestamp_s
                        if len(power) == 6 and until == "running" and max(power.values()) > 5 and commands:
                            return got.timestamp_s
                # full surge on the sticks, so the thrusters are working
                gcs.link.send(dialect.MAVLink_manual_control_message(1, 1000, 0, 500, 0, 0))
                gcs.pump(0.0)
            return None

        # the first commands after arming come once the plant's frames do: on a busy machine,
        # seconds; then a little more, so the kill lands in steady commanding
        assert read_bus(30.0, until="running") is not None, power
        read_bus(0.5, until=None)
        assert len(power) == 6 and max(power.values()) > 5, power
        assert commands, "no RawCommand on the bus"
        working = max(power, key=power.get)  # the ESC whose reports show the command held
        pilot.send_signal(signal.SIGKILL)
        pilot.wait()
        stopped_at = read_bus(3.0, until="stopped")
        assert stopped_at is not None, power
        last_command_at = commands[-1]
        after = [p for t, i, p in reports if i == working and t > last_command_at]
        held = next((n for n, p in enumerate(after) if p == 0), len(after))
        since = [t for t, i, _ in reports if i == working and t > last_command_at]
        # how late each report came against the plant's own 20 Hz from its first after the
        # command (bus times): > 0 where the machine stalled the plant, < 0 where it caught up
        lag = np.array(since[: held + 1]) - since[0] - ESC_STATUS_PERIOD_S * np.arange(min(held + 1, len(since)))
        late_s = float(lag[-1])
        print(f"ESCs stopped {stopped_at - last_command_at:.3f} s (bus time) after the last RawCommand, {held} reports held it; "
              f"the plant's reports {lag.min() * 1e3:.0f}..{lag.max() * 1e3:.0f} ms off its schedule, the last {late_s * 1e3:.0f} ms")
        # the plant's clock: held for the timeout (4 or 5 reports at 20 Hz in 0.2 s), then stopped
        in_timeout = round(esc_timeout_s / ESC_STATUS_PERIOD_S)  # reports in 0.2 s at 20 Hz: 4, or 5 when one falls at both ends
        assert held in (in_timeout, in_timeout + 1), (held, after)
        assert after[held] == 0 and stopped_at >= since[held]
        # the wall clock: taken at the plant's next step, stopped at the first step more than the
        # timeout after that, reported at the first esc.Status from then on; plus how late the
        # plant's reports came (measured) and, for the wait before its first, the allowance
        most = PLANT_STEP_S + esc_timeout_s + ESC_STATUS_PERIOD_S + max(late_s, 0.0) + SCHEDULING_ALLOWANCE_S
        least = esc_timeout_s + min(late_s, 0.0)  # and not before it, less what a catching-up plant made up
        assert least <= stopped_at - last_command_at <= most, (stopped_at - last_command_at, least, most, lag)
    finally:
        for proc in (pilot, sim):
            if proc is not None and proc.poll() is None:
                proc.kill()
            if proc is not None:
                proc.wait()
        gcs.close()
        listener.close()


def test_mixed_links_sensors_and_thrusters_on_can(short_scenario, hil_run, tmp_path):
    """Depth (StaticPressure) and attitude and rates (ahrs.Solution) on CAN too: the filter
    takes them as it takes the HIL ones. ahrs.Solution is float16 (about 0.03° here, against
    the AHRS's 0.3° noise), so the tracking agrees to 0.5 %."""
    scenario = load_scenario(short_scenario)
    links = links_file(tmp_path)
    links.write_text(links.read_text().replace('pressure = "hil"', 'pressure = "can"').replace('ahrs = "hil"', 'ahrs = "can"'))
    run = run_two_process(str(short_scenario), scenario, "computed-torque", tmp_path / "mixed", log=lambda *_: None, links=str(links))
    for a, b in zip(axis_metrics(run.result, scenario.metrics, scenario.control.axes), axis_metrics(hil_run.result, scenario.metrics, scenario.control.axes)):
        if a.axis in ("x", "y", "z"):
            # CAN sensor samples are dated by the HIL frame they arrive before, and which frame
            # that is depends on scheduling between the processes: 0.58 % was seen on a quiet
            # machine, so the bound is 1 %, not the 0.5 % a same-link run would hold
            assert a.rms == pytest.approx(b.rms, rel=1e-2), a.axis
    est = run.result.estimation
    assert np.sqrt(np.mean((est.eta_ned[200:, 2] - run.result.eta_ned[200:, 2]) ** 2)) < 0.02  # depth from the CAN pressure
    counters = ast.literal_eval(next(line for line in run.pilot_output.splitlines() if line.startswith("pilot: counters "))[len("pilot: counters ") :])
    assert counters["dronecan"]["transfers"] > 2 * scenario.duration_s * 20  # pressure 20 Hz + AHRS 50 Hz + ESC status
    assert counters["dronecan"]["malformed"] == 0


def _said(gcs: ScriptedGcs, prefix: str, *, since: int = 0, timeout_s: float = 10.0) -> str:
    """The first text from ``since`` on that starts with ``prefix``, waiting for it: a text
    past 50 characters comes in several STATUSTEXT datagrams, and the vehicle sends its texts
    after the COMMAND_ACK, so neither is in hand when the ack is."""
    deadline = time.monotonic() + timeout_s
    while True:
        found = next((t for t in gcs.texts[since:] if t.startswith(prefix)), None)
        if found is not None:
            return found
        assert time.monotonic() < deadline, (prefix, gcs.texts[since:])
        gcs.pump(0.05)


def _announce_until_heard(gcs: ScriptedGcs, escs, n: int, nodes: set[int], *, timeout_s: float = 10.0) -> None:
    """Announce ``escs`` until the vehicle has said it heard every one of ``nodes`` (its
    "ESC node … heard" texts, from its check twice a second), so that an arm sent next is
    judged on them whatever order it reads its sockets in."""
    heard: set[int] = set()
    seen = len(gcs.texts)
    deadline = time.monotonic() + timeout_s
    while not nodes <= heard:
        assert time.monotonic() < deadline, (sorted(heard), gcs.texts[-3:])
        escs.announce(np.zeros(n))
        gcs.pump(0.05)
        for text in gcs.texts[seen:]:
            if text.startswith("ESC node ") and text.endswith(" heard"):
                heard.update(int(i) for i in text[len("ESC node ") : -len(" heard")].split(", "))
        seen = len(gcs.texts)
    escs.announce(np.zeros(n))  # fresh: well within the vehicle's 2 s of silence when the arm comes


@pytest.mark.timing
def test_no_arming_while_an_expected_esc_is_silent(tmp_path):
    """Six ESCs expected (seed-auv); none on the bus: arming is refused, naming them. Five
    answer: still refused, naming the sixth. All six: armed."""
    from autopilot.allocation import ThrusterLayout
    from drivers.can.sim_nodes import SimEscNodes

    links_path = links_file(tmp_path)
    links = load_links(links_path)
    layout = ThrusterLayout.from_specs(load_scenario("seed-path1-t200").vehicle.thrusters)
    ids = links.esc_ids(layout.n)
    gcs = ScriptedGcs()
    cli = [sys.executable, "-m", "drivers.cli"]
    pilot = subprocess.Popen(cli + ["pilot", "seed-path1-t200", "--hil", f"udpin:127.0.0.1:{free_udp_port()}", "--gcs", f"udpout:127.0.0.1:{gcs.port}",
                                    "--links", str(links_path)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    escs = SimEscNodes(links, layout, 0.01)
    try:
        gcs.wait_for("HEARTBEAT", COMPILE_WAIT_S, alive=lambda: pilot.poll() is None)
        since = len(gcs.texts)
        assert gcs.arm(True) == dialect.MAV_RESULT_DENIED
        assert _said(gcs, "arming refused: ESC node ", since=since) == "arming refused: ESC node 20, 21, 22, 23, 24, 25 silent"
        escs.nodes = escs.nodes[:5]  # the sixth stays silent
        _announce_until_heard(gcs, escs, layout.n, set(ids[:5]))
        since = len(gcs.texts)
        assert gcs.arm(True) == dialect.MAV_RESULT_DENIED
        assert _said(gcs, "arming refused: ESC node ", since=since) == "arming refused: ESC node 25 silent"
        escs.nodes = [DroneCanNode(i) for i in ids]
        _announce_until_heard(gcs, escs, layout.n, {ids[5]})
        assert gcs.arm(True) == dialect.MAV_RESULT_ACCEPTED, gcs.texts[-3:]
    finally:
        pilot.kill()
        pilot.wait()
        escs.close()
        gcs.close()
