"""The campaign statistics: the Wilson interval against published values and scipy, what
counts as diverged, paired wins, and the stability boundary's interpolation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import binomtest

from sitl.campaign_stats import (
    DIVERGED,
    FAILED,
    OK,
    beats,
    boundary,
    diverged_share_grid,
    estimate_lost,
    law_summary,
    outcome,
    pair_summary,
    wilson_interval,
)

AXES = ("x", "y", "z", "psi")
DIVERGENCE = {"x": 20.0, "y": 20.0, "z": 20.0, "psi": 90.0}


# Newcombe (1998), "Two-sided confidence intervals for the single proportion: comparison of
# seven methods", Stat. Med. 17:857-872, Table I, method 3 (Wilson score, no continuity
# correction), to the four decimals printed there.
NEWCOMBE_1998 = [
    (81, 263, 0.2553, 0.3662),
    (15, 148, 0.0624, 0.1605),
    (0, 20, 0.0000, 0.1611),
    (1, 29, 0.0061, 0.1718),
    (29, 29, 0.8830, 1.0000),
]


@pytest.mark.parametrize("successes, trials, low, high", NEWCOMBE_1998)
def test_wilson_interval_matches_newcombe_1998(successes, trials, low, high):
    lo, hi = wilson_interval(successes, trials)
    assert round(lo, 4) == low and round(hi, 4) == high


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 2000).flatmap(lambda n: st.tuples(st.integers(0, n), st.just(n))), st.sampled_from([0.8, 0.9, 0.95, 0.99]))
def test_wilson_interval_matches_scipy(kn, confidence):
    k, n = kn
    ci = binomtest(k, n).proportion_ci(confidence_level=confidence, method="wilson")
    lo, hi = wilson_interval(k, n, confidence)
    assert lo == pytest.approx(ci.low, abs=1e-12) and hi == pytest.approx(ci.high, abs=1e-12)
    assert 0.0 <= lo <= k / n <= hi <= 1.0


def test_wilson_interval_edges():
    assert wilson_interval(0, 0) == (0.0, 1.0)
    assert wilson_interval(0, 5)[0] == 0.0 and wilson_interval(5, 5)[1] == 1.0
    for bad in ((3, 2), (-1, 2), (1, -1)):
        with pytest.raises(ValueError):
            wilson_interval(*bad)
    with pytest.raises(ValueError):
        wilson_interval(1, 2, 1.0)


def _row(law="pd", sample=0, rms=(1.0, 1.0, 0.1, 1.0), worst=(2.0, 2.0, 0.2, 2.0), status="ok", error="", **extra):
    row = {"law": law, "grid": 0, "sample": sample, "status": status, "error": error, **extra}
    if status == "ok":
        for axis, r, w in zip(AXES, rms, worst):
            row[f"{axis}_rms"] = r
            row[f"{axis}_max_after_transient"] = w
    return row


def test_what_counts_as_diverged():
    assert outcome(_row(), AXES, DIVERGENCE) == OK
    assert outcome(_row(worst=(25.0, 1, 1, 1)), AXES, DIVERGENCE) == DIVERGED  # above the bound
    assert outcome(_row(worst=(1, 1, 1, 91.0)), AXES, DIVERGENCE) == DIVERGED
    assert outcome(_row(rms=(math.inf, 1, 1, 1)), AXES, DIVERGENCE) == DIVERGED  # not finite
    assert outcome(_row(status="failed", error="PlantError: the plant diverged at t = 3 s (state not finite)"), AXES, DIVERGENCE) == DIVERGED
    assert outcome(_row(status="failed", error="SingularityError: pitch theta = 1.57"), AXES, DIVERGENCE) == DIVERGED
    assert outcome(_row(status="failed", error="RuntimeError: deliberate"), AXES, DIVERGENCE) == FAILED
    # a run shorter than the transient has no error after it: only a blow-up counts
    assert outcome(_row(worst=(math.nan,) * 4), AXES, DIVERGENCE) == OK
    # an axis the run does not control (another condition's) is not checked
    row = _row()
    row["theta_rms"] = ""
    assert outcome(row, AXES + ("theta",), DIVERGENCE | {"theta": 90.0}) == OK


def test_beats_needs_every_position_axis_and_a_stopped_run_is_infinitely_bad():
    a, b = _row(rms=(1, 1, 1, 9)), _row(rms=(2, 2, 2, 1))
    assert beats(a, b) and not beats(b, a)  # psi is not a position axis
    assert not beats(_row(rms=(1, 3, 1, 1)), b)
    stopped = _row(status="failed", error="PlantError: diverged")
    assert beats(a, stopped) and not beats(stopped, a) and not beats(stopped, stopped)


def test_law_and_pair_summaries_count_as_defined():
    rng = np.random.default_rng(4)
    rows = []
    for s in range(40):
        rows.append(_row("ct", s, rms=tuple(rng.uniform(0, 2, 4)), worst=tuple(rng.uniform(0, 30, 4))))
        rows.append(_row("pd", s, rms=tuple(rng.uniform(0, 2, 4)), worst=tuple(rng.uniform(0, 10, 4))))
    rows.append(_row("ct", 40, status="failed", error="PlantError: the plant diverged"))
    rows.append(_row("pd", 40))
    rows.append(_row("ct", 41, status="failed", error="RuntimeError: a bug"))
    rows.append(_row("pd", 41))
    ct = law_summary([r for r in rows if r["law"] == "ct"], AXES, DIVERGENCE, {"x": 1.0, "y": 1.0, "z": 1.0, "psi": 1.0})
    flown_ok = [r for r in rows if r["law"] == "ct" and r["status"] == "ok"]
    expected_diverged = 1 + sum(any(r[f"{a}_max_after_transient"] > DIVERGENCE[a] for a in AXES) for r in flown_ok)
    assert ct["runs"] == 41 and ct["failed"] == 1 and ct["diverged"] == expected_diverged
    assert ct["median_rms"]["x"] == pytest.approx(np.median([r["x_rms"] for r in flown_ok]))
    assert ct["p95_rms"]["z"] == pytest.approx(np.percentile([r["z_rms"] for r in flown_ok], 95))
    within = sum(r["y_max_after_transient"] <= 1.0 and not any(r[f"{a}_max_after_transient"] > DIVERGENCE[a] for a in AXES) for r in flown_ok)
    assert ct["within_bound"]["y"] == pytest.approx(within / 41)
    pairs = pair_summary(rows, ("ct", "pd"), AXES, DIVERGENCE)
    by = {(r["law"], r["sample"]): r for r in rows}
    wins = sum(beats(by[("ct", s)], by[("pd", s)]) for s in range(41))
    assert pairs["ct>pd"]["runs"] == 41 and pairs["ct>pd"]["wins"] == wins  # sample 41 is not a pair: ct failed
    assert pairs["pd>ct"]["wins"] == sum(beats(by[("pd", s)], by[("ct", s)]) for s in range(41))
    assert (pairs["ct>pd"]["ci_low"], pairs["ct>pd"]["ci_high"]) == wilson_interval(wins, 41)


def test_a_run_whose_estimate_was_further_off_than_a_divergence_bound_lost_it():
    bounds = {"x": 10.0, "y": 8.0, "z": 5.0, "psi": 90.0}

    def nav(horizontal, depth, **kw):
        return _row(**kw) | {"nav_max_error_m": horizontal, "nav_max_depth_error_m": depth}

    assert estimate_lost(_row(), bounds) is None  # truth-fed: no estimate
    assert estimate_lost(nav(7.9, 4.9), bounds) is False
    assert estimate_lost(nav(8.1, 0.0), bounds) is True  # the smaller horizontal bound (y) counts
    assert estimate_lost(nav(0.0, 5.1), bounds) is True
    assert estimate_lost(nav(20.0, 0.0), {"psi": 90.0}) is None  # no position bounds, no verdict
    rows = [nav(30.0, 1.0, worst=(25.0, 1, 1, 1)), nav(0.2, 0.1, worst=(25.0, 1, 1, 1)), nav(9.0, 0.1), nav(0.1, 0.1),
            nav(40.0, 9.0, status="failed", error="RuntimeError: a bug")]
    summary = law_summary(rows, AXES, bounds)
    # the failed run is left out; of the two diverged, one had lost its estimate; one more lost it and held
    assert (summary["runs"], summary["diverged"], summary["estimate_lost"], summary["diverged_estimate_lost"]) == (4, 2, 2, 1)
    assert "estimate_lost" not in law_summary([_row(), _row()], AXES, bounds)


def test_boundary_interpolates_where_half_diverge_below_the_nominal_model():
    errors = [0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1]
    assert boundary(errors, [1, 1, 0.75, 0.25, 0, 0, 0]) == pytest.approx(0.75)
    assert boundary(errors, [1, 1, 1, 1, 1, 1, 0]) == pytest.approx(1.0)  # already diverges at the exact model
    assert boundary(errors, [0.4, 0.2, 0, 0, 0, 0, 0]) is None  # never reaches half within the sweep
    assert boundary(errors, [1, np.nan, 0.0, 0, 0, 0, 0]) == pytest.approx(0.6)  # a cell without runs is skipped
    assert boundary([0.8, 0.9], [0.0, 0.0]) is None


def test_diverged_share_grid_counts_per_cell():
    rows = [_row("ct", s, cell=(s % 2, 0), worst=(25.0 if s < 3 else 1.0, 1, 1, 1)) for s in range(6)]
    share, counts = diverged_share_grid(rows, "ct", lambda r: r["cell"], (2, 2), AXES, DIVERGENCE)
    np.testing.assert_array_equal(counts, [[3, 0], [3, 0]])
    np.testing.assert_allclose(share[:, 0], [2 / 3, 1 / 3])
    assert np.isnan(share[:, 1]).all()
