"""The pilot as a vehicle and the main job's truth, with real processes on loopback:

- a pilot started from an autopilot configuration alone (no scenario) flies a plant;
- in lockstep a pilot paused for 2 s (SIGSTOP, SIGCONT) is not disarmed, and the flight's
  result is the unpaused one, bit for bit;
- a flight a failsafe cuts short is reported as failed, and `run` exits non-zero;
- on an empty numba cache, beside two CPU-bound processes, a run flies what it flies warm.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from autopilot.loop import Mode
from drivers.mavlink.protocol import dialect
from drivers.run import ScriptedGcs, _start, _wait_ready, free_udp_port, run_two_process
from sitl.metrics import axis_metrics
from sitl.scenario import load_scenario

CLI = [sys.executable, "-m", "drivers.cli"]

#: a BlueROV2 Heavy flown by the vehicle's own autopilot file; the plant starts at 1 m
PLANT_FOR_THE_VEHICLE = """
name = "heavy-for-the-vehicle-autopilot"
duration_s = 25.0
step_s = 0.01
autopilot = "bluerov2-heavy"
[plant]
vehicle = "bluerov2-heavy"
fidelity = "full"
initial_eta = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
[reference]
kind = "setpoint"
position_ned_m = [0.0, 0.0, 1.0]
"""

#: a short flight to a set-point, through the thrusters, on the EKF
SHORT_FLIGHT = """
name = "heavy-short-setpoint"
duration_s = 12.0
step_s = 0.01
[plant]
vehicle = "bluerov2-heavy"
fidelity = "full"
initial_eta = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
[reference]
kind = "setpoint"
position_ned_m = [1.0, 0.5, 1.5]
[control]
laws = ["computed-torque", "pd"]
axes = ["x", "y", "z", "phi", "theta", "psi"]
natural_frequency_rad_s = [1.0, 1.0, 1.0, 4.0, 4.0, 1.0]
[actuators]
mode = "thrusters"
allocator = "priority"
slew_rate_n_per_s = 400.0
[metrics]
transient_s = 6.0
"""


def _write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _stop(*procs) -> None:
    for proc in procs:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)


def _rms(result, scenario) -> np.ndarray:
    return np.array([m.rms for m in axis_metrics(result, scenario.metrics, scenario.control.axes)])


def test_a_pilot_from_an_autopilot_file_alone_flies_a_plant(tmp_path):
    """`auvbridge pilot --autopilot bluerov2-heavy` (what the vehicle's systemd unit runs, less
    CAN) knows no scenario; `auvbridge sim` supplies the plant. Sent to a GUIDED target 3 m
    north and 1 m deeper, it gets there."""
    scenario = _write(tmp_path, "plant.toml", PLANT_FOR_THE_VEHICLE)
    gcs = ScriptedGcs()
    port = free_udp_port()
    pilot = subprocess.Popen(CLI + ["pilot", "--autopilot", "bluerov2-heavy", "--lockstep", "--hil", f"udpin:127.0.0.1:{port}",
                                    "--gcs", f"udpout:127.0.0.1:{gcs.port}", "--record", str(tmp_path / "pilot.npz")],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    sim = None
    try:
        gcs.wait_for("HEARTBEAT", 180.0, lambda m: m.get_srcSystem() == 1, alive=lambda: pilot.poll() is None)
        gcs.request_interval(dialect.MAVLINK_MSG_ID_ATTITUDE, 50.0)
        sim = subprocess.Popen(CLI + ["sim", str(scenario), "--hil", f"udpout:127.0.0.1:{port}", "--truth", str(tmp_path / "truth.npz"), "--wait-start"],
                               stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        _wait_ready(sim, gcs, 180.0)
        assert gcs.set_mode(Mode.GUIDED) == dialect.MAV_RESULT_ACCEPTED
        assert gcs.arm(True) == dialect.MAV_RESULT_ACCEPTED
        _start(sim)
        deadline = time.monotonic() + 120.0
        while (gcs.vehicle_ms or 0) < 2000 and time.monotonic() < deadline:  # the filter has converged from its zero start
            gcs.pump(0.02)
        mask = 0b0000_1101_1111_1000  # position only (no velocity, acceleration, force, yaw or yaw rate)
        gcs.link.send(dialect.MAVLink_set_position_target_local_ned_message(0, 1, 1, dialect.MAV_FRAME_LOCAL_NED, mask,
                                                                            3.0, 0.0, 2.0, 0, 0, 0, 0, 0, 0, 0, 0))
        while sim.poll() is None and time.monotonic() < deadline + 120.0:
            gcs.pump(0.1)
        assert sim.wait(timeout=5) == 0, sim.stdout.read()
        gcs.arm(False)
        pilot.terminate()
        out, _ = pilot.communicate(timeout=60)
        assert pilot.returncode == 0, out[-2000:]
    finally:
        _stop(sim, pilot)
        gcs.close()
    assert "pilot: bluerov2-heavy, law computed-torque, lockstep" in out
    truth = np.load(tmp_path / "truth.npz")
    final = truth["eta_ned"][-1]
    assert np.linalg.norm(final[0:3] - [3.0, 0.0, 2.0]) < 0.3, final
    assert truth["armed"].all()
    assert "Failsafe" not in " ".join(gcs.texts)


def _busy(n: int = 2) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def _load_beside() -> int:
    """How many CPU-bound processes a test starts so that two run beside it: two, less those
    already running. ``AUVBRIDGE_CPU_BOUND_BESIDE`` says how many the caller runs (``.ci/run``
    sets it to its two for the timing pass); where pytest-xdist runs the suite's other worker
    beside this one (``make test``), that worker's tests are one."""
    try:
        beside = int(os.environ.get("AUVBRIDGE_CPU_BOUND_BESIDE", "0"))
    except ValueError:
        beside = 0
    if os.environ.get("PYTEST_XDIST_WORKER"):
        beside += 1
    return max(0, 2 - beside)


