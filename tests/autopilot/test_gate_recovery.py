"""The filter's gate timeout: a sensor gated for longer than its timeout has the states it
measures reset to its measurement, once; an outlier, or a burst shorter than the timeout,
never does it; the configuration refuses what it cannot mean.

The truth is the seed's vehicle holding still at 10 m depth, heading 0.3 rad (as in
test_estimation.py), sampled on a 100 Hz grid by the default sensors with their default
noise (seeded), fused at once in time order (``process``). The expectations are
independent of the filter's code: the time at which the timeout passes (the last fused
sample's time plus the timeout, against the sensors' sample grid), and the measurement's
own noise (R) as the bound on the error just after a reset.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.errors import ConfigError
from autopilot.estimation import (
    DEFAULTS,
    AttitudeSample,
    DvlSample,
    GyroSample,
    NavigationFilter,
    PressureSample,
    UsblSample,
    estimator_config_from_table,
)
from autopilot.estimation.config import DEFAULT_GATE_TIMEOUT_S
from autopilot.configfiles import load_vehicle
from autopilot.model import VehicleModel

G0 = 9.80665
RHO = 1025.0
P_SURFACE = 101325.0
MODEL = VehicleModel(load_vehicle("seed-auv"), "seed")
X_TRUE = np.array([0.0, 0.0, 10.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
HOVER = MODEL.g(X_TRUE[0:6])
DT = 0.01
EVERY = {"pressure": 5, "ahrs": 2, "gyro": 2, "dvl": 12, "usbl": 100}  # grid steps: 20, 50, 50, 8.3, 1 Hz
SIGMA_DEPTH_M = DEFAULTS["pressure"].sigma[0] / (RHO * G0)  # the pressure sensor's R, in depth
TIMEOUT_S = 2.02  # off the sensors' grids, so that no sample falls on the timeout itself


def _sample(name, t, rng, x):
    sigma = np.asarray(DEFAULTS[name].sigma)
    e = sigma * rng.standard_normal(len(sigma))
    if name == "pressure":
        return PressureSample(t, P_SURFACE + RHO * G0 * x[2] + e[0])
    if name == "ahrs":
        return AttitudeSample(t, x[3:6] + e)
    if name == "usbl":
        return UsblSample(t, x[0:3] + e)
    return GyroSample(t, x[9:12] + e) if name == "gyro" else DvlSample(t, x[6:9] + e)


def _filter(backend="compiled", **table) -> NavigationFilter:
    config = estimator_config_from_table({"backend": backend, **table})
    f = NavigationFilter(MODEL, config, t0=0.0, x0=X_TRUE.copy())
    f.set_input(0.0, HOVER)
    return f


def _fly(f, k0, k1, rng, truth=lambda name, t: X_TRUE, values=None, skip=()):
    """Fuse at once (``process``) what the sensors measure of ``truth(name, t)`` on steps
    k0..k1-1; ``values(name, t, sample)`` may stand in for a sample. Returns
    [(t, sensor, verdict)] and the filter's state and covariance just after each reset."""
    verdicts, after_reset = [], []
    for k in range(k0, k1):
        t = k * DT
        for name, n in EVERY.items():
            if k % n or name in skip:
                continue
            s = _sample(name, t, rng, truth(name, t))
            if values is not None:
                s = values(name, t, s)
            verdict = f.process(s)
            verdicts.append((t, name, verdict))
            if verdict == "reset":
                after_reset.append((t, name, s, f.x, f.P))
    return verdicts, after_reset


def _times(verdicts, name, verdict):
    return [t for t, n, v in verdicts if n == name and v == verdict]


