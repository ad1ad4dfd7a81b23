"""Flight records replayed through the pilot: the regression suite in tests/golden (recorded
from SITL runs by ``make golden``), live-equals-replay, the golden comparison's report, and
records cut short."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from drivers.recorder import FILES
from drivers.replay import OUTPUT_FIELDS, compare, load_outputs, outputs_of_record, read_record, replay, save_outputs
from drivers.run import run_two_process
from sitl.scenario import load_scenario

GOLDEN = Path(__file__).resolve().parents[1] / "golden"
CASES = sorted(p.name for p in GOLDEN.iterdir() if (p / "golden.npz").is_file())


def test_the_suite_has_the_cases_the_issue_asks_for():
    assert {"path1-computed-torque", "path1-pd", "path2-computed-torque", "path2-pd", "path1-can-thrusters", "failsafe-depth-lost"} <= set(CASES)


@pytest.mark.parametrize("case", CASES)
def test_golden_record_replays_to_its_golden_outputs(case):
    result = replay(GOLDEN / case)
    golden = load_outputs(GOLDEN / case / "golden.npz")
    assert compare(result.outputs, golden) is None
    assert len(result.outputs["t"]) == len(golden["t"]) > 300
    assert not any(result.truncated.values())
    if case == "path1-can-thrusters":
        assert result.inputs["can"] > 1000 and result.sent["can"] > 400  # ESC status in, RawCommand out
    if case == "failsafe-depth-lost":
        modes = result.outputs["mode"]
        assert modes[0] == 3 and modes[-1] == 19  # AUTO, then the failsafe's MANUAL with no thrust
        assert any("Failsafe" in line for line in result.events)
        after = result.outputs["t"] > 1.6
        np.testing.assert_array_equal(result.outputs["forces"][after], 0.0)


def test_two_replays_of_one_record_are_identical():
    a = replay(GOLDEN / "path1-computed-torque").outputs
    b = replay(GOLDEN / "path1-computed-torque").outputs
    for name in OUTPUT_FIELDS:
        np.testing.assert_array_equal(a[name], b[name])


def test_a_live_sitl_run_and_its_replay_give_identical_outputs(short_scenario, tmp_path):
    scenario = load_scenario(short_scenario)
    run = run_two_process(str(short_scenario), scenario, "pd", tmp_path / "live", log=lambda *_: None)
    live = outputs_of_record(run.files["pilot_record"])
    replayed = replay(run.files["record"]).outputs
    for name in OUTPUT_FIELDS:
        np.testing.assert_array_equal(replayed[name], live[name], err_msg=name)


def test_a_gain_moved_by_one_percent_fails_the_golden_comparison_with_a_useful_report(tmp_path):
    case = GOLDEN / "path1-computed-torque"
    record = read_record(case)
    wn = next(float(line.split(",")[1]) for line in record.meta["params"].splitlines() if line.startswith("CTL_WN_X,"))
    moved = replay(case, params_override={"CTL_WN_X": wn * 1.01}).outputs
    divergence = compare(moved, load_outputs(case / "golden.npz"))
    assert divergence is not None
    assert divergence.field in ("tau", "tau_commanded", "forces", "pwm")  # the law's output moves first
    assert divergence.expected != divergence.got
    text = str(divergence)
    assert "first divergence at t =" in text and divergence.field in text and "expected" in text and "got" in text
    # a tolerance that covers the change lets it pass for that field only
    assert compare(moved, load_outputs(case / "golden.npz"), {name: 1e9 for name in OUTPUT_FIELDS}) is None
    # the command line says it and exits non-zero
    out = tmp_path / "params-moved"
    shutil.copytree(case, out)
    meta = (out / FILES["meta"]).read_text().replace(f"CTL_WN_X,{record.meta['params'].split('CTL_WN_X,')[1].split()[0]}", f"CTL_WN_X,{wn * 1.01!r}")
    meta = meta.replace('scenario = "../scenarios/', f'scenario = "{GOLDEN}/scenarios/')
    (out / FILES["meta"]).write_text(meta)
    proc = subprocess.run([sys.executable, "-m", "drivers.cli", "replay", str(out), "--golden", str(case / "golden.npz")], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "MISMATCH" in proc.stdout and "first divergence at t =" in proc.stdout
    update = subprocess.run([sys.executable, "-m", "drivers.cli", "replay", str(out), "--golden", str(out / "golden.npz"), "--update-golden"],
                            capture_output=True, text=True, timeout=120)
    assert update.returncode == 0 and "cycles moved" in update.stdout, update.stdout
    again = subprocess.run([sys.executable, "-m", "drivers.cli", "replay", str(out), "--golden", str(out / "golden.npz")], capture_output=True, text=True, timeout=120)
    assert again.returncode == 0 and "match" in again.stdout


def test_a_record_cut_at_a_random_byte_replays_to_the_cut(tmp_path):
    case = GOLDEN / "path1-computed-torque"
    rng = np.random.default_rng(11)
    golden = load_outputs(case / "golden.npz")
    for trial in range(3):
        out = tmp_path / f"cut{trial}"
        shutil.copytree(case, out)
        meta = (out / FILES["meta"]).read_text().replace('scenario = "../scenarios/', f'scenario = "{GOLDEN}/scenarios/')
        (out / FILES["meta"]).write_text(meta)
        tlog = out / FILES["hil"]
        data = tlog.read_bytes()
        cut = int(rng.integers(len(data) // 4, len(data) - 100))
        tlog.write_bytes(data[:cut])
        result = replay(out)
        assert result.truncated["hil"] or cut == len(data)
        n = len(result.outputs["t"])
        assert 0 < n < len(golden["t"])
        prefix = {k: v[:n] for k, v in golden.items()}
        assert compare(result.outputs, prefix) is None  # what was replayed is what flew


def test_saved_outputs_round_trip(tmp_path):
    result = replay(GOLDEN / "path2-pd")
    save_outputs(tmp_path / "o.npz", result.outputs)
    assert compare(load_outputs(tmp_path / "o.npz"), result.outputs) is None


def test_a_can_log_cut_inside_a_line_drops_that_frame_and_says_so(tmp_path):
    case = GOLDEN / "path1-can-thrusters"
    out = tmp_path / "cut"
    shutil.copytree(case, out)
    meta = (out / FILES["meta"]).read_text().replace('scenario = "../scenarios/', f'scenario = "{GOLDEN}/scenarios/')
    (out / FILES["meta"]).write_text(meta)
    log = out / FILES["can"]
    text = log.read_bytes()
    last_line_start = text.rstrip(b"\n").rfind(b"\n") + 1
    cut = last_line_start + (len(text) - last_line_start) - 5  # inside the last line's data
    log.write_bytes(text[:cut])
    whole = read_record(case)
    record = read_record(out)
    assert record.truncated["can"]
    cans = [i for i in record.items if i[1] == "can"]
    assert len(cans) == len([i for i in whole.items if i[1] == "can"]) - 1  # the cut frame is not replayed
