"""Campaigns on a local Dask cluster: per-run results as if each ran alone, interruption and
resume, failed runs recorded, and the zero-error campaign reproducing compare."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from autopilot.errors import ConfigError
from sitl.campaign import (
    campaign_from_config,
    execute_run,
    load_campaign,
    perturbed_vehicle,
    read_results,
    run_alone,
    run_campaign,
    summarise,
    write_report,
)
from sitl.metrics import axis_metrics
from sitl.runner import run_closed_loop

SMALL = """
name = "small"
scenario = "seed-path1"
laws = ["computed-torque", "pd"]
samples = {samples}
seed = 3
estimation = "truth"
duration_s = {duration}
[model_error]
mass = {{ uniform = [0.9, 1.1] }}
damping = {{ uniform = [0.95, 1.05] }}
[report]
rms_bound = [1.0, 1.0, 0.5, 2.0]
"""
METRIC_KEYS = ("x_rms", "y_rms", "z_rms", "psi_rms", "x_iae", "z_max_after_transient")


def small(tmp_path: Path, samples: int = 6, duration: float = 12.0) -> Path:
    path = tmp_path / "small.toml"
    path.write_text(SMALL.format(samples=samples, duration=duration))
    return path


def test_campaign_files_are_validated(tmp_path):
    spec = load_campaign(small(tmp_path))
    assert len(spec.runs()) == 12 and spec.runs()[0].run_id == "g0-s0-computed-torque"
    with pytest.raises(ConfigError, match="model_error.mass"):
        campaign_from_config({"name": "x", "scenario": "seed-path1", "model_error": {"mass": {"uniform": [1.2, 0.8]}}}, source="t")
    with pytest.raises(ConfigError, match="unknown|not allowed|unexpected"):
        campaign_from_config({"name": "x", "scenario": "seed-path1", "samples": 2, "colour": "red"}, source="t")
    with pytest.raises(ConfigError, match="current"):
        campaign_from_config({"name": "x", "scenario": "seed-path1", "current": {"speed_m_s": 0.2}}, source="t")
    grid = campaign_from_config({"name": "g", "scenario": "seed-path1", "samples": 2, "gains": {"natural_frequency_rad_s": {"grid": [0.5, 1.0, 2.0]}}}, source="t")
    assert len(grid.grid()) == 3 and len(grid.runs()) == 3 * 2 * 2


def test_model_error_scales_the_plant_not_the_model():
    from sitl.scenario import load_scenario

    v = load_scenario("seed-path1").vehicle
    p = perturbed_vehicle(v, {"mass": 1.1, "damping": np.full(6, 0.9), "added_mass": np.full(6, 1.21), "buoyancy": 1.05})
    assert p.mass_kg == pytest.approx(1.1 * v.mass_kg) and p.weight_n == pytest.approx(1.1 * v.weight_n)
    np.testing.assert_allclose(p.damping_linear, 0.9 * v.damping_linear)
    np.testing.assert_allclose(p.added_mass, 1.21 * v.added_mass)
    assert np.all(np.linalg.eigvalsh(0.5 * (p.added_mass + p.added_mass.T)) >= -1e-9)


def test_a_small_campaign_on_dask_gives_each_runs_own_result(tmp_path):
    spec = load_campaign(small(tmp_path))
    result = run_campaign(spec, tmp_path / "results.csv", workers=2)
    assert result.ran == 12 and all(r["status"] == "ok" for r in result.rows)
    by_id = {r["run_id"]: r for r in result.rows}
    for run_id in ("g0-s0-computed-torque", "g0-s3-pd", "g0-s5-computed-torque"):
        alone = run_alone(spec, run_id)
        for key in METRIC_KEYS:
            assert by_id[run_id][key] == pytest.approx(alone[key], rel=1e-12, abs=1e-15, nan_ok=True), (run_id, key)
    summary = summarise(spec, result.rows)
    assert summary["paired"]["pairs"] == 6
    files = write_report(spec, result.rows, tmp_path / "report")
    text = files["report"].read_text()
    assert "paired runs under model error up to" in text and files["boxplot"].stat().st_size > 5000


def _failing_hook(spec, run):
    if run.sample == 1 and run.law == "pd":
        raise RuntimeError("deliberate failure for the test")


def test_a_run_that_raises_is_recorded_with_its_seed_and_the_others_complete(tmp_path):
    spec = load_campaign(small(tmp_path, samples=3, duration=6.0))
    result = run_campaign(spec, tmp_path / "results.csv", workers=2, hook=_failing_hook)
    rows = {r["run_id"]: r for r in result.rows}
    assert len(rows) == 6
    failed = rows["g0-s1-pd"]
    assert failed["status"] == "failed" and "deliberate failure" in failed["error"] and failed["seed"] == 3 and failed["sample"] == 1
    assert all(r["status"] == "ok" for k, r in rows.items() if k != "g0-s1-pd")


def test_kill_a_campaign_and_resume_it_to_the_uninterrupted_results(tmp_path):
    # runs on the estimator (not the batch plant's fast path), so the campaign takes long
    # enough to be killed in the middle
    spec_path = small(tmp_path, samples=10, duration=10.0)
    spec_path.write_text(spec_path.read_text().replace('estimation = "truth"', 'estimation = "ekf"'))
    spec = load_campaign(spec_path)
    uninterrupted = {r["run_id"]: r for r in run_campaign(spec, tmp_path / "full.csv", workers=2, chunk=2).rows}
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "drivers.cli", "campaign", str(spec_path), "--out", str(out), "--workers", "2"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    results = out / "results.csv"
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline:  # until part of it is done
            if len(read_results(results)) >= 4:
                break
            time.sleep(0.2)
        proc.kill()
    finally:
        proc.wait()
    partial = read_results(results)
    assert 4 <= len(partial) < 20, len(partial)
    subprocess.run(cmd + ["--resume"], check=True, timeout=300, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    resumed = {r["run_id"]: r for r in read_results(results)}
    assert set(resumed) == set(uninterrupted)
    for run_id, row in uninterrupted.items():
        for key in METRIC_KEYS:
            assert resumed[run_id][key] == pytest.approx(row[key], rel=1e-12, nan_ok=True), (run_id, key)


def test_with_no_model_error_and_no_noise_every_run_reproduces_compare(tmp_path):
    path = tmp_path / "zero.toml"
    path.write_text('name = "zero"\nscenario = "seed-path1"\nsamples = 2\nestimation = "truth"\n')
    spec = load_campaign(path)
    from dataclasses import replace

    from sitl.scenario import load_scenario

    base = load_scenario("seed-path1")
    base = replace(base, estimation=replace(base.estimation, mode="truth"))
    for run in spec.runs():
        row = execute_run(spec, run)
        figures = {m.axis: m for m in axis_metrics(run_closed_loop(base, run.law), base.metrics, base.control.axes)}
        for axis in base.control.axes:
            assert row[f"{axis}_rms"] == figures[axis].rms and row[f"{axis}_iae"] == figures[axis].iae