@pytest.mark.timing
def test_a_paused_pilot_in_lockstep_stays_armed_and_flies_the_same(tmp_path):
    """SIGSTOP for 2 s mid-flight, chosen by the flight's progress (the vehicle's clock in its
    telemetry), then SIGCONT: in lockstep the plant waited, so nothing changed but a warning."""
    path = _write(tmp_path, "short.toml", SHORT_FLIGHT)
    scenario = load_scenario(path)
    reference = run_two_process(str(path), scenario, "computed-torque", tmp_path / "reference", log=lambda *_: None)
    paused = {}

    def pause(info):
        def act():
            deadline = time.monotonic() + 120.0
            while (info["vehicle_ms"]() or 0) < 5000 and time.monotonic() < deadline:
                time.sleep(0.002)
            os.kill(info["pilot_pid"], signal.SIGSTOP)
            paused["at_ms"] = info["vehicle_ms"]()
            time.sleep(2.0)
            os.kill(info["pilot_pid"], signal.SIGCONT)

        threading.Thread(target=act, daemon=True).start()

    run = run_two_process(str(path), scenario, "computed-torque", tmp_path / "paused", log=lambda *_: None, on_running=pause)
    assert paused.get("at_ms", 0) >= 5000, "the pilot was not paused mid-flight"
    flight = run.result.flight
    assert flight.armed.all(), "disarmed during the pause"
    assert not any("Failsafe" in e.text for e in flight.events)
    assert any("stalled" in e.text and e.severity == "WARNING" for e in flight.events), [e.text for e in flight.events]
    for name in ("eta_ned", "nu_body", "tau_body"):
        assert np.array_equal(getattr(run.result, name), getattr(reference.result, name)), name


def test_a_flight_a_failsafe_cuts_short_fails_and_run_exits_non_zero(tmp_path):
    """The depth sensor falls silent 4 s into the flight: the sensor failsafe acts; the report
    says FAILED with the event, and `auvbridge run` exits 1."""
    text = SHORT_FLIGHT + "[sensors.pressure]\ndropouts = [[4.0, 100.0]]\n"
    path = _write(tmp_path, "cut.toml", text)
    proc = subprocess.run(CLI + ["run", str(path), "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 1, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "computed-torque: flight FAILED: failsafe" in proc.stdout, proc.stdout
    assert "FAILED" in proc.stderr
    report = (tmp_path / "out" / "report.md").read_text()
    assert "flight FAILED" in report.splitlines()[2]
    assert "## Flight events" in report and "Failsafe" in report.split("## Flight events")[1]
    # planned, the same failsafe is a flight as intended
    planned = _write(tmp_path, "planned.toml", text.replace('duration_s = 12.0', 'duration_s = 12.0\nexpect_failsafes = ["sensors", "ekf"]'))
    proc = subprocess.run(CLI + ["run", str(planned), "--out", str(tmp_path / "planned")], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "flight OK" in proc.stdout and "planned failsafe" in proc.stdout


@pytest.mark.timing
def test_a_cold_cache_under_load_flies_what_a_warm_one_does(tmp_path, monkeypatch):
    """An empty NUMBA_CACHE_DIR (everything compiles, seconds per kernel) and two CPU-bound
    processes beside the run (:func:`_load_beside`): the flight is the warm one's, to 1e-6 relative, and no stall
    disarms it (both processes compile before the vehicle is armed)."""
    path = _write(tmp_path, "short.toml", SHORT_FLIGHT)
    scenario = load_scenario(path)
    warm = run_two_process(str(path), scenario, "computed-torque", tmp_path / "warm", log=lambda *_: None)
    cache = tmp_path / "empty-numba-cache"
    cache.mkdir()
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(cache))
    busy = _busy(_load_beside())
    try:
        cold = run_two_process(str(path), scenario, "computed-torque", tmp_path / "cold", log=lambda *_: None)
    finally:
        for proc in busy:
            proc.kill()
            proc.wait()
    assert any(cache.rglob("*.nbi")), "the cold run did not compile into the empty cache"
    assert cold.result.flight.armed.all()
    assert not any("Failsafe" in e.text for e in cold.result.flight.events)
    np.testing.assert_allclose(_rms(cold.result, scenario), _rms(warm.result, scenario), rtol=1e-6)
    np.testing.assert_allclose(cold.result.eta_ned, warm.result.eta_ned, rtol=1e-6, atol=1e-9)