@pytest.mark.parametrize("backend", ["compiled", "filterpy"])
def test_a_depth_step_is_gated_then_reset_once_after_the_timeout_and_the_estimate_agrees(backend):
    # at 3 s the vehicle is 5 m deeper than the filter knows (pressure and USBL see it):
    # the pressure sensor is gated until TIMEOUT_S has passed since its last fused sample
    f = _filter(backend, gate_timeout_s=TIMEOUT_S)
    deeper = X_TRUE + np.r_[0.0, 0.0, 5.0, np.zeros(9)]
    truth = lambda name, t: deeper if t >= 3.0 else X_TRUE  # noqa: E731
    verdicts, resets = _fly(f, 0, 900, np.random.default_rng(4), truth)
    last_fused = max(t for t in _times(verdicts, "pressure", "fused") if t < 3.0)
    assert last_fused == pytest.approx(2.95)
    # the first pressure sample more than the timeout after it: 5.00 s (4.97 s is the timeout)
    assert [(t, name) for t, name, *_ in resets] == [(pytest.approx(5.0), "pressure")]
    assert _times(verdicts, "pressure", "gated") == pytest.approx([k * 0.05 for k in range(60, 100)])
    t_r, _, s, x, P = resets[0]
    z = (s.pressure_pa - P_SURFACE) / (RHO * G0)
    assert x[2] == z  # the state is the measurement
    assert P[2, 2] == pytest.approx(SIGMA_DEPTH_M**2, rel=1e-12)  # its variance the measurement's R
    assert np.count_nonzero(P[2, :]) == 1 and np.count_nonzero(P[:, 2]) == 1  # no cross-covariance left
    assert abs(x[2] - deeper[2]) <= 5 * SIGMA_DEPTH_M  # the measurement's error is the estimate's
    # from then on every pressure sample fuses again: one reset, not a storm
    assert all(v == "fused" for t, n, v in verdicts if n == "pressure" and t > t_r)
    assert f.counters["pressure"].reset == 1 and f.report()["pressure"]["reset"] == 1
    assert f.counters["usbl"].reset == 0  # its depth agreed again before its own timeout passed
    # and it stays there: the filter's depth is fused from R-sized measurements again
    assert abs(f.x[2] - deeper[2]) <= 5 * SIGMA_DEPTH_M and f.P[2, 2] <= 2 * SIGMA_DEPTH_M**2
    c = f.counters["pressure"]
    assert c.fused + c.gated + c.reset == len([v for v in verdicts if v[1] == "pressure"])


@pytest.mark.parametrize("backend", ["compiled", "filterpy"])
def test_a_heading_step_resets_the_attitude_to_the_wrapped_measurement(backend):
    # at 1 s the heading is 2.5 rad further than the filter knows, and the AHRS says it with
    # a turn added (heading + 2 pi): the reset must put the heading in (-pi, pi]
    f = _filter(backend, gate_timeout_s=2.01)  # off the AHRS's 50 Hz grid
    turned = X_TRUE + np.r_[np.zeros(5), 2.5, np.zeros(6)]
    truth = lambda name, t: turned if t >= 1.0 else X_TRUE  # noqa: E731

    def values(name, t, s):
        return AttitudeSample(t, s.rpy_rad + np.r_[0.0, 0.0, 2 * math.pi]) if name == "ahrs" and t >= 1.0 else s

    verdicts, resets = _fly(f, 0, 500, np.random.default_rng(8), truth, values)
    assert [(t, name) for t, name, *_ in resets] == [(pytest.approx(3.0), "ahrs")]  # 0.98 + 2.01 < 3.00
    x = resets[0][3]
    sigma = np.asarray(DEFAULTS["ahrs"].sigma)
    assert -math.pi < x[5] <= math.pi
    np.testing.assert_array_less(np.abs(x[3:6] - turned[3:6]), 5 * sigma)
    np.testing.assert_allclose(np.diag(resets[0][4])[3:6], sigma**2, rtol=1e-12)
    assert f.counters["ahrs"].reset == 1 and abs(f.x[5] - turned[5]) <= 5 * sigma[2]


@pytest.mark.parametrize("backend", ["compiled", "filterpy"])
def test_a_burst_shorter_than_the_timeout_and_a_lone_outlier_are_gated_and_never_reset(backend):
    f = _filter(backend, gate_timeout_s=TIMEOUT_S)
    burst = lambda t: 3.0 <= t < 3.0 + TIMEOUT_S - 0.1  # noqa: E731

    def values(name, t, s):
        if name == "pressure" and burst(t):
            return PressureSample(t, s.pressure_pa + RHO * G0 * 5.0)  # 5 m off
        if name == "usbl" and t == pytest.approx(6.0):
            return UsblSample(t, s.position_ned + np.array([50.0, 0.0, 0.0]))  # one 50 m outlier
        return s

    verdicts, resets = _fly(f, 0, 900, np.random.default_rng(9), values=values)
    assert resets == [] and f.counters["pressure"].reset == f.counters["usbl"].reset == 0
    assert _times(verdicts, "pressure", "gated") == pytest.approx([t for t, n, _ in verdicts if n == "pressure" and burst(t)])
    assert len(_times(verdicts, "pressure", "gated")) == 39  # 3.00 to 4.90 s, 1.9 s of gated samples
    assert _times(verdicts, "usbl", "gated") == pytest.approx([6.0])
    assert abs(f.x[2] - X_TRUE[2]) <= 5 * math.sqrt(f.P[2, 2])


