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
    spec_path = small(tmp_path, samples=6, duration=10.0)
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
    assert 4 <= len(partial) < len(uninterrupted), len(partial)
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


# ------------------------------------------------------------------------------------------
# the honest comparison: conditions, paired runs, summary.json, stability boundaries

CONDITIONS = """
name = "conditions"
scenario = "seed-path1"
laws = ["computed-torque", "pd"]
samples = 3
seed = 5
estimation = "truth"
duration_s = 40.0
[model_error]
mass = { uniform = [0.9, 1.1] }
[report]
rms_bound = [1.0, 1.0, 0.5, 2.0]
divergence_bound = [20.0, 20.0, 20.0, 90.0]
[conditions.exact]
description = "the model right"
model_error = {}
[conditions.mass-error]
[conditions.shortfall]
model_error = { mass = { uniform = [0.9, 1.1] }, damping = 0.8 }
"""


def _independent_summary(rows, laws, bound, divergence):
    """summary.json's figures recomputed from the CSV's rows by the definitions alone."""
    def diverged(r):
        if r["status"] != "ok":
            return r["error"].startswith(("PlantError", "SingularityError"))
        return any(r[f"{a}_max_after_transient"] > divergence[a] for a in divergence)

    out = {}
    for law in laws:
        mine = [r for r in rows if r["law"] == law]
        ok = [r for r in mine if r["status"] == "ok"]
        out[law] = {
            "runs": len(mine),
            "diverged": sum(diverged(r) for r in mine),
            "median_rms": {a: float(np.median([r[f"{a}_rms"] for r in ok])) for a in bound},
            "within_bound": {a: sum(not diverged(r) and r[f"{a}_max_after_transient"] <= bound[a] for r in ok) / len(mine) for a in bound},
        }
    pairs = {}
    for a in laws:
        for b in laws:
            if a != b:
                ra = {(r["condition"], r["grid"], r["sample"]): r for r in rows if r["law"] == a}
                rb = {(r["condition"], r["grid"], r["sample"]): r for r in rows if r["law"] == b}
                keys = set(ra) & set(rb)
                rms = lambda r, x: r[f"{x}_rms"] if r["status"] == "ok" else np.inf  # noqa: E731
                wins = sum(all(rms(ra[k], x) < rms(rb[k], x) for x in "xyz") for k in keys)
                pairs[f"{a}>{b}"] = (wins, len(keys))
    return out, pairs


def test_summary_json_agrees_with_results_csv(tmp_path):
    import json

    from scipy.stats import binomtest

    path = tmp_path / "conditions.toml"
    path.write_text(CONDITIONS)
    spec = load_campaign(path)
    assert [name for name, _ in spec.conditions] == ["exact", "mass-error", "shortfall"]
    assert len(spec.runs()) == 3 * 3 * 2 and spec.runs()[0].run_id == "exact-g0-s0-computed-torque"
    result = run_campaign(spec, tmp_path / "results.csv", workers=1)
    assert result.ran == 18
    files = write_report(spec, read_results(tmp_path / "results.csv"), tmp_path / "report")
    summary = json.loads(files["summary"].read_text())
    rows = read_results(tmp_path / "results.csv")
    bound = {"x": 1.0, "y": 1.0, "z": 0.5, "psi": 2.0}
    divergence = {"x": 20.0, "y": 20.0, "z": 20.0, "psi": 90.0}
    for where, subset in [(summary, rows)] + [(summary["conditions"][c], [r for r in rows if r["condition"] == c]) for c in ("exact", "mass-error", "shortfall")]:
        laws, pairs = _independent_summary(subset, spec.laws, bound, divergence)
        for law, expected in laws.items():
            got = where["laws"][law]
            assert got["runs"] == expected["runs"] and got["diverged"] == expected["diverged"], law
            for axis in bound:
                assert got["median_rms"][axis] == pytest.approx(expected["median_rms"][axis], rel=1e-12)
                assert got["within_bound"][axis] == pytest.approx(expected["within_bound"][axis])
        for key, (wins, runs) in pairs.items():
            got = where["pairs"][key]
            ci = binomtest(wins, runs).proportion_ci(method="wilson")
            assert (got["wins"], got["runs"]) == (wins, runs), key
            assert got["ci_low"] == pytest.approx(ci.low, abs=1e-12) and got["ci_high"] == pytest.approx(ci.high, abs=1e-12)
    # the damping shortfall is where computed torque loses the path; with the model right it does not
    assert summary["conditions"]["exact"]["laws"]["computed-torque"]["diverged"] == 0
    assert summary["conditions"]["shortfall"]["laws"]["computed-torque"]["diverged"] == 3
    text = files["report"].read_text()
    ex = summary["conditions"]["exact"]["pairs"]["computed-torque>pd"]
    assert f"computed torque beats PD in x, y and z in {ex['wins']} of 3 paired runs (95 % CI" in text and "under the model right" in text
    assert "paired runs under model error up to" in text  # the existing claim stays


