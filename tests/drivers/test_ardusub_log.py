"""The real ArduSub BlueROV2 Heavy log (../shared/data/ardusub) through our pipeline, and our
MANUAL mode's mixing against ArduSub's, motor by motor."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from autopilot.control import VehicleState
from autopilot.loop import ManualInput, Mode
from drivers.ardusub_log import ardusub_motor_pwm, replay_ardusub_log, write_report
from sitl.scenario import load_scenario
from sitl.vehicle_sim import build_autopilot

LOG = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "ardusub" / "bluerov2-heavy-manual-2023-04-18.tlog"
needs_log = pytest.mark.skipif(not LOG.is_file(), reason=f"the real ArduSub log is not there: looked for {LOG}")
#: the log's wiring (its MOT_n_DIRECTION parameters), for the tests that do not read it
LOG_DIRECTIONS = np.array([-1, -1, 1, 1, -1, 1, 1, -1], dtype=float)


@pytest.fixture(scope="module")
def result():
    return replay_ardusub_log(LOG)


@needs_log
def test_the_real_log_replays_end_to_end_counting_every_corrupt_packet(result):
    log = result.log
    assert log.records == 52_103  # the packets in the file (../shared/data/README.md)
    assert log.parser["bad"] == 1_967  # the corrupt ones, each counted
    assert log.parser["packets"] + log.parser["bad"] == log.records
    assert 300.0 < log.duration_s < 330.0
    assert len(log.attitude) > 6000 and len(log.pressure) > 600 and len(log.manual) > 7000 and len(log.servo) > 600
    assert log.params["FRAME_CONFIG"] == 2.0  # VECTORED_6DOF
    np.testing.assert_array_equal(result.directions, LOG_DIRECTIONS)


@needs_log
def test_our_depth_and_heading_follow_ardusubs(result, tmp_path):
    figures = result.figures()
    # depth from SCALED_PRESSURE2 against ArduSub's (GLOBAL_POSITION_INT): at the surface,
    # a Bar30's noise (tens of Pa, a few mm) and ArduSub's own filtering apart
    assert figures["depth_rms_m"] < 0.02 and figures["depth_max_m"] < 0.06
    # heading: the AHRS's yaw through our filter, with the hand-turn near the end followed
    assert figures["heading_rms_deg"] < 0.5 and figures["heading_max_deg"] < 3.0
    counters = result.filter_counters
    assert counters["pressure"]["fused"] == len(result.log.pressure)
    assert counters["ahrs"]["fused"] >= 0.99 * len(result.log.attitude)
    files = write_report(result, tmp_path)
    assert files["plot"].stat().st_size > 10_000 and "depth_rms_m" in files["report"].read_text()


@needs_log
def test_disarmed_the_whole_log_both_give_neutral_on_every_motor(result):
    assert not result.log.armed[:, 1].any()
    assert len(result.pwm_t) > 600
    np.testing.assert_array_equal(result.pwm_ardusub, 1500)
    np.testing.assert_array_equal(result.pwm_ours, result.pwm_ardusub)


@pytest.mark.parametrize(
    "stick",
    [
        ("forward", (800, 0, 500, 0)),
        ("back", (-800, 0, 500, 0)),
        ("right", (0, 800, 500, 0)),
        ("up", (0, 0, 900, 0)),
        ("down", (0, 0, 100, 0)),
        ("yaw right", (0, 0, 500, 800)),
        ("forward and yaw", (600, 0, 500, -600)),
    ],
    ids=lambda s: s[0],
)
def test_our_manual_mode_pushes_each_motor_the_way_ardusub_does(stick):
    """ArduSub's mixing for the stick (its factors and MOT_n_DIRECTION) against ours (sticks →
    wrench → allocation → T200 curve → wiring): every motor ArduSub drives, we drive the same
    way. Magnitudes differ by design: ArduSub's pulse is linear in the stick, ours is the
    pulse for the force the allocation asks for, through the T200's dead band."""
    _, (x, y, z, r) = stick
    base = load_scenario("bluerov2-heavy-path1")
    thrusters = tuple(replace(t, reversed=bool(d < 0)) for t, d in zip(base.vehicle.thrusters, LOG_DIRECTIONS))
    scenario = replace(base, vehicle=replace(base.vehicle, thrusters=thrusters), estimation=replace(base.estimation, mode="truth"))
    autopilot = build_autopilot(scenario, "computed-torque", mode=Mode.MANUAL, armed=True)
    autopilot.set_manual(ManualInput(x / 1000.0, y / 1000.0, (500.0 - z) / 500.0, r / 1000.0))
    state = VehicleState(np.array([0.0, 0.0, 5.0, 0.0, 0.0, 0.0]), np.zeros(6))
    for k in range(200):  # past the slew limit's ramp
        out = autopilot.cycle(k * 0.01, state=state)
    ours = out.commands.pwm_us - 1500.0
    theirs = ardusub_motor_pwm(x, y, z, r, gain=0.5, directions=LOG_DIRECTIONS) - 1500.0
    for motor in range(8):
        if abs(theirs[motor]) > 1.0:
            assert np.sign(ours[motor]) == np.sign(theirs[motor]), f"M{motor + 1}: ours {ours[motor]:+.0f} µs, ArduSub {theirs[motor]:+.0f} µs"


def test_ardusub_mixing_disarmed_is_neutral_and_full_stick_saturates():
    np.testing.assert_array_equal(ardusub_motor_pwm(1000, 0, 500, 0, gain=1.0, directions=np.ones(8), armed=False), 1500.0)
    full = ardusub_motor_pwm(1000, 1000, 1000, 1000, gain=1.0, directions=np.ones(8))
    assert full.min() >= 1100.0 and full.max() <= 1900.0


@needs_log
def test_the_command_line_writes_the_report(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "drivers.cli", "ardusub-log", str(LOG), "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "corrupt packets" in proc.stdout and (tmp_path / "ardusub_report.md").is_file()
