"""The filter's force-bias states (``[estimation] force_bias_psd``).

The truth is a BlueROV2 Heavy whose buoyancy is 10 % above the filter's model (13.5 N up)
and which a constant horizontal force pulls besides (a tether's pull, 6 N north and 4 N
west), integrated by the plant's RK4 on its own model: the force the filter's model lacks
is known, (6, -4, -13.5) N in NED. The filter gets the truth's sensors (seeded noise of the
default figures) and the wrench applied; with the bias states it must find that force, and
the bias it leaves in the estimate without them must go.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from autopilot.configfiles import load_vehicle
from autopilot.errors import ConfigError
from autopilot.estimation import (
    AttitudeSample,
    DvlSample,
    GyroSample,
    NavigationFilter,
    PressureSample,
    UsblSample,
    estimator_config_from_table,
)
from autopilot.estimation import kernels
from autopilot.model import VehicleModel
from autopilot.model.integration import rk4_vehicle_step
from autopilot.model.kinematics import Rzyx

VEHICLE = load_vehicle("bluerov2-heavy")
MODEL = VehicleModel(VEHICLE, "full")  # the filter's
TRUTH = VehicleModel(dataclasses.replace(VEHICLE, buoyancy_n=1.1 * VEHICLE.buoyancy_n), "full")
PULL_NED = np.array([6.0, -4.0, 0.0])  # N
UNMODELLED_NED = PULL_NED + np.array([0.0, 0.0, -(TRUTH.arrays.buoyancy - MODEL.arrays.buoyancy)])
X0 = np.array([0.0, 0.0, 20.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
PERIOD_S = 0.01
DURATION_S = 24.0
BIAS = {"force_bias_psd": [0.01, 0.01, 0.01], "force_bias_initial_sigma": 20.0}


def _fly(table: dict, seed: int = 3):
    """The truth flown for DURATION_S under a wrench that would hold the filter's model at
    rest, plus a slow surge and yaw excitation; returns (filter, truth states, estimates)."""
    nav = NavigationFilter(MODEL, estimator_config_from_table(table), x0=X0)
    rng = np.random.default_rng(seed)
    sigma_p, sigma_a, sigma_g = 20.0, np.radians([0.3, 0.3, 1.5]), np.radians(0.2)
    x = X0.copy()
    truth, estimates = [], []
    n = int(round(DURATION_S / PERIOD_S))
    for k in range(n + 1):
        t = k * PERIOD_S
        tau = MODEL.g(x[0:6]) + np.array([8.0 * np.sin(0.3 * t), 0.0, 0.0, 0.0, 0.0, 1.0 * np.sin(0.2 * t)])
        nav.set_input(t, tau)
        samples = [AttitudeSample(t, x[3:6] + sigma_a * rng.standard_normal(3)), GyroSample(t, x[9:12] + sigma_g * rng.standard_normal(3))]
        if k % 5 == 0:
            samples.append(PressureSample(t, 101325.0 + 1025.0 * 9.80665 * x[2] + sigma_p * rng.standard_normal()))
        if k % 12 == 0:
            samples.append(DvlSample(t, x[6:9] + 0.01 * rng.standard_normal(3)))
        if k % 100 == 0:
            samples.append(UsblSample(t, x[0:3] + np.array([0.5, 0.5, 0.3]) * rng.standard_normal(3)))
        nav.push_many(samples, t)
        estimates.append(nav.advance(t))
        truth.append(x.copy())
        pull_body = Rzyx(*x[3:6]).T @ PULL_NED
        x = rk4_vehicle_step(x, tau + np.r_[pull_body, 0.0, 0.0, 0.0], np.zeros(3), PERIOD_S, TRUTH.packed)
    return nav, np.array(truth), estimates


@pytest.fixture(scope="module")
def flights():
    return _fly({}), _fly(BIAS)


def test_the_bias_states_find_the_force_the_model_lacks(flights):
    _, (nav, _, estimates) = flights
    assert nav.x.shape == (15,) and nav.P.shape == (15, 15)
    final = estimates[-1]
    assert final.horizon_x.shape == (12,) and final.P.shape == (12, 12)  # the Estimate is pose and velocity
    np.testing.assert_array_equal(final.force_bias_ned, nav.x[12:15])
    error = final.force_bias_ned - UNMODELLED_NED
    sigma = np.sqrt(np.diag(nav.P)[12:15])
    # within 1 N on every axis (7 % of the buoyancy error), and within 3 of the filter's sigmas
    assert np.all(np.abs(error) < 1.0), (final.force_bias_ned, UNMODELLED_NED)
    assert np.all(np.abs(error) < 3.0 * sigma), (error, sigma)
    # it got there within the first 12 s and stayed: the last 12 s all within 2 N
    late = np.array([e.force_bias_ned for e in estimates[len(estimates) // 2 :]])
    assert np.max(np.abs(late - UNMODELLED_NED)) < 2.0


def test_without_the_bias_states_the_estimate_carries_the_force_and_with_them_it_does_not(flights):
    (plain, truth, plain_est), (_, _, biased_est) = flights
    assert plain.x.shape == (12,) and plain_est[-1].force_bias_ned is None
    late = slice(len(truth) // 2, None)  # after the transient

    def mean_error(estimates):
        est = np.array([np.r_[e.eta_ned, e.nu_body] for e in estimates])
        return np.mean(est[late] - truth[late], axis=0)

    plain_error, biased_error = mean_error(plain_est), mean_error(biased_est)
    # the estimate handed to the law is predicted 0.3 s ahead of the horizon: without the
    # bias, over that time the model loses the unmodelled acceleration, 13.5 N on 32 kg of
    # heave: ~0.4 m/s² x 0.3 s, a heave speed too low by about 0.1 m/s (the vehicle rises)
    w_lag = UNMODELLED_NED[2] / MODEL.arrays.M[2, 2] * 0.3
    assert plain_error[8] > 0.5 * -w_lag > 0.05
    # with it, the mean speed error is gone: below 1 cm/s in every axis, the heave's below a
    # tenth of what it was; and so is the depth's
    assert np.all(np.abs(biased_error[6:9]) < 0.01), biased_error[6:9]
    assert abs(biased_error[8]) < 0.1 * plain_error[8]
    assert abs(biased_error[2]) < 0.2 * abs(plain_error[2]) and abs(plain_error[2]) > 0.01


def test_the_bias_rotates_into_the_body_frame_with_the_attitude():
    x = np.r_[X0[0:3], 0.2, -0.3, 2.0, np.zeros(6), 5.0, -2.0, 7.0]
    tau = np.arange(6.0)
    expected = tau + np.r_[Rzyx(0.2, -0.3, 2.0).T @ x[12:15], 0.0, 0.0, 0.0]
    np.testing.assert_allclose(kernels.biased_wrench(x, tau), expected, rtol=1e-14, atol=1e-13)
    # the Jacobian's bias columns are M⁻¹ [Rᵀ; 0] on the velocity rows, zero elsewhere
    A = kernels.linearise(x, MODEL.g(x[0:6]), MODEL.packed)
    expected_columns = MODEL.arrays.M_inv[:, 0:3] @ Rzyx(0.2, -0.3, 2.0).T
    np.testing.assert_allclose(A[6:12, 12:15], expected_columns, rtol=1e-5, atol=1e-7)
    assert not A[0:6, 12:15].any() and not A[12:15, :].any()


def test_without_force_bias_psd_the_filter_keeps_twelve_states():
    config = estimator_config_from_table({})
    assert config.force_bias_psd.size == 0
    nav = NavigationFilter(MODEL, config, x0=X0)
    assert nav.x.shape == (12,) and nav.P.shape == (12, 12)


@pytest.mark.parametrize(
    "table, key",
    [
        ({"force_bias_psd": [1.0, 2.0]}, "estimation.force_bias_psd"),
        ({"force_bias_psd": [1.0, -2.0, 3.0]}, "estimation.force_bias_psd[1]"),
        ({"force_bias_psd": [1.0, float("inf"), 3.0]}, "estimation.force_bias_psd[1]"),
        ({"force_bias_psd": "on"}, "estimation.force_bias_psd"),
        ({"force_bias_psd": 1.0, "force_bias_initial_sigma": [1.0, 0.0, 1.0]}, "estimation.force_bias_initial_sigma"),
        ({"force_bias_initial_sigma": 5.0}, "estimation.force_bias_initial_sigma"),  # without the bias: no effect
    ],
)
def test_a_bad_force_bias_is_refused_naming_the_key(table, key):
    with pytest.raises(ConfigError) as exc:
        estimator_config_from_table(table)
    assert exc.value.key == key


def test_an_initial_state_of_the_wrong_size_is_refused():
    config = estimator_config_from_table(BIAS)
    assert NavigationFilter(MODEL, config, x0=np.r_[X0, 1.0, 2.0, 3.0]).x[12:15].tolist() == [1.0, 2.0, 3.0]
    with pytest.raises(ValueError):
        NavigationFilter(MODEL, config, x0=np.zeros(13))


@pytest.mark.parametrize("n", [12, 15])
def test_the_allocation_free_model_step_is_the_model_step_bit_for_bit(n):
    """The re-prediction's and the Jacobian's allocation-free derivative and RK4 step (the
    six trigonometric values shared by the bias's rotation and the derivative) give what
    filter_derivative and model_step give, to the bit, on 12 and 15 states."""
    from autopilot.model.dynamics import SCRATCH_SIZE

    p = VehicleModel(load_vehicle("bluerov2-heavy"), "full").packed
    rng = np.random.default_rng(23)
    out, step, k, xt = np.empty(n), np.empty(n), np.empty((4, 12)), np.empty(n)
    scratch, wrench, zero = np.empty(SCRATCH_SIZE), np.empty(6), np.zeros(3)
    for _ in range(500):
        x = np.r_[rng.normal(0.0, 3.0, 3), rng.uniform(-1.2, 1.2, 3), rng.normal(0.0, 0.8, 6), rng.normal(0.0, 40.0, n - 12)]
        tau = rng.normal(0.0, 60.0, 6)
        dt = float(rng.choice([0.0025, 0.01, 0.02]))
        kernels.filter_derivative_into(x, tau, p, out, scratch, wrench, zero)
        assert out.tobytes() == kernels.filter_derivative(x, tau, p).tobytes()
        kernels.model_step_into(x, tau, dt, p, step, k, xt, scratch, wrench, zero)
        assert step.tobytes() == kernels.model_step(x, tau, dt, p).tobytes()
