"""Metrics against signals whose figures are known in closed form."""

import math

import numpy as np
import pytest

from sitl.metrics import axis_metrics, overshoot_pct, pose_errors, settling_time
from sitl.runner import RunResult
from sitl.scenario import MetricsSpec


def _result(t, error_x, error_psi=None, tau_x=None):
    n = len(t)
    eta_d = np.zeros((n, 6))
    eta = np.zeros((n, 6))
    eta[:, 0] = -error_x  # e = eta_d - eta
    if error_psi is not None:
        eta_d[:, 5] = np.pi - 0.01
        eta[:, 5] = np.pi - 0.01 - error_psi
    tau = np.zeros((n, 6))
    if tau_x is not None:
        tau[:, 0] = tau_x
    return RunResult("s", "law", {}, t, eta, np.zeros((n, 6)), eta_d, np.zeros((n, 6)), tau)


def test_exponential_decay_figures():
    tc, e0 = 2.0, 3.0
    t = np.linspace(0.0, 40.0, 400001)
    e = e0 * np.exp(-t / tc)
    spec = MetricsSpec(transient_s=10.0, settling_fraction=0.02, settling_floor=np.array([0.0]))
    (m,) = axis_metrics(_result(t, e, tau_x=-2.0 * np.ones_like(t)), spec, ("x",))
    assert m.settling_time_s == pytest.approx(tc * math.log(50.0), abs=1e-3)
    assert m.overshoot_pct == 0.0
    assert m.iae == pytest.approx(e0 * tc * (1 - math.exp(-20.0)), rel=1e-6)
    assert m.rms == pytest.approx(math.sqrt(e0**2 * tc / 2 * (1 - math.exp(-40.0)) / 40.0), rel=1e-4)
    assert m.max_after_transient == pytest.approx(e0 * math.exp(-10.0 / tc), rel=1e-4)
    assert m.effort == pytest.approx(80.0, rel=1e-9) and m.peak_tau == 2.0


@pytest.mark.parametrize("zeta", [0.2, 0.5, 0.7])
def test_second_order_overshoot(zeta):
    wn = 1.5
    wd = wn * math.sqrt(1 - zeta**2)
    t = np.linspace(0.0, 60.0, 600001)
    e = np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t))
    assert overshoot_pct(e) == pytest.approx(100 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2)), rel=1e-4)


def test_settling_time_is_nan_when_the_error_ends_outside_the_band():
    t = np.linspace(0, 10, 101)
    assert math.isnan(settling_time(t, np.ones_like(t), 0.5))
    assert settling_time(t, np.zeros_like(t), 0.5) == 0.0


def test_heading_errors_are_wrapped_the_short_way():
    t = np.linspace(0, 1, 11)
    # desired psi just below +pi, actual just past -pi: the true error is small
    res = _result(t, np.zeros_like(t), error_psi=np.full_like(t, -0.05))
    e = pose_errors(res)
    np.testing.assert_allclose(e[:, 5], -0.05, atol=1e-12)
    res.eta_ned[:, 5] = -np.pi + 0.04  # = pi + 0.04 - 2 pi
    np.testing.assert_allclose(pose_errors(res)[:, 5], (np.pi - 0.01) - (np.pi + 0.04), atol=1e-12)