def test_every_law_flies_the_same_sample_and_the_conditions_change_only_what_they_name(tmp_path):
    from sitl.campaign import draw

    raw = {
        "name": "paired", "scenario": "bluerov2-heavy-path1", "laws": ["computed-torque", "pd"], "samples": 3, "seed": 9,
        "duration_s": 2.0, "model_error": {"damping": {"uniform": [0.8, 1.2]}},
        "current": {"kind": "gauss-markov", "speed_m_s": {"uniform": [0.0, 0.3]}, "time_constant_s": 30.0},
        "sensors": {"noise_scale": {"uniform": [0.5, 2.0]}},
        "conditions": {"truth-ideal": {"estimation": "truth", "actuators": "ideal"}, "t200-ekf": {"estimation": "ekf", "actuators": "thrusters"}},
    }
    spec = campaign_from_config(raw, source=str(tmp_path / "paired.toml"))
    runs = spec.runs()
    by = {(r.condition, r.sample, r.law): draw(spec, r)[0] for r in runs}
    for cond in ("truth-ideal", "t200-ekf"):
        for s in range(3):
            a, b = by[(cond, s, "computed-torque")], by[(cond, s, "pd")]
            assert a.current_table == b.current_table and a.current_table["kind"] == "gauss-markov"
            np.testing.assert_array_equal(a.plant_vehicle.damping_quadratic, b.plant_vehicle.damping_quadratic)
            assert a.estimation.seed == b.estimation.seed
            assert [m.sigma.tolist() for m in a.estimation.sensors] == [m.sigma.tolist() for m in b.estimation.sensors]
    # the same sample meets the same model error, current and noise in both conditions
    t, e = by[("truth-ideal", 1, "pd")], by[("t200-ekf", 1, "pd")]
    assert t.current_table == e.current_table
    np.testing.assert_array_equal(t.plant_vehicle.damping_linear, e.plant_vehicle.damping_linear)
    assert (t.estimation.mode, t.actuators.mode, e.estimation.mode, e.actuators.mode) == ("truth", "ideal", "ekf", "thrusters")
    assert by[("t200-ekf", 0, "pd")].estimation.seed != by[("t200-ekf", 1, "pd")].estimation.seed  # noise differs per sample
    assert by[("t200-ekf", 0, "pd")].current_table["seed"] != by[("t200-ekf", 1, "pd")].current_table["seed"]
    row = execute_run(spec, next(r for r in runs if r.condition == "t200-ekf" and r.law == "pd"))
    assert row["status"] == "ok" and row["condition"] == "t200-ekf" and np.isfinite(row["x_rms"]), row["error"]


def test_a_condition_sets_its_own_samples_and_the_filters_process_noise_and_meets_the_same_draws(tmp_path):
    from sitl.campaign import draw

    raw = {
        "name": "filter", "scenario": "seed-path1", "laws": ["computed-torque", "pd"], "samples": 3, "seed": 5, "duration_s": 2.0,
        "estimation": "ekf", "model_error": {"buoyancy": {"uniform": [0.8, 1.2]}}, "sensors": {"noise_scale": {"uniform": [0.5, 2.0]}},
        "conditions": {"as-configured": {}, "tuned": {"samples": 2, "filter": {"accel_psd_scale": 25.0}}},
    }
    spec = campaign_from_config(raw, source=str(tmp_path / "filter.toml"))
    runs = spec.runs()
    assert sum(r.condition == "as-configured" for r in runs) == 6 and sum(r.condition == "tuned" for r in runs) == 4
    plain, tuned = (draw(spec, next(r for r in runs if r.condition == c and r.sample == 1 and r.law == "pd")) for c in ("as-configured", "tuned"))
    np.testing.assert_array_equal(tuned[0].estimation.filter.accel_psd, 25.0 * plain[0].estimation.filter.accel_psd)
    assert tuned[1].factors.pop("filter_accel_psd_scale") == 25.0 and tuned[1].factors == plain[1].factors  # the same draw
    assert tuned[0].plant_vehicle.buoyancy_n == plain[0].plant_vehicle.buoyancy_n and tuned[0].estimation.seed == plain[0].estimation.seed
    with pytest.raises(ConfigError, match="filter"):
        campaign_from_config({"name": "x", "scenario": "seed-path1", "estimation": "truth", "filter": {"accel_psd_scale": 2.0}}, source="t")
    with pytest.raises(ConfigError, match="filter.accel_psd_scale"):
        campaign_from_config({"name": "x", "scenario": "seed-path1", "filter": {"accel_psd_scale": -1.0}}, source="t")


