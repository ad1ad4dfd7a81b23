"""The auvbridge command line, run as a user runs it: a real subprocess."""

import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _auvbridge(*args, cwd=None, timeout=300):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run(
        [sys.executable, "-m", "drivers.cli", *args], cwd=cwd or ROOT, env=env, capture_output=True, text=True, timeout=timeout
    )


def test_help_lists_the_subcommands():
    proc = _auvbridge("--help")
    assert proc.returncode == 0
    for word in ("compare", "list", "show-vehicle", "examples:"):
        assert word in proc.stdout


def test_compare_writes_a_report(tmp_path):
    scenario = tmp_path / "short.toml"
    vehicle = ROOT / "configs" / "vehicles" / "seed-auv.toml"
    scenario.write_text(
        f"""
name = "short"
duration_s = 30.0
step_s = 0.01
[plant]
vehicle = "{vehicle}"
fidelity = "seed"
[reference]
kind = "setpoint"
position_ned_m = [2.0, -1.0, 3.0]
attitude_deg = [0.0, 0.0, 30.0]
[metrics]
transient_s = 25.0
[estimation]
mode = "truth"   # exact figures below; the estimate's own test is elsewhere
"""
    )
    out = tmp_path / "report"
    proc = _auvbridge("compare", str(scenario), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert str(out / "report.md") in proc.stdout
    for name in ("x.png", "y.png", "z.png", "psi.png", "trajectory_xy.png", "wrench.png"):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    with (out / "metrics.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert {(r["law"], r["axis"]) for r in rows} == {(law, a) for law in ("computed-torque", "pd") for a in ("x", "y", "z", "psi")}
    # PD sits 19.6 N / Gamma1_z = 19.6 / 126 m too deep after the transient; computed torque does not
    by = {(r["law"], r["axis"]): r for r in rows}
    assert float(by[("pd", "z")]["max_after_transient"]) == pytest.approx(19.6 / 126.0, rel=2e-2)
    assert float(by[("computed-torque", "z")]["max_after_transient"]) < 1e-3
    text = (out / "report.md").read_text()
    assert "## Gains" in text and "gamma1" in text and "| law |" in text


def test_bad_scenario_exits_2_with_the_key(tmp_path):
    scenario = tmp_path / "bad.toml"
    scenario.write_text('name = "bad"\nduration_s = -1\n[plant]\nvehicle = "seed-auv"\n[reference]\nkind = "seed-path1"\n')
    proc = _auvbridge("compare", str(scenario), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    assert "duration_s" in proc.stderr and "bad.toml" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_unknown_law_on_the_command_line(tmp_path):
    proc = _auvbridge("compare", "seed-path1", "--laws", "lqr", "--out", str(tmp_path / "o"))
    assert proc.returncode == 2 and "lqr" in proc.stderr and "computed-torque" in proc.stderr


def test_show_vehicle_and_list():
    proc = _auvbridge("show-vehicle", "bluerov2-heavy")
    assert proc.returncode == 0 and "VECTORED_6DOF" in proc.stdout and "ch 8" in proc.stdout
    proc = _auvbridge("list")
    assert proc.returncode == 0 and "seed-path2" in proc.stdout and "bluerov2-heavy" in proc.stdout


def test_compare_through_thrusters_reports_saturation(tmp_path):
    vehicle = ROOT / "configs" / "vehicles" / "bluerov2-heavy.toml"
    scenario = tmp_path / "heavy.toml"
    scenario.write_text(
        f"""
name = "heavy-short"
duration_s = 8.0
step_s = 0.01
[plant]
vehicle = "{vehicle}"
fidelity = "full"
[reference]
kind = "setpoint"
position_ned_m = [6.0, 0.0, 2.0]
[control]
axes = ["x", "y", "z", "phi", "theta", "psi"]
natural_frequency_rad_s = [1.0, 1.0, 1.0, 4.0, 4.0, 1.0]
[actuators]
mode = "thrusters"
slew_rate_n_per_s = 400.0
"""
    )
    out = tmp_path / "report"
    proc = _auvbridge("compare", str(scenario), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "thrusters actuators" in proc.stdout and "at a limit" in proc.stdout
    assert (out / "thrusters.png").read_bytes()[:4] == b"\x89PNG"
    text = (out / "report.md").read_text()
    assert "## Thrusters" in text and "thrusters.png" in text
    assert any(f"M{n} " in text for n in range(1, 9))  # the most saturated thruster is named
    # a 6 m step asks for far more than 8 T200 give at first: saturation is reported, not hidden
    row = next(line for line in text.splitlines() if line.startswith("| computed-torque |") and "%" in line)
    share = float(row.split("|")[2].strip().rstrip("%"))
    assert 0.0 < share <= 100.0


def test_actuators_override_checks_the_layout(tmp_path):
    scenario = tmp_path / "roll.toml"
    scenario.write_text(
        f"""
name = "roll"
duration_s = 1.0
[plant]
vehicle = "{ROOT / 'configs' / 'vehicles' / 'seed-auv.toml'}"
fidelity = "seed"
[reference]
kind = "setpoint"
position_ned_m = [1.0, 0.0, 1.0]
[control]
axes = ["x", "y", "z", "phi", "psi"]
"""
    )
    proc = _auvbridge("compare", str(scenario), "--actuators", "thrusters", "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    assert "cannot act independently on K" in proc.stderr and "Traceback" not in proc.stderr


def test_consistency_prints_nees_and_nis_against_their_intervals():
    proc = _auvbridge("consistency", "seed-path1", "--runs", "3", "--duration", "4", "--times", "3", "--accel-psd", "0.02", "0.02", "0.02", "0", "0", "0.01")
    assert proc.returncode == 0, proc.stderr
    assert "mean NEES at 3 s" in proc.stdout and "95 % interval" in proc.stdout
    for sensor in ("pressure", "ahrs", "gyro", "dvl", "usbl"):
        assert f"mean NIS {sensor}" in proc.stdout
    # 3 runs: the interval for the mean of 3 chi2(12) is [chi2.ppf(.025, 36)/3, chi2.ppf(.975, 36)/3]
    from scipy.stats import chi2

    assert f"{chi2.ppf(0.025, 36) / 3:.2f}..{chi2.ppf(0.975, 36) / 3:.2f}" in proc.stdout
