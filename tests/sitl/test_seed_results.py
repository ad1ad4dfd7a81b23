"""The seed's comparison, reproduced: both paths, both laws, checked in numbers.

The seed's laws see the exact state (it has no estimator), so these runs are truth-fed;
the same comparison on the navigation filter's estimate is in test_estimated_loop.py.

The claims come from the seed's §4: computed torque tracks faster with smaller error than
PD. Here: lower RMS error in x, y and z on both paths (asserted); psi is reported (see
the closing note); PD's steady depth error is the weight over its stiffness.
"""

import dataclasses

import numpy as np
import pytest

from sitl.metrics import axis_metrics
from sitl.report import seed_claims
from sitl.runner import run_closed_loop
from sitl.scenario import load_scenario


def truth_fed(scenario):
    return dataclasses.replace(scenario, estimation=dataclasses.replace(scenario.estimation, mode="truth"))


@pytest.fixture(scope="module", params=["seed-path1", "seed-path2"])
def runs(request):
    scenario = truth_fed(load_scenario(request.param))
    results = {law: run_closed_loop(scenario, law) for law in ("computed-torque", "pd")}
    rows = {(r.law, r.axis): r for res in results.values() for r in axis_metrics(res, scenario.metrics, scenario.control.axes)}
    return scenario, results, rows


@pytest.mark.parametrize("axis", ["x", "y", "z"])
def test_computed_torque_has_lower_rms_error_than_pd(runs, axis):
    _, _, rows = runs
    assert rows[("computed-torque", axis)].rms < rows[("pd", axis)].rms


def test_computed_torque_converges_on_every_axis(runs):
    scenario, _, rows = runs
    for axis in scenario.control.axes:
        row = rows[("computed-torque", axis)]
        bound = 0.02 if axis != "psi" else 0.01  # m, deg: ZOH at 0.01 s on a moving reference
        assert row.max_after_transient < bound, (axis, row)


def test_pd_steady_depth_error_is_weight_over_stiffness(runs):
    scenario, results, _ = runs
    pd = results["pd"]
    gamma1_z = pd.gains["gamma1"][scenario.control.axes.index("z")]
    w_minus_b = scenario.vehicle.weight_n - scenario.vehicle.buoyancy_n
    final_depth_error = pd.eta_ned[-1, 2] - pd.eta_d_ned[-1, 2]
    assert w_minus_b == pytest.approx(19.6, abs=1e-9)
    assert final_depth_error == pytest.approx(w_minus_b / gamma1_z, rel=1e-4)  # deeper than commanded


def test_claims_are_computed_from_the_metrics(runs):
    _, _, rows = runs
    claims = {c.text: c for c in seed_claims(list(rows.values()))}
    psi = claims["computed torque has lower RMS error than PD in psi"]
    assert psi.holds == (rows[("computed-torque", "psi")].rms < rows[("pd", "psi")].rms)
    assert all(claims[f"computed torque has lower RMS error than PD in {a}"].holds for a in "xyz")


def test_runs_are_deterministic():
    scenario = truth_fed(load_scenario("seed-path2"))
    a = run_closed_loop(scenario, "computed-torque")
    b = run_closed_loop(scenario, "computed-torque")
    np.testing.assert_array_equal(a.eta_ned, b.eta_ned)
    np.testing.assert_array_equal(a.tau_body, b.tau_body)