def test_navigation_columns_measure_the_estimate_against_the_truth_after_the_transient():
    from types import SimpleNamespace

    from sitl.campaign import navigation_columns

    t = np.arange(0.0, 10.0, 0.5)
    truth = np.zeros((t.size, 6))
    estimate = truth.copy()
    estimate[t < 4.0, 0:3] = [30.0, 0.0, 9.0]  # the start-up error is before the transient's end: not counted
    estimate[t >= 4.0, 0:3] = [3.0, -4.0, 0.25]
    estimate[-1, 2] = -0.5
    counters = {"pressure": {"fused": 3, "gated": 1, "reset": 1}, "usbl": {"fused": 6, "gated": 0}}  # a reset was gated too
    result = SimpleNamespace(t=t, eta_ned=truth, estimation=SimpleNamespace(eta_ned=estimate, counters=counters))
    assert navigation_columns(result, 4.0) == pytest.approx(
        {"nav_max_error_m": 5.0, "nav_max_depth_error_m": 0.5, "nav_gated_share": 2 / 11, "nav_pressure_gated_share": 0.4, "nav_resets": 1.0})
    assert navigation_columns(SimpleNamespace(t=t, eta_ned=truth, estimation=None), 4.0) == {}


def test_a_campaign_flies_any_registered_law_and_refuses_unknown_ones():
    spec = campaign_from_config({"name": "one", "scenario": "seed-path1", "laws": ["pd"], "samples": 1}, source="t")
    assert spec.laws == ("pd",)
    with pytest.raises(ConfigError, match="laws"):
        campaign_from_config({"name": "x", "scenario": "seed-path1", "laws": ["no-such-law"]}, source="t")
    with pytest.raises(ConfigError, match="conditions.bad.*may set only"):
        campaign_from_config({"name": "x", "scenario": "seed-path1", "conditions": {"bad": {"laws": ["pd"]}}}, source="t")
    with pytest.raises(ConfigError, match="conditions.warm.current"):
        campaign_from_config({"name": "x", "scenario": "seed-path1", "conditions": {"warm": {"current": {"speed_m_s": 0.1}}}}, source="t")


def test_shipped_campaign_files_load():
    from autopilot.configfiles import resolve
    from autopilot.control import LAWS

    folder = Path(resolve("campaigns", "seed-path1-model-error")).parent
    for path in sorted(folder.glob("*.toml")):
        if path.name.startswith("swarm-"):
            continue  # a swarm's campaign, in sitl.swarm_campaign's format
        spec = load_campaign(path)
        assert spec.runs() and all(law in LAWS for law in spec.laws), path.name


def test_a_gain_sweep_finds_each_laws_stability_boundary_and_plots_it(tmp_path):
    import json

    from sitl.campaign import execute_chunk

    raw = {
        "name": "sweep", "scenario": "seed-path1", "laws": ["computed-torque", "pd"], "samples": 1, "seed": 2,
        "estimation": "truth", "duration_s": 40.0,
        "model_error": {"damping": {"grid": [0.8, 1.0]}}, "gains": {"natural_frequency_rad_s": {"grid": [1.0, 4.0]}},
    }
    spec = campaign_from_config(raw, source=str(tmp_path / "sweep.toml"))
    rows = execute_chunk(spec, spec.runs())
    files = write_report(spec, rows, tmp_path / "report")
    stability = json.loads(files["summary"].read_text())["stability"]["sweep"]
    assert stability["gains"] == [1.0, 4.0] and stability["errors"] == [0.8, 1.0]
    ct, pd = stability["laws"]["computed-torque"], stability["laws"]["pd"]
    # computed torque cancels damping the plant lacks: 20 % less diverges, the exact model does not
    assert ct["diverged_share"] == [[1.0, 0.0], [1.0, 0.0]] and ct["boundary"] == [pytest.approx(0.9)] * 2
    assert pd["diverged_share"] == [[0.0, 0.0], [0.0, 0.0]] and pd["boundary"] == [None, None]
    assert files["stability"].name == "stability_boundary.png" and files["stability"].stat().st_size > 10_000
    assert "## Stability boundary: sweep" in files["report"].read_text()
