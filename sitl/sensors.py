"""Sensor models for the plant: samples from the true state, as real sensors give them.

Each sensor measures at its own rate, adds white noise and (where real ones have it) a bias
that follows a random walk, delivers its sample ``latency_s`` after the measurement time
the sample carries, and drops out: at random (``dropout_probability`` per sample) and in
configured windows (``dropouts = [[start_s, end_s], ...]``), where a DVL reports lost
bottom lock instead of falling silent. All randomness comes from one seeded generator.
Defaults are those of :mod:`autopilot.estimation.config`.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field

import numpy as np

from autopilot.config import Table
from autopilot.estimation.config import DEFAULTS, KINDS
from autopilot.estimation.samples import (
    AttitudeSample,
    DvlSample,
    GpsSample,
    GyroSample,
    ImuSample,
    PressureSample,
    Sample,
    UsblSample,
)
from autopilot.model.constants import GRAVITY
from autopilot.model.kinematics import Rzyx, ssa_array


@dataclass(frozen=True)
class SensorModel:
    """One simulated sensor. ``sigma``, ``bias_sigma`` and ``bias_walk`` are in the sample's
    units (Pa, rad, rad/s, m/s, m); ``bias_walk`` per √s."""

    name: str
    kind: str
    rate_hz: float
    sigma: np.ndarray
    latency_s: float = 0.0
    bias_sigma: np.ndarray | None = None
    bias_walk: np.ndarray | None = None
    dropout_probability: float = 0.0
    dropouts: tuple[tuple[float, float], ...] = ()

    def in_dropout(self, t: float) -> bool:
        return any(start <= t < end for start, end in self.dropouts)


def default_model(kind: str, name: str | None = None) -> SensorModel:
    d = DEFAULTS[kind]
    return SensorModel(name or kind, kind, d.rate_hz, np.array(d.sigma), d.latency_s)


@dataclass
class _State:
    next_t: float
    bias: np.ndarray
    last_t: float | None = None


@dataclass
class SensorSuite:
    """The sensors of one run. Call :meth:`measure` at each plant step with the truth, then
    :meth:`deliver` for what has arrived by then."""

    models: tuple[SensorModel, ...]
    seed: int = 0
    water_density_kg_m3: float = 1025.0
    surface_pressure_pa: float = 101325.0
    gps_max_depth_m: float = 0.3
    _rng: np.random.Generator = field(init=False, repr=False)
    _states: dict[str, _State] = field(init=False, repr=False)
    _in_flight: list = field(init=False, repr=False)
    _seq: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._states = {}
        for m in self.models:
            n = len(m.sigma)
            bias = self._rng.normal(0.0, m.bias_sigma) if m.bias_sigma is not None else np.zeros(n)
            self._states[m.name] = _State(next_t=0.0, bias=np.asarray(bias, dtype=np.float64))
        self._in_flight = []

    def measure(self, t: float, eta: np.ndarray, nu: np.ndarray, nu_dot: np.ndarray | None = None) -> None:
        """Take every sample due at time ``t`` from the true state (NED pose, body velocity)."""
        for m in self.models:
            st = self._states[m.name]
            if t + 1e-12 < st.next_t:
                continue
            st.next_t = max(st.next_t + 1.0 / m.rate_hz, t + 0.5 / m.rate_hz)
            if m.bias_walk is not None and st.last_t is not None:
                st.bias = st.bias + m.bias_walk * math.sqrt(t - st.last_t) * self._rng.standard_normal(len(m.sigma))
            st.last_t = t
            if m.dropout_probability > 0.0 and self._rng.random() < m.dropout_probability:
                continue
            noise = m.sigma * self._rng.standard_normal(len(m.sigma))
            sample = self._sample(m, t, eta, nu, nu_dot, st.bias + noise)
            if sample is not None:
                heapq.heappush(self._in_flight, (t + m.latency_s, self._seq, sample))
                self._seq += 1

    def deliver(self, t: float) -> list[Sample]:
        """Samples whose delivery time has come, in the order they arrive."""
        out = []
        while self._in_flight and self._in_flight[0][0] <= t + 1e-12:
            out.append(heapq.heappop(self._in_flight)[2])
        return out

    def _sample(self, m: SensorModel, t: float, eta, nu, nu_dot, error) -> Sample | None:
        kind = m.kind
        dropped = m.in_dropout(t)
        if kind == "pressure":
            if dropped:
                return None
            depth = eta[2]
            return PressureSample(t, self.surface_pressure_pa + self.water_density_kg_m3 * GRAVITY * depth + error[0], m.name)
        if kind == "ahrs":
            return None if dropped else AttitudeSample(t, ssa_array(eta[3:6] + error), m.name)
        if kind == "gyro":
            return None if dropped else GyroSample(t, nu[3:6] + error, m.name)
        if kind == "imu":
            if dropped:
                return None
            accel = np.zeros(3) if nu_dot is None else nu_dot[0:3] + np.cross(nu[3:6], nu[0:3])
            gravity_body = Rzyx(eta[3], eta[4], eta[5]).T @ np.array([0.0, 0.0, GRAVITY])
            return ImuSample(t, accel - gravity_body + error, m.name)
        if kind == "dvl":
            return DvlSample(t, nu[0:3] + error, not dropped, m.name)
        if kind == "usbl":
            return None if dropped else UsblSample(t, eta[0:3] + error, m.name)
        if kind == "gps":
            if dropped or eta[2] > self.gps_max_depth_m:
                return None
            return GpsSample(t, eta[0:2] + error, m.name)
        raise AssertionError(kind)


def sensor_model_from_table(name: str, t: Table) -> SensorModel:
    """One ``[sensors.NAME]`` table of a scenario (units as in the estimator's config)."""
    kind = t.string("kind", name if name in KINDS else None, choices=KINDS)
    d = DEFAULTS[kind]
    n = len(d.sigma)
    angular = kind in ("ahrs", "gyro")
    scale = math.radians(1.0) if angular else 1.0
    suffix = "_deg" if angular else ""

    def vec(key: str, default):
        full = key + suffix
        if not t.has(full):
            return None if default is None else np.asarray(default, dtype=np.float64)
        return t.vector(full, n, None, min=0.0, broadcast=True) * scale

    sigma = vec("sigma", d.sigma)
    windows = []
    for i, window in enumerate(t._get("dropouts", [])):
        if not (isinstance(window, list) and len(window) == 2 and all(isinstance(v, (int, float)) for v in window) and window[0] <= window[1]):
            raise t.error(f"dropouts[{i}]", "must be [start_s, end_s] with start <= end")
        windows.append((float(window[0]), float(window[1])))
    model = SensorModel(
        name=name,
        kind=kind,
        rate_hz=t.number("rate_hz", d.rate_hz, min=0.01, max=1000.0),
        sigma=np.asarray(sigma, dtype=np.float64),
        latency_s=t.number("latency_s", d.latency_s, min=0.0, max=5.0),
        bias_sigma=vec("bias_sigma", None),
        bias_walk=vec("bias_walk", None),
        dropout_probability=t.number("dropout_probability", 0.0, min=0.0, max=1.0),
        dropouts=tuple(windows),
    )
    t.reject_unknown()
    return model
