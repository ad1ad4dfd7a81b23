"""The navigation filter (autopilot.estimation), driven directly with hand-made samples.

The truth in most tests is the seed's vehicle holding still at 10 m depth, heading 0.3 rad,
under the wrench that cancels its weight (g(eta)), sampled on a 100 Hz grid by the sensors of
the default set at their default noise (seeded). The expectations are independent of the
filter's code: the hydrostatic formula, chi-square quantiles, the growth of an unaided
position, the stationary variance of a damped random walk, bookkeeping of what was pushed.

Closed-loop and Monte Carlo checks (NEES / NIS through the simulated sensors) are in
tests/sitl/test_estimated_loop.py.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.stats import chi2

from autopilot.errors import ConfigError
from autopilot.estimation import (
    DEFAULTS,
    AttitudeSample,
    DvlSample,
    EstimatorError,
    GpsSample,
    GyroSample,
    Health,
    NavigationFilter,
    PressureSample,
    UsblSample,
    estimator_config_from_table,
)
from autopilot.estimation import filter as filter_module
from autopilot.estimation import kernels
from autopilot.model import VehicleModel
from autopilot.model.integration import rk4_vehicle_step
from autopilot.configfiles import load_vehicle
from sitl.sensors import SensorModel, SensorSuite

G0 = 9.80665  # standard gravity (m/s²), the hydrostatic formula's g
P_SURFACE = 101325.0
MODEL = VehicleModel(load_vehicle("seed-auv"), "seed")
X_TRUE = np.array([0.0, 0.0, 10.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
HOVER = MODEL.g(X_TRUE[0:6])  # the wrench that holds the seed's vehicle still: tau = g(eta)
DT = 0.01  # the driving grid (s), the runner's control period
#: every how many grid steps each sensor measures (20, 50, 50, 8.3, 1 Hz)
EVERY = {"pressure": 5, "ahrs": 2, "gyro": 2, "dvl": 12, "usbl": 100}
PROCESS_PSD = [0.02, 0.02, 0.02, 0.0, 0.0, 0.01]


def sample(name: str, t: float, rng: np.random.Generator, x: np.ndarray = X_TRUE, rho: float = 1025.0):
    """One sample of the truth ``x`` by sensor ``name`` with its default noise."""
    sigma = np.asarray(DEFAULTS[name].sigma)
    e = sigma * rng.standard_normal(len(sigma))
    if name == "pressure":
        return PressureSample(t, P_SURFACE + rho * G0 * x[2] + e[0])
    if name == "ahrs":
        return AttitudeSample(t, x[3:6] + e)
    if name == "gyro":
        return GyroSample(t, x[9:12] + e)
    if name == "dvl":
        return DvlSample(t, x[6:9] + e)
    if name == "usbl":
        return UsblSample(t, x[0:3] + e)
    raise AssertionError(name)


def samples_at(k: int, rng: np.random.Generator, skip=(), x: np.ndarray = X_TRUE) -> list:
    return [sample(name, k * DT, rng, x) for name, n in EVERY.items() if k % n == 0 and name not in skip]


def make_filter(config=None, x0=X_TRUE, **table) -> NavigationFilter:
    config = config if config is not None else estimator_config_from_table(table)
    f = NavigationFilter(MODEL, config, t0=0.0, x0=np.array(x0, dtype=float))
    f.set_input(0.0, HOVER)
    return f


def fly(f: NavigationFilter, rng, k0: int, k1: int, *, skip=(), replace=None, each=None):
    """Steps k0..k1-1 of the grid: push what the sensors measured at t_k (``replace`` maps a
    sensor name to a function (t) -> sample that stands in for it), advance to t_k, hold the
    hover wrench. Returns the last estimate."""
    est = None
    for k in range(k0, k1):
        t = k * DT
        for s in samples_at(k, rng, skip):
            if replace and s.sensor in replace:
                s = replace[s.sensor](t)
            f.push(s)
        est = f.advance(t)
        f.set_input(t, HOVER)
        if each is not None:
            each(k, est)
    return est


# --------------------------------------------------------------------------------------
# gating: 10-sigma outliers


def twin_filters(seed: int = 3, k_end: int = 1000, backend: str = "compiled"):
    """Two filters fed the identical 10 s stream (same seed): one to receive an outlier."""
    a, b = make_filter(backend=backend), make_filter(backend=backend)
    fly(a, np.random.default_rng(seed), 0, k_end)
    fly(b, np.random.default_rng(seed), 0, k_end)
    np.testing.assert_array_equal(a.x, b.x)
    return a, b


@pytest.mark.parametrize("backend", ["compiled", "filterpy"])
@pytest.mark.parametrize("sensor", ["pressure", "usbl"])
def test_ten_sigma_outlier_is_gated_counted_and_leaves_the_state_unchanged(sensor, backend):
    a, b = twin_filters(backend=backend)
    R = np.diag(np.asarray(DEFAULTS[sensor].sigma) ** 2)
    if sensor == "pressure":
        R = R / (1025.0 * G0) ** 2  # the filter measures depth (m)
        idx = [2]
    else:
        idx = [0, 1, 2]
    P = a.P
    # 10 sigma of the innovation (state + measurement) in depth, or in north for the USBL
    sigma_y = math.sqrt(P[idx[0], idx[0]] + R[0, 0])
    k_next = 1000  # the next grid step (10 s); the outlier is stamped 9.98 s: after the last
    # pressure (9.95 s) and USBL (9 s) samples, before the next ones, and at the time of an AHRS
    # sample, so that the twins split their predictions at the same times
    t_out = 998 * DT
    if sensor == "pressure":
        z_depth = X_TRUE[2] + 10.0 * sigma_y
        outlier = PressureSample(t_out, P_SURFACE + 1025.0 * G0 * z_depth)
    else:
        outlier = UsblSample(t_out, X_TRUE[0:3] + np.array([10.0 * sigma_y, 0.0, 0.0]))
    assert a.push(outlier) == "queued"
    gated_before = b.counters[sensor].gated
    ra, rb = np.random.default_rng(11), np.random.default_rng(11)
    fly(a, ra, k_next, k_next + 100)
    fly(b, rb, k_next, k_next + 100)
    assert a.counters[sensor].gated == b.counters[sensor].gated + 1 == gated_before + 1
    assert a.counters[sensor].fused == b.counters[sensor].fused
    # its NIS is ~ (10 + N(0, 1))² (+ chi2(2) for the USBL's other axes): far above the gate
    nis_a, nis_b = a.counters[sensor].nis, b.counters[sensor].nis
    assert len(nis_a) == len(nis_b) + 1
    i = next(i for i, (u, v) in enumerate(zip(nis_a, nis_b + [math.inf])) if u != v)
    assert nis_a[:i] + nis_a[i + 1 :] == nis_b
    gate = chi2.ppf(a.config.gate_probability, len(idx))
    assert nis_a[i] > gate and 50.0 < nis_a[i] < 200.0, (nis_a[i], gate)
    # the state and covariance are exactly those of the twin that never saw the outlier
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.P, b.P)


def test_a_three_sigma_sample_is_not_gated():
    """The gate is a chi-square bound at 0.9999 (3.9 sigma in one dof), not a hair trigger."""
    a, b = twin_filters()
    sigma_y = math.sqrt(a.P[2, 2] + (20.0 / (1025.0 * G0)) ** 2)
    t = 998 * DT  # after the last pressure sample (9.95 s), before the next (10 s), with an AHRS one
    assert a.push(PressureSample(t, P_SURFACE + 1025.0 * G0 * (X_TRUE[2] + 3.0 * sigma_y))) == "queued"
    fly(a, np.random.default_rng(5), 1000, 1100)
    fly(b, np.random.default_rng(5), 1000, 1100)
    assert a.counters["pressure"].fused == b.counters["pressure"].fused + 1
    assert a.counters["pressure"].gated == b.counters["pressure"].gated
    assert a.x[2] != b.x[2]  # it was fused


# --------------------------------------------------------------------------------------
# invalid samples


def test_a_stream_of_nan_samples_is_counted_invalid_and_keeps_the_state_finite():
    f = make_filter()
    rng = np.random.default_rng(7)
    fly(f, rng, 0, 500)
    before = {n: dataclasses.replace(c) for n, c in f.counters.items()}
    nan3 = np.full(3, np.nan)
    replace = {
        "pressure": lambda t: PressureSample(t, math.nan),
        "ahrs": lambda t: AttitudeSample(t, nan3.copy()),
        "dvl": lambda t: DvlSample(t, nan3.copy()),
    }
    states = []
    fly(f, rng, 500, 1000, replace=replace, each=lambda k, e: states.append((e.eta_ned, e.nu_body, e.horizon_x, e.P, e.health)))
    for eta, nu, xh, P, _ in states:
        assert np.all(np.isfinite(eta)) and np.all(np.isfinite(nu)) and np.all(np.isfinite(xh)) and np.all(np.isfinite(P))
    for name in replace:
        n_nan = sum(1 for k in range(500, 1000) if k % EVERY[name] == 0)
        n_good = sum(1 for k in range(0, 500) if k % EVERY[name] == 0)
        assert before[name].invalid == 0
        assert f.counters[name].invalid == n_nan, name
        # what was fused is exactly the good samples from before the NaN stream
        assert f.counters[name].fused + f.counters[name].gated == n_good, name
    # nothing usable from depth and attitude for 5 s: the filter says so
    assert states[-1][4] == Health.UNHEALTHY
    assert f.report()["pressure"]["stale"] and f.report()["ahrs"]["stale"]
    # the gyro and USBL went on being fused
    assert f.counters["gyro"].fused > before["gyro"].fused + 200


def test_nan_timestamp_is_invalid():
    f = make_filter()
    assert f.push(PressureSample(math.nan, P_SURFACE + 1e5)) == "invalid"
    assert f.counters["pressure"].invalid == 1


@pytest.mark.parametrize(
    "bad",
    [
        PressureSample(1.0, -50.0),  # negative absolute pressure
        PressureSample(1.0, 0.0),  # vacuum
        AttitudeSample(1.0, np.array([math.pi + 0.1, 0.0, 0.3])),  # roll beyond pi
        AttitudeSample(1.0, np.array([0.0, 2.0, 0.3])),  # pitch beyond pi/2
        DvlSample(1.0, np.array([50.0, 0.0, 0.0])),  # 50 m/s over the seabed
        GyroSample(1.0, np.array([0.0, 0.0, 100.0])),  # 100 rad/s
        UsblSample(1.0, np.array([0.0, 0.0, -100.0])),  # 100 m above the surface
    ],
    ids=lambda s: type(s).__name__,
)
def test_out_of_range_samples_are_invalid_and_never_fused(bad):
    a, b = make_filter(), make_filter()
    assert a.push(bad) == "invalid"
    assert a.counters[bad.sensor].invalid == 1
    fly(a, np.random.default_rng(2), 0, 300)
    fly(b, np.random.default_rng(2), 0, 300)
    assert a.counters[bad.sensor].fused == b.counters[bad.sensor].fused
    np.testing.assert_array_equal(a.x, b.x)


def test_dvl_without_bottom_lock_is_not_fused():
    a, b = make_filter(), make_filter()
    rng_a, rng_b = np.random.default_rng(4), np.random.default_rng(4)
    fly(a, rng_a, 0, 200)
    fly(b, rng_b, 0, 200)
    # a perfectly plausible velocity, but no bottom lock
    assert a.push(DvlSample(2.005, np.array([0.5, 0.0, 0.0]), valid=False)) == "invalid"
    fly(a, rng_a, 200, 400)
    fly(b, rng_b, 200, 400)
    assert a.counters["dvl"].invalid == 1
    assert a.counters["dvl"].fused == b.counters["dvl"].fused
    np.testing.assert_array_equal(a.x, b.x)


def _gps_config():
    kinds = ("pressure", "ahrs", "gyro", "dvl", "usbl", "gps")
    return estimator_config_from_table({"sensors": {k: {} for k in kinds}})


@pytest.mark.parametrize("depth, fused", [(10.0, False), (0.0, True)])
def test_gps_is_refused_below_its_maximum_depth(depth, fused):
    x = X_TRUE.copy()
    x[2] = depth
    cfg = _gps_config()
    assert (depth > cfg.gps_max_depth_m) == (not fused)
    a, b = make_filter(cfg, x0=x), make_filter(cfg, x0=x)
    hover = MODEL.g(x[0:6])

    def run(f, rng, k0, k1):
        for k in range(k0, k1):
            for s in samples_at(k, rng, x=x):
                f.push(s)
            f.advance(k * DT)
            f.set_input(k * DT, hover)

    run(a, np.random.default_rng(1), 0, 300)
    run(b, np.random.default_rng(1), 0, 300)
    assert a.push(GpsSample(302 * DT, x[0:2] + np.array([1.0, -1.0]))) == "queued"  # with an AHRS sample
    run(a, np.random.default_rng(9), 300, 400)
    run(b, np.random.default_rng(9), 300, 400)
    c = a.counters["gps"]
    if fused:
        assert (c.fused, c.invalid) == (1, 0)
        assert not np.array_equal(a.x, b.x)
    else:
        assert (c.fused, c.invalid) == (0, 1)
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.P, b.P)


# --------------------------------------------------------------------------------------
# unknown sensors


def test_unknown_sensor_names_are_counted_and_never_fused():
    a, b = make_filter(), make_filter()
    strangers = [
        PressureSample(0.5, P_SURFACE + 1025.0 * G0 * 3.0, sensor="bar02"),  # a name not configured
        DvlSample(0.5, np.array([1.0, 0.0, 0.0]), sensor="usbl"),  # a configured name, wrong kind
        UsblSample(0.5, np.array([5.0, 5.0, 5.0]), sensor="pressure"),
    ]
    assert [a.push(s) for s in strangers] == ["unknown sensor"] * 3
    assert a.unknown_sensor_samples == 3
    assert set(a.counters) == set(b.counters) == {"pressure", "ahrs", "gyro", "dvl", "usbl"}
    fly(a, np.random.default_rng(6), 0, 200)
    fly(b, np.random.default_rng(6), 0, 200)
    np.testing.assert_array_equal(a.x, b.x)
    assert a.report() == b.report()


# --------------------------------------------------------------------------------------
# time: out of order, duplicates, late; no prediction with dt <= 0


def _stream(seed: int, k_end: int) -> list:
    rng = np.random.default_rng(seed)
    return [s for k in range(k_end) for s in samples_at(k, rng)]


@pytest.mark.parametrize("backend", ["compiled", "filterpy"])
def test_out_of_order_and_duplicate_samples_never_predict_with_nonpositive_dt(monkeypatch, backend):
    dts, output_steps = [], []
    transition, predict, predict_over = kernels.transition_and_half, kernels.predict, kernels.predict_over_inputs
    rk4 = filter_module._rk4

    def recording_transition(x, tau, dt, p):  # the filterpy backend's F
        dts.append(dt)
        return transition(x, tau, dt, p)

    def recording_predict(x, P, tau, dt, accel_psd, p):  # the compiled backend's prediction
        dts.append(dt)
        return predict(x, P, tau, dt, accel_psd, p)

    ekf_dts = []

    def recording_rk4(x, tau, dt, p):  # filterpy's predict of the state (its predict_x)
        ekf_dts.append(dt)
        return rk4(x, tau, dt, p)

    def recording_predict_over(x, in_t, in_tau, lo, hi, t0, t1, max_step, p):  # the output prediction
        output_steps.append(t1 - t0)  # a span of 0 takes no step (advance twice to one time)
        return predict_over(x, in_t, in_tau, lo, hi, t0, t1, max_step, p)

    predict_and_update = kernels.predict_and_update_packed

    def recording_predict_and_update(x, P, t0, t1, *rest):  # the compiled one-sample fast path
        dts.append(t1 - t0)
        return predict_and_update(x, P, t0, t1, *rest)

    monkeypatch.setattr(kernels, "predict_and_update_packed", recording_predict_and_update)
    monkeypatch.setattr(kernels, "transition_and_half", recording_transition)
    monkeypatch.setattr(kernels, "predict", recording_predict)
    monkeypatch.setattr(kernels, "predict_over_inputs", recording_predict_over)
    monkeypatch.setattr(filter_module, "_rk4", recording_rk4)

    k_end = 800
    stream = _stream(21, k_end)
    rng = np.random.default_rng(22)
    # arrival = measurement time + a latency of 0..0.25 s (inside the 0.3 s fusion delay),
    # in order per sensor (a real sensor's link is FIFO), out of order across sensors
    arrivals = []
    last = {}
    for s in stream:
        if s.sensor == "usbl":
            continue  # see below
        arrive = max(s.t + rng.uniform(0.0, 0.25), last.get(s.sensor, -1.0))
        last[s.sensor] = arrive
        arrivals.append((arrive, s))
    # duplicates: 10 % of the samples arrive a second time, 0..0.1 s after the first copy
    dup = [(a + rng.uniform(0.0, 0.1), s) for a, s in arrivals if rng.random() < 0.1]
    # the USBL arrives 0.5 s after it measured, past the horizon: every one is late
    usbl = [(s.t + 0.5, s) for s in stream if s.sensor == "usbl"]
    queue = sorted(arrivals + dup + usbl, key=lambda item: item[0])

    f = make_filter(backend=backend)
    i = 0
    results = {}
    for k in range(k_end + 100):
        t = k * DT
        while i < len(queue) and queue[i][0] <= t + 1e-9:
            res = f.push(queue[i][1])
            results[res] = results.get(res, 0) + 1
            i += 1
        f.advance(t)
        f.set_input(t, HOVER)
    assert i == len(queue)

    assert dts and output_steps
    assert min(dts) > 0.0 and min(output_steps) >= 0.0 and max(output_steps) > 0.0
    if backend == "filterpy":
        assert ekf_dts == dts and min(ekf_dts) > 0.0
    # the covariance was carried over exactly the horizon's span, step by step
    assert sum(dts) == pytest.approx(f.t, abs=1e-9)
    assert max(dts) <= f.config.predict_step_s + 1e-12
    n_late = sum(f.counters[n].late for n in f.counters)
    assert n_late == len(dup) + len(usbl) == results["late"]
    assert f.counters["usbl"].late == len(usbl) and f.counters["usbl"].fused == 0
    for name in ("pressure", "ahrs", "gyro", "dvl"):
        n = sum(1 for s in stream if s.sensor == name)
        assert f.counters[name].fused + f.counters[name].gated == n, name


def test_delivery_order_within_the_fusion_delay_does_not_change_the_estimate():
    """Fusing at the delayed horizon in measurement-time order makes the result independent
    of the order of arrival (to round-off: simultaneous updates commute)."""
    k_end = 600
    stream = [s for s in _stream(31, k_end) if s.sensor != "usbl"] + [s for s in _stream(31, k_end) if s.sensor == "usbl"]
    rng = np.random.default_rng(32)
    in_order, shuffled = make_filter(), make_filter()
    by_time = sorted(stream, key=lambda s: s.t)
    latency = {"pressure": 0.02, "ahrs": 0.25, "gyro": 0.0, "dvl": 0.15, "usbl": 0.28}
    late_arrivals = sorted(((s.t + latency[s.sensor], rng.random(), s) for s in stream), key=lambda a: (a[0], a[1]))
    i = j = 0
    for k in range(k_end + 60):
        t = k * DT
        while i < len(by_time) and by_time[i].t <= t + 1e-9:
            in_order.push(by_time[i])
            i += 1
        while j < len(late_arrivals) and late_arrivals[j][0] <= t + 1e-9:
            shuffled.push(late_arrivals[j][2])
            j += 1
        in_order.advance(t)
        shuffled.advance(t)
        in_order.set_input(t, HOVER)
        shuffled.set_input(t, HOVER)
    def fusion_counts(f):  # staleness is timed from arrival, which differs here by design
        return {name: {k: v for k, v in c.items() if k != "stale"} for name, c in f.report().items()}

    assert fusion_counts(in_order) == fusion_counts(shuffled)
    assert sum(c["late"] for c in shuffled.report().values()) == 0
    np.testing.assert_allclose(shuffled.x, in_order.x, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(shuffled.P, in_order.P, rtol=1e-7, atol=1e-12)


def test_samples_older_than_the_horizon_or_than_their_sensors_last_are_late():
    f = make_filter()
    fly(f, np.random.default_rng(8), 0, 1000, skip=("usbl",))
    horizon = f.t
    assert horizon == pytest.approx(9.99 - 0.3)
    # a USBL fix (none since t = 0) stamped before the horizon: too old to fuse
    assert f.push(UsblSample(horizon - 0.05, X_TRUE[0:3])) == "late"
    # one newer than the horizon is queued; a second copy of it, and an older one, are late
    assert f.push(UsblSample(horizon + 0.05, X_TRUE[0:3])) == "queued"
    assert f.push(UsblSample(horizon + 0.05, X_TRUE[0:3])) == "late"
    assert f.push(UsblSample(horizon + 0.04, X_TRUE[0:3])) == "late"
    assert f.counters["usbl"].late == 3


def test_time_going_backwards_raises():
    f = make_filter()
    f.advance(5.0)
    with pytest.raises(EstimatorError):
        f.advance(4.99)
    with pytest.raises(ValueError):  # EstimatorError is a ValueError
        f.advance(4.0)
    with pytest.raises(EstimatorError):
        f.advance(math.nan)
    f.advance(5.0)  # the same time again is fine
    assert f.advance(5.5).t == 5.5


def test_inputs_out_of_order_or_not_finite_raise():
    f = make_filter()
    f.set_input(2.0, HOVER)
    with pytest.raises(EstimatorError):
        f.set_input(1.0, HOVER)
    with pytest.raises(ValueError):
        f.set_input(3.0, np.array([0.0, 0.0, math.nan, 0.0, 0.0, 0.0]))
    with pytest.raises(EstimatorError):
        f.set_input(3.0, np.zeros(5))
    f.set_input(2.0, np.zeros(6))  # the same time replaces the input


# --------------------------------------------------------------------------------------
# depth from pressure


@pytest.mark.parametrize("rho", [1025.0, 997.0])
def test_depth_from_pressure_is_hydrostatic(rho):
    f = make_filter(water_density_kg_m3=rho)
    for z in (0.0, 0.37, 10.0, 123.4, 3000.0):
        p = P_SURFACE + rho * G0 * z
        assert f.depth_from_pressure(p) == pytest.approx(z, abs=1e-9)
    assert f.depth_from_pressure(P_SURFACE + 10_000.0) == pytest.approx(10_000.0 / (rho * G0), rel=1e-12)


@pytest.mark.parametrize("rho", [1025.0, 997.0])
def test_simulated_pressure_samples_give_the_true_depth(rho):
    """sitl.sensors turns a depth into pressure; the filter, set for the same water, turns it
    back into the same depth, and fuses it into its state."""
    depth = 23.456
    model = SensorModel("pressure", "pressure", 20.0, np.array([1e-9]))
    suite = SensorSuite((model,), seed=0, water_density_kg_m3=rho, surface_pressure_pa=P_SURFACE)
    eta = np.array([0.0, 0.0, depth, 0.0, 0.0, 0.0])
    suite.measure(0.0, eta, np.zeros(6))
    (s,) = suite.deliver(0.0)
    assert s.pressure_pa == pytest.approx(P_SURFACE + rho * G0 * depth, abs=1e-6)
    f = make_filter(water_density_kg_m3=rho)
    assert f.depth_from_pressure(s.pressure_pa) == pytest.approx(depth, abs=1e-9)
    # the other water's density would be off by the ratio of the densities
    other = make_filter(water_density_kg_m3=997.0 if rho == 1025.0 else 1025.0)
    assert other.depth_from_pressure(s.pressure_pa) == pytest.approx(depth * rho / other.config.water_density_kg_m3, rel=1e-9)

    # fused: a filter that starts 1 m off in depth settles on the true depth
    x0 = X_TRUE.copy()
    x0[2] = depth - 1.0  # 2 sigma of the initial covariance: not gated
    f = make_filter(water_density_kg_m3=rho, x0=x0)
    hover = MODEL.g(eta)
    times = []
    for k in range(300):
        t = k * DT
        suite.measure(t, eta, np.zeros(6))
        for s in suite.deliver(t):
            assert f.push(s) == "queued"
            times.append(s.t)
        f.advance(t)
        f.set_input(t, hover)
    assert f.x[2] == pytest.approx(depth, abs=1e-3)
    c = f.counters["pressure"]
    assert c.gated == 0 and c.fused == sum(1 for t in times if t <= f.t) > 50


# --------------------------------------------------------------------------------------
# health and report


def test_health_ok_when_fresh_and_report_counts_per_sensor():
    f = make_filter()
    est = fly(f, np.random.default_rng(12), 0, 500)
    assert est.health == Health.OK
    rep = f.report()
    assert set(rep) == {"pressure", "ahrs", "gyro", "dvl", "usbl"}
    for name, row in rep.items():
        assert set(row) == {"fused", "gated", "reset", "invalid", "late", "future", "unused", "stale"}
        assert row["stale"] is False and row["reset"] == 0
        # every sample measured up to the horizon (4.69 s) was fused (none gated at rest)
        n = sum(1 for k in range(500) if k % EVERY[name] == 0 and k * DT <= f.t + 1e-9)
        assert row["fused"] + row["gated"] == n, name
        assert row["gated"] <= 1


@pytest.mark.parametrize(
    "silent, expected",
    [("pressure", Health.UNHEALTHY), ("ahrs", Health.UNHEALTHY), ("dvl", Health.DEGRADED), ("usbl", Health.DEGRADED)],
)
def test_health_of_a_silent_sensor(silent, expected):
    f = make_filter()
    rng = np.random.default_rng(13)
    fly(f, rng, 0, 300)
    timeout = DEFAULTS[silent].timeout_s
    k_silent = int(round((timeout + 1.0) / DT))  # silent for its timeout + 1 s
    est = fly(f, rng, 300, 300 + k_silent, skip=(silent,))
    assert est.health == expected
    assert f.report()[silent]["stale"] is True
    assert [n for n, r in f.report().items() if r["stale"]] == [silent]
    # and back to OK once it speaks again
    est = fly(f, rng, 300 + k_silent, 300 + k_silent + 200)
    assert est.health == Health.OK


@pytest.mark.parametrize("fusion_delay_s", [0.3, 0.6, 1.0])
def test_fresh_sensors_are_not_stale_whatever_the_fusion_delay(fusion_delay_s):
    """A sensor delivering at its full rate is not 'silent for longer than its timeout'.

    A fusion delay of 0.6 s or 1 s is valid config (the range is 0..10 s) and what a USBL
    with 0.5-1 s latency needs; the pressure and AHRS timeouts are 0.5 s. Staleness must be
    judged on when the sensor last delivered, not on when the horizon got round to fusing it.
    """
    f = make_filter(fusion_delay_s=fusion_delay_s)
    est = fly(f, np.random.default_rng(14), 0, 500)
    assert [n for n, r in f.report().items() if r["stale"]] == []
    assert est.health == Health.OK


# --------------------------------------------------------------------------------------
# DVL / USBL dropout: the horizontal position covariance grows, then shrinks


def test_dropout_grows_then_shrinks_the_horizontal_position_covariance():
    f = make_filter(accel_psd=PROCESS_PSD)
    rng = np.random.default_rng(15)
    trace = {}

    def record(k, est):
        if k % 100 == 0:
            trace[k // 100] = (est.P[0, 0] + est.P[1, 1], est.health, est.P[6, 6] + est.P[7, 7], est.P)

    fly(f, rng, 0, 2001, each=record)  # aided, 0..20 s
    fly(f, rng, 2001, 4000, skip=("dvl", "usbl"), each=record)  # no DVL, no USBL 20..40 s
    fly(f, rng, 4000, 5001, each=record)  # aided again from 40 s
    before = trace[20][0]
    # the horizon is 0.3 s behind: from 21 s to 40 s it has no aiding at all
    growth = [trace[s][0] for s in range(21, 41)]
    assert all(b >= a for a, b in zip(growth, growth[1:])), growth
    assert growth[-1] > 100.0 * before
    # independent upper bound: an undamped double integrator driven by the same white
    # acceleration, from the covariance at 20.3 s (the seed's damping can only slow the growth)
    T = 40.0 - 20.3
    P0 = trace[20][3]
    q = PROCESS_PSD[0]
    cross = np.abs(P0[0:2, 6:8]).sum()
    bound = P0[0, 0] + P0[1, 1] + 2 * T * cross + T * T * (P0[6, 6] + P0[7, 7]) + 2 * q * T**3 / 3
    assert growth[-1] < bound, (growth[-1], bound)
    assert trace[30][1] == Health.DEGRADED and trace[10][1] == Health.OK
    # fixes return at 40 s (fused from 40.3 s on): it shrinks at once and keeps shrinking
    after = [trace[s][0] for s in range(41, 51)]
    assert after[0] < 0.05 * growth[-1]
    assert all(b <= a * 1.01 for a, b in zip(after, after[1:])), after
    assert after[-1] < 4.0 * before
    assert trace[50][1] == Health.OK


# --------------------------------------------------------------------------------------
# covariance health over a long run


@pytest.mark.parametrize("psd", [None, PROCESS_PSD], ids=["default-psd", "no-roll-pitch-noise"])
def test_covariance_stays_symmetric_positive_definite(psd):
    f = make_filter() if psd is None else make_filter(accel_psd=psd)
    rng = np.random.default_rng(16)
    worst = {"asym": 0.0, "min_eig": math.inf}

    def check(k, est):
        P = est.P
        worst["asym"] = max(worst["asym"], float(np.max(np.abs(P - P.T))))
        eig = np.linalg.eigvalsh(P)
        worst["min_eig"] = min(worst["min_eig"], float(eig[0]))
        if k % 500 == 0:
            np.linalg.cholesky(P)

    fly(f, rng, 0, 4000, each=check)
    fly(f, rng, 4000, 5000, skip=("dvl", "usbl"), each=check)  # a dropout on the way
    fly(f, rng, 5000, 12000, each=check)  # 120 s in all
    assert worst["asym"] == 0.0
    assert worst["min_eig"] > 0.0
    assert f.health() == Health.OK


# --------------------------------------------------------------------------------------
# process noise at speed


SEED_M11, SEED_D_LIN_U, SEED_D_QUAD_U = 99.0, 10.0, 227.18  # the seed's surge figures


@pytest.mark.parametrize("speed", [0.0, 5.83], ids=["at-rest", "path-2-speed"])
def test_unaided_surge_variance_settles_at_the_damped_random_walk_value(speed):
    """With no velocity measurement, the surge error of the seed's vehicle moving at ``speed``
    is a damped random walk e' = -a e + w, a = (d_lin + 2 d_quad |u|) / m, E[w w] = q δ: its
    stationary variance is q / (2 a). The filter's P[u, u] should settle there (within 10 %),
    at rest and at the seed's path-2 speed (5.83 m/s) alike, stepping as the runner does (0.01 s).

    Q = q dt (kernels.process_noise) is the white-noise increment of an *undamped* velocity;
    with a dt = 0.27 at 5.83 m/s the damping inside each step is not negligible.
    """
    q = PROCESS_PSD[0]
    a = (SEED_D_LIN_U + 2.0 * SEED_D_QUAD_U * speed) / SEED_M11
    x = X_TRUE.copy()
    x[6] = speed
    tau = MODEL.D(x[6:12]) @ x[6:12] + MODEL.g(x[0:6])  # holds the speed
    f = make_filter(x0=x, accel_psd=PROCESS_PSD)
    n = int(round(max(40.0, 10.0 / a) / DT))
    for k in range(n):
        f.set_input(k * DT, tau)
        f.advance(k * DT)
    assert f.x[6] == pytest.approx(speed, abs=1e-6)  # the model holds the speed too
    expected = q / (2.0 * a)
    assert f.P[6, 6] == pytest.approx(expected, rel=0.10), (f.P[6, 6], expected, f.P[6, 6] / expected)


def test_filter_alone_on_its_own_model_is_consistent_at_rest():
    """The filter against a truth that is exactly its model plus its assumed process noise
    (seed model, RK4, white acceleration of PSD accel_psd, 0.01 s ZOH) and its sensors' noise:
    the mean NIS of every sensor lies in its two-sided chi-square interval (innovations of a
    consistent filter are white, so M samples of dimension m sum to chi2(M m)). Five sensors
    are tested at once: each at 1 - 0.05/5 (Bonferroni), so that the family is at 95 %."""
    psd = np.array(PROCESS_PSD)
    cfg = estimator_config_from_table({"accel_psd": PROCESS_PSD})
    rng = np.random.default_rng(17)
    noise = np.random.default_rng(18)
    # the filter starts off by a draw from its own initial covariance
    f = make_filter(cfg, x0=X_TRUE + cfg.initial_sigma * np.random.default_rng(19).standard_normal(12))
    x = X_TRUE.copy()
    M = MODEL.M
    for k in range(2500):
        t = k * DT
        for s in samples_at(k, rng, x=x):
            f.push(s)
        f.advance(t)
        f.set_input(t, HOVER)
        w = HOVER + M @ (np.sqrt(psd / DT) * noise.standard_normal(6))
        x = rk4_vehicle_step(x, w, np.zeros(3), DT, MODEL.packed)
    for name in ("pressure", "ahrs", "gyro", "dvl", "usbl"):
        nis = np.array(f.counters[name].nis)
        m = len(DEFAULTS[name].sigma)
        alpha = 0.05 / 5
        lo, hi = chi2.ppf(alpha / 2, len(nis) * m) / len(nis), chi2.ppf(1 - alpha / 2, len(nis) * m) / len(nis)
        assert lo <= nis.mean() <= hi, (name, nis.mean(), lo, hi, len(nis))


# --------------------------------------------------------------------------------------
# config validation


@pytest.mark.parametrize(
    "table, key, words",
    [
        ({"fusion_delay": 0.3}, "estimation", "fusion_delay"),
        ({"sensors": {"pressure": {"sigmaa": 20.0}, "ahrs": {}}}, "estimation.sensors.pressure", "sigmaa"),
        ({"sensors": {"pressure": {"sigma": -20.0}, "ahrs": {}}}, "estimation.sensors.pressure.sigma", ""),
        ({"sensors": {"pressure": {"sigma": 0.0}, "ahrs": {}}}, "estimation.sensors.pressure.sigma", "> 0"),
        ({"sensors": {"pressure": {}, "ahrs": {"sigma_deg": [0.3, -0.3, 1.5]}}}, "estimation.sensors.ahrs.sigma_deg", ""),
        ({"sensors": {"pressure": {}, "ahrs": {}, "dvl": {"timeout_s": -1.0}}}, "estimation.sensors.dvl.timeout_s", ""),
        ({"sensors": {"bar30": {"sigma": 10.0}, "ahrs": {}}}, "estimation.sensors.bar30.kind", ""),
        ({"sensors": {"ahrs": {}, "dvl": {}}}, "estimation.sensors", "pressure"),
        ({"sensors": {"pressure": {}, "gyro": {}, "dvl": {}}}, "estimation.sensors", "AHRS"),
        ({"accel_psd": [0.02, 0.02, -0.02, 0.0, 0.0, 0.01]}, "estimation.accel_psd", ""),
        ({"initial_sigma": 0.0}, "estimation.initial_sigma", ""),
        ({"gate_probability": 1.0}, "estimation.gate_probability", ""),
    ],
)
def test_bad_estimator_config_raises_config_error_naming_the_key(table, key, words):
    with pytest.raises(ConfigError) as exc:
        estimator_config_from_table(table)
    # the key, or one element of it for a vector ("...sigma[0]")
    assert exc.value.key == key or exc.value.key.startswith(key + "["), exc.value.key
    assert key in str(exc.value) and words in str(exc.value)


def test_good_estimator_config_is_read_in_si():
    cfg = estimator_config_from_table(
        {"sensors": {"bar30": {"kind": "pressure", "sigma": 10.0}, "ahrs": {"sigma_deg": 0.5}, "dvl": {"required": True}},
         "water_density_kg_m3": 997.0, "fusion_delay_s": 0.5}
    )
    assert [s.name for s in cfg.sensors] == ["bar30", "ahrs", "dvl"]
    bar30, ahrs, dvl = cfg.sensors
    assert bar30.kind == "pressure" and bar30.sigma.tolist() == [10.0]
    np.testing.assert_allclose(ahrs.sigma, np.radians([0.5, 0.5, 0.5]))
    assert dvl.required and dvl.timeout_s == DEFAULTS["dvl"].timeout_s
    assert cfg.water_density_kg_m3 == 997.0 and cfg.fusion_delay_s == 0.5
    # the default set when no sensors are given
    assert [s.name for s in estimator_config_from_table({}).sensors] == ["pressure", "ahrs", "gyro", "dvl", "usbl"]


def test_samples_stamped_far_ahead_of_the_filter_clock_are_refused_as_future():
    """A sample from a clock far ahead (corrupt, forged) would make the filter predict hours
    ahead and stall the loop: refused and counted, and the filter goes on."""
    f = make_filter()
    f.advance(1.0)
    assert f.push(PressureSample(1.0 + 3600.0, 101325.0 + 1025.0 * 9.80665 * 2.0)) == "future"
    assert f.push(PressureSample(1.5, 101325.0 + 1025.0 * 9.80665 * 2.0)) == "queued"  # half a second ahead is fine
    assert f.counters["pressure"].future == 1
    est = f.advance(2.0)
    assert est.t == 2.0