@pytest.mark.parametrize("samples, resets", [(3, 0), (1, 1)])
def test_a_lone_outlier_after_a_long_silence_is_not_a_reset(samples, resets):
    # the USBL falls silent for 6 s (more than the timeout), then its first fix is a 50 m
    # outlier: one gated sample in a row is fewer than gate_timeout_samples (3); where one
    # is enough (1), that outlier resets the position
    f = _filter(gate_timeout_s=TIMEOUT_S, gate_timeout_samples=samples)
    rng = np.random.default_rng(12)
    verdicts, _ = _fly(f, 0, 200, rng)
    verdicts += _fly(f, 200, 800, rng, skip=("usbl",))[0]
    outlier = lambda name, t, s: UsblSample(t, s.position_ned + np.array([0.0, 50.0, 0.0])) if name == "usbl" else s  # noqa: E731
    verdicts += _fly(f, 800, 801, rng, values=outlier)[0]
    assert f.counters["usbl"].reset == resets and f.counters["usbl"].gated == 1 - resets
    if resets == 0:
        verdicts += _fly(f, 801, 1100, rng)[0]
        assert _times(verdicts, "usbl", "gated") == pytest.approx([8.0])
        assert _times(verdicts, "usbl", "fused")[-2:] == pytest.approx([9.0, 10.0])


def test_a_timeout_of_zero_gates_for_ever_as_without_recovery():
    f = _filter(gate_timeout_s=0.0)
    deeper = X_TRUE + np.r_[0.0, 0.0, 5.0, np.zeros(9)]
    verdicts, resets = _fly(f, 0, 900, np.random.default_rng(4), lambda name, t: deeper if t >= 3.0 else X_TRUE)
    assert resets == [] and f.counters["pressure"].reset == 0
    assert _times(verdicts, "pressure", "gated") == pytest.approx([k * 0.05 for k in range(60, 180)])


def test_the_config_sets_the_timeout_per_sensor_and_refuses_what_it_cannot_mean():
    default = estimator_config_from_table({})
    assert DEFAULT_GATE_TIMEOUT_S == 5.0 and default.gate_timeout_samples == 3
    assert {s.name: s.gate_timeout_s for s in default.sensors} == dict.fromkeys(("pressure", "ahrs", "gyro", "dvl", "usbl"), 5.0)
    table = {"gate_timeout_s": 8.0, "gate_timeout_samples": 5, "sensors": {"pressure": {"gate_timeout_s": 0.0}, "ahrs": {}, "usbl": {}}}
    config = estimator_config_from_table(table)
    assert {s.name: s.gate_timeout_s for s in config.sensors} == {"pressure": 0.0, "ahrs": 8.0, "usbl": 8.0}
    assert config.gate_timeout_samples == 5
    bad = [
        ({"gate_timeout_s": -1.0}, "estimation.gate_timeout_s"),
        ({"gate_timeout_s": math.nan}, "estimation.gate_timeout_s"),
        ({"gate_timeout_s": 1e9}, "estimation.gate_timeout_s"),
        ({"gate_timeout_s": "5 s"}, "estimation.gate_timeout_s"),
        ({"gate_timeout_samples": 0}, "estimation.gate_timeout_samples"),
        ({"gate_timeout_samples": 2.5}, "estimation.gate_timeout_samples"),
        ({"sensors": {"pressure": {"gate_timeout_s": -0.5}, "ahrs": {}}}, "estimation.sensors.pressure.gate_timeout_s"),
        ({"gate_timeout": 5.0}, "gate_timeout"),  # a misspelt key
    ]
    for raw, key in bad:
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            estimator_config_from_table(raw, source="filter.toml")
