"""Sensor models for the plant: samples from the true state, as real sensors give them.

Each sensor measures at its own rate, adds white noise and (where real ones have it) a bias
that follows a random walk, delivers its sample ``latency_s`` after the measurement time
the sample carries, and drops out: at random (``dropout_probability`` per sample) and in
configured windows (``dropouts = [[start_s, end_s], ...]``), where a DVL reports lost
bottom lock instead of falling silent. All randomness comes from one seeded generator.
Defaults are those of :mod:`autopilot.estimation.config`.

The IMU measures what an accelerometer does: specific force in body FRD at its mounting
point ``position_body_m`` (r, from the body origin),

    f = v̇ + ω × v + ω̇ × r + ω × (ω × r) − R_bnᵀ [0, 0, g]

(Fossen 2021, §14.4: the acceleration of a body-fixed point, less gravity; ν = [v, ω]), so
it needs the plant's ν̇ at the measurement time: at rest and level it reads [0, 0, −g].

The DVL reports as VISION_POSITION_DELTA defines it: the change in position since its last
report, over the time since that report. The velocity it gives is that displacement / that
time (the interval's mean), dated at the interval's midpoint (whole µs, rounded down), the
time a mean velocity stands for, in the body frame of that midpoint (halfway, by the
rotation vector θ, from the previous body frame to the current), plus its error; it is
delivered ``latency_s`` after the report. Its first report has no previous one: the
velocity of that instant, over one nominal period. The link carries exactly this, and the
pilot reads it the same way (:func:`drivers.mavlink.hil.dvl_from_vision_position_delta`).

A step's measurements are taken by one compiled call (:func:`_measure_compiled`: the schedule,
the random walks, the draws from the suite's own generator, which numba shares with NumPy,
and every kind's sample but the DVL's, which is rare and left to the readable code). The
readable loop (``SensorSuite(compiled=False)``) is its twin: the two deliver the same samples
bit for bit and leave the generator in the same state (tests/sitl/test_sensor_semantics.py).
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from numba.typed import List

from autopilot.config import Table
from autopilot.estimation.config import DEFAULTS, GPS_MAX_DEPTH_M, KINDS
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
from autopilot.timebase import usec


@dataclass(frozen=True)
class SensorModel:
    """One simulated sensor. ``sigma``, ``bias_sigma`` and ``bias_walk`` are in the sample's
    units (Pa, rad, rad/s, m/s, m, m/s²); ``bias_walk`` per √s. ``position_body_m`` (3,) is
    where it is mounted, body FRD from the origin (the IMU's lever arm; others ignore it)."""

    name: str
    kind: str
    rate_hz: float
    sigma: np.ndarray
    latency_s: float = 0.0
    bias_sigma: np.ndarray | None = None
    bias_walk: np.ndarray | None = None
    dropout_probability: float = 0.0
    dropouts: tuple[tuple[float, float], ...] = ()
    position_body_m: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def in_dropout(self, t: float) -> bool:
        return bool(self.dropouts) and any(start <= t < end for start, end in self.dropouts)


def default_model(kind: str, name: str | None = None) -> SensorModel:
    d = DEFAULTS[kind]
    return SensorModel(name or kind, kind, d.rate_hz, np.array(d.sigma), d.latency_s)


@dataclass
class _State:
    next_t: float
    bias: np.ndarray
    last_t: float | None = None
    reported: tuple | None = None  # (t, eta (6,)) of the last sample sent (the DVL's reference)


#: each kind's code in the compiled measure
KIND_CODES = {kind: code for code, kind in enumerate(("pressure", "ahrs", "gyro", "imu", "dvl", "usbl", "gps"))}
_PRESSURE, _AHRS, _GYRO, _IMU, _DVL, _USBL, _GPS = (KIND_CODES[kind] for kind in ("pressure", "ahrs", "gyro", "imu", "dvl", "usbl", "gps"))


@dataclass
class SensorSuite:
    """The sensors of one run. Call :meth:`measure` at each plant step with the truth, then
    :meth:`deliver` for what has arrived by then. ``compiled`` (default) takes each step's
    measurements in one compiled call; False runs the readable loop, its twin."""

    models: tuple[SensorModel, ...]
    seed: int = 0
    water_density_kg_m3: float = 1025.0
    surface_pressure_pa: float = 101325.0
    gps_max_depth_m: float = GPS_MAX_DEPTH_M
    compiled: bool = True
    _rng: np.random.Generator = field(init=False, repr=False)
    _states: dict[str, _State] = field(init=False, repr=False)
    _in_flight: list = field(init=False, repr=False)
    _seq: int = field(init=False, default=0)
    _generator: object = field(init=False, default=None, repr=False, compare=False)  # _generator_box(_rng), made on first use

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_generator": None}  # the compiled box does not pickle; made again on use

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._states = {}
        for m in self.models:
            n = len(m.sigma)
            bias = self._rng.normal(0.0, m.bias_sigma) if m.bias_sigma is not None else np.zeros(n)
            self._states[m.name] = _State(next_t=0.0, bias=np.asarray(bias, dtype=np.float64))
        self._in_flight = []
        # per model, what measure() reads every step, looked up once
        self._schedule = [(m, self._states[m.name], len(m.sigma), 1.0 / m.rate_hz, 0.5 / m.rate_hz) for m in self.models]
        if self.compiled:
            self._packed = _pack_models(self.models, [self._states[m.name].bias for m in self.models])
            self._rows = np.empty(len(self.models), dtype=np.int64), np.empty((len(self.models), 3))
            # per model: the sample's class (None: the DVL's, made by _sample), name, size (0: a scalar), latency
            self._makers = [(_SAMPLE_CLASSES[m.kind], m.name, 0 if m.kind == "pressure" else len(m.sigma), m.latency_s) for m in self.models]
            self._constants = np.array([self.surface_pressure_pa, self.water_density_kg_m3, self.gps_max_depth_m], dtype=np.float64)

    def measure(self, t: float, eta: np.ndarray, nu: np.ndarray, nu_dot: np.ndarray | None = None) -> None:
        """Take every sample due at time ``t`` from the true state: ``eta`` (6,) NED pose,
        ``nu`` (6,) body velocity and ``nu_dot`` (6,) its derivative (m/s², rad/s²), which
        an IMU needs (refused without it when one is due); ``nu_dot`` may be a function
        that returns it, called only when an IMU is due."""
        if not self.compiled:
            self._measure_readable(t, eta, nu, nu_dot)
            return
        p = self._packed
        eta = np.asarray(eta, dtype=np.float64)
        nu = np.asarray(nu, dtype=np.float64)
        if self._generator is None:
            self._generator = _generator_box(self._rng)
        which, values = self._rows
        given = nu_dot if nu_dot is not None and not callable(nu_dot) else None
        args = (eta, nu, _NO_NU_DOT if given is None else np.asarray(given, dtype=np.float64), given is not None,
                p.table, p.codes, p.windows, self._constants, which, values)
        count = _measure_compiled(self._generator, float(t), *args)
        if count < 0:  # an IMU is due: ν̇ asked for, and the step taken again (nothing was drawn)
            nu_dot = nu_dot() if callable(nu_dot) else None
            if nu_dot is None:
                raise ValueError(f"IMU {self.models[-count - 1].name!r}: measure() needs the plant's nu_dot for specific force")
            count = _measure_compiled(self._generator, float(t), eta, nu, np.asarray(nu_dot, dtype=np.float64), True, *args[4:])
        for row in range(count):
            i = int(which[row])
            make, name, n, latency_s = self._makers[i]
            if make is None:  # the DVL: its error drawn, its interval's velocity measured here
                sample = self._sample(self.models[i], self._states[name], t, eta, nu, None, values[row, :3].copy())
            elif n == 0:
                sample = make(t, values[row, 0], name)
            else:
                sample = make(t, values[row, :n].copy(), name)
            heapq.heappush(self._in_flight, (t + latency_s, self._seq, sample))
            self._seq += 1

    def _measure_readable(self, t: float, eta: np.ndarray, nu: np.ndarray, nu_dot) -> None:
        rng = self._rng
        due = t + 1e-12
        for m, st, n, period, half_period in self._schedule:
            if due < st.next_t:
                continue
            st.next_t = max(st.next_t + period, t + half_period)
            if m.bias_walk is not None and st.last_t is not None:
                st.bias = st.bias + m.bias_walk * math.sqrt(t - st.last_t) * rng.standard_normal(n)
            st.last_t = t
            if m.dropout_probability > 0.0 and rng.random() < m.dropout_probability:
                continue
            noise = m.sigma * rng.standard_normal(n)
            sample = self._sample(m, st, t, eta, nu, nu_dot, st.bias + noise)
            if sample is not None:
                heapq.heappush(self._in_flight, (t + m.latency_s, self._seq, sample))
                self._seq += 1

    def deliver(self, t: float) -> list[Sample]:
        """Samples whose delivery time has come, in the order they arrive."""
        out = []
        while self._in_flight and self._in_flight[0][0] <= t + 1e-12:
            out.append(heapq.heappop(self._in_flight)[2])
        return out

    def _sample(self, m: SensorModel, st: _State, t: float, eta, nu, nu_dot, error) -> Sample | None:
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
            if callable(nu_dot):
                nu_dot = nu_dot()
            if nu_dot is None:
                raise ValueError(f"IMU {m.name!r}: measure() needs the plant's nu_dot for specific force")
            return ImuSample(t, specific_force_body(eta, nu, nu_dot, m.position_body_m) + error, m.name)
        if kind == "dvl":
            t_usec = usec(t)
            if st.reported is None:
                velocity = np.asarray(nu[0:3], dtype=np.float64)
                prev_usec = t_usec - usec(1.0 / m.rate_hz)
            else:
                prev_usec, eta_prev = st.reported
                R, R_prev = Rzyx(eta[3], eta[4], eta[5]), Rzyx(eta_prev[3], eta_prev[4], eta_prev[5])
                half_turn = _rotation_matrix(0.5 * _rotation_vector(R_prev.T @ R))  # current → midpoint frame
                velocity = half_turn @ (R.T @ (np.asarray(eta[0:3], dtype=np.float64) - eta_prev[0:3])) / ((t_usec - prev_usec) / 1e6)
            st.reported = (t_usec, np.array(eta, dtype=np.float64))
            t_mid = dvl_mid_time(prev_usec, t_usec)
            return DvlSample(t_mid, velocity + error, not m.in_dropout(t_mid), m.name)  # lock lost at the time it stands for
        if kind == "usbl":
            return None if dropped else UsblSample(t, eta[0:3] + error, m.name)
        if kind == "gps":
            if dropped or eta[2] > self.gps_max_depth_m:
                return None
            return GpsSample(t, eta[0:2] + error, m.name)
        raise AssertionError(kind)


_NO_NU_DOT = np.zeros(6)  # what the compiled measure gets when no IMU is due
_SAMPLE_CLASSES = {"pressure": PressureSample, "ahrs": AttitudeSample, "gyro": GyroSample, "imu": ImuSample, "dvl": None,
                   "usbl": UsblSample, "gps": GpsSample}


# the columns of the compiled measure's table, one row per model: its parameters, then the
# schedule's state, which the measure updates in place (LAST_T NaN: none yet)
PERIOD, HALF_PERIOD, DROPOUT_P, NEXT_T, LAST_T = range(5)
SIGMA, WALK, POSITION, BIAS = 5, 8, 11, 14  # 3 columns each
# the columns of its integer table
KIND, DIM, HAS_WALK, WINDOWS = range(4)


@dataclass(frozen=True)
class _PackedModels:
    """The models as the compiled measure reads them (vectors padded to 3): ``table`` (k, 17)
    floats by the columns above, ``codes`` (k, 4) integers, ``windows`` (k, most, 2) s."""

    table: np.ndarray
    codes: np.ndarray
    windows: np.ndarray


def _pack_models(models: tuple[SensorModel, ...], biases: list[np.ndarray]) -> _PackedModels:
    k = len(models)
    table = np.zeros((k, 17))
    codes = np.zeros((k, 4), dtype=np.int64)
    windows = np.zeros((k, max([len(m.dropouts) for m in models] + [1]), 2))
    for i, (m, bias) in enumerate(zip(models, biases)):
        table[i, PERIOD], table[i, HALF_PERIOD], table[i, DROPOUT_P] = 1.0 / m.rate_hz, 0.5 / m.rate_hz, m.dropout_probability
        table[i, LAST_T] = np.nan
        for column, vector in ((SIGMA, m.sigma), (WALK, m.bias_walk), (POSITION, m.position_body_m), (BIAS, bias)):
            if vector is not None:
                vector = np.asarray(vector, dtype=np.float64).ravel()
                table[i, column : column + len(vector)] = vector
        codes[i] = KIND_CODES[m.kind], len(m.sigma), m.bias_walk is not None, len(m.dropouts)
        for j, window in enumerate(m.dropouts):
            windows[i, j] = window
    return _PackedModels(table, codes, windows)


@njit(cache=True)
def _generator_box(rng):
    """``rng`` in a typed list of one: numba passes a list to a compiled function in well under
    a µs, but a ``Generator`` in about 10 (it looks up the bit generator's ctypes interface on
    every call). The list's item shares the Generator's state: a draw in either is a draw in
    both. Made once per suite and process (it does not pickle)."""
    box = List()
    box.append(rng)
    return box


@njit(cache=True)
def _measure_compiled(generator, t, eta, nu, nu_dot, have_nu_dot, table, codes, windows, constants, which, values):
    """:meth:`SensorSuite._measure_readable`, compiled: the same draws from the suite's
    generator (``generator[0]``, see :func:`_generator_box`) in the same order, the same
    arithmetic in the same order. ``constants`` is (surface pressure
    Pa, water density kg/m³, GPS cut-off depth m). Writes each sample taken into ``which``
    (its model) and ``values`` (its value; the DVL's error) and returns their count; the
    DVL's sample and every sample's delivery are the caller's. When an IMU is due and
    ``have_nu_dot`` is False, it returns −1 − that IMU's index before changing anything."""
    if not have_nu_dot:
        for i in range(table.shape[0]):
            if codes[i, KIND] == _IMU and t + 1e-12 >= table[i, NEXT_T]:
                return -1 - i
    rng = generator[0]
    surface_pa, density, gps_max_depth = constants[0], constants[1], constants[2]
    due = t + 1e-12
    count = 0
    error = np.empty(3)
    for i in range(table.shape[0]):
        row = table[i]
        if due < row[NEXT_T]:
            continue
        row[NEXT_T] = max(row[NEXT_T] + row[PERIOD], t + row[HALF_PERIOD])
        n = codes[i, DIM]
        if codes[i, HAS_WALK] and not math.isnan(row[LAST_T]):
            root = math.sqrt(t - row[LAST_T])
            step = rng.standard_normal(n)
            for j in range(n):
                row[BIAS + j] = row[BIAS + j] + row[WALK + j] * root * step[j]
        row[LAST_T] = t
        if row[DROPOUT_P] > 0.0 and rng.random() < row[DROPOUT_P]:
            continue
        noise = rng.standard_normal(n)
        for j in range(n):
            error[j] = row[BIAS + j] + row[SIGMA + j] * noise[j]
        dropped = False
        for w in range(codes[i, WINDOWS]):
            if windows[i, w, 0] <= t < windows[i, w, 1]:
                dropped = True
        kind = codes[i, KIND]
        if kind == _DVL:
            for j in range(3):
                values[count, j] = error[j]
        elif dropped or (kind == _GPS and eta[2] > gps_max_depth):
            continue
        elif kind == _PRESSURE:
            values[count, 0] = surface_pa + density * GRAVITY * eta[2] + error[0]
        elif kind == _AHRS:
            for j in range(3):  # ssa_array, angle by angle
                wrapped = np.mod(eta[3 + j] + error[j] + np.pi, 2.0 * np.pi)
                if wrapped == 0.0:
                    wrapped = 2.0 * np.pi
                values[count, j] = wrapped - np.pi
        elif kind == _GYRO:
            for j in range(3):
                values[count, j] = nu[3 + j] + error[j]
        elif kind == _IMU:
            force = _specific_force(eta, nu, nu_dot, row[POSITION : POSITION + 3])
            for j in range(3):
                values[count, j] = force[j] + error[j]
        else:  # USBL (3) and GPS (2): the position
            for j in range(n):
                values[count, j] = eta[j] + error[j]
        which[count] = i
        count += 1
    return count


# The rotation-vector maps of drivers.mavlink.hil, here too because sitl imports no
# driver (tests/drivers/test_wire_units.py holds the two pairs equal).
def _rotation_vector(R: np.ndarray) -> np.ndarray:
    cos_angle = min(1.0, max(-1.0, (float(R[0, 0] + R[1, 1] + R[2, 2]) - 1.0) / 2.0))
    angle = math.acos(cos_angle)
    axis_sin = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return axis_sin if angle < 1e-6 else axis_sin * (angle / math.sin(angle))


def _rotation_matrix(rotvec: np.ndarray) -> np.ndarray:
    w = np.asarray(rotvec, dtype=np.float64)
    angle = math.sqrt(float(w @ w))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if angle < 1e-9:
        return np.eye(3) + K + 0.5 * (K @ K)
    return np.eye(3) + (math.sin(angle) / angle) * K + ((1.0 - math.cos(angle)) / (angle * angle)) * (K @ K)


def dvl_mid_time(prev_usec: int, t_usec: int) -> float:
    """The midpoint (s) of a DVL interval given in whole µs, rounded down to a whole µs."""
    return (prev_usec + (t_usec - prev_usec) // 2) / 1e6


@njit(cache=True)
def _specific_force(eta, nu, nu_dot, r):
    """:func:`specific_force_readable`, compiled: each cross product written out as
    ``numpy.cross`` computes it, summed in the same order."""
    u, v, w, p, q, rr = nu[0], nu[1], nu[2], nu[3], nu[4], nu[5]
    pd, qd, rd = nu_dot[3], nu_dot[4], nu_dot[5]
    rx, ry, rz = r[0], r[1], r[2]
    wr0, wr1, wr2 = q * rz - rr * ry, rr * rx - p * rz, p * ry - q * rx  # ω × r
    R = Rzyx(eta[3], eta[4], eta[5])
    out = np.empty(3)
    out[0] = nu_dot[0] + (q * w - rr * v) + (qd * rz - rd * ry) + (q * wr2 - rr * wr1) - R[2, 0] * GRAVITY
    out[1] = nu_dot[1] + (rr * u - p * w) + (rd * rx - pd * rz) + (rr * wr0 - p * wr2) - R[2, 1] * GRAVITY
    out[2] = nu_dot[2] + (p * v - q * u) + (pd * ry - qd * rx) + (p * wr1 - q * wr0) - R[2, 2] * GRAVITY
    return out


def specific_force_body(eta: np.ndarray, nu: np.ndarray, nu_dot: np.ndarray, r_body_m: np.ndarray) -> np.ndarray:
    """What an ideal accelerometer at ``r_body_m`` (3,) reads (m/s², body FRD): the
    inertial acceleration of that point less gravity (module docstring). Compiled;
    :func:`specific_force_readable` is its twin."""
    return _specific_force(
        np.asarray(eta, dtype=np.float64), np.asarray(nu, dtype=np.float64), np.asarray(nu_dot, dtype=np.float64),
        np.asarray(r_body_m, dtype=np.float64),
    )


def specific_force_readable(eta: np.ndarray, nu: np.ndarray, nu_dot: np.ndarray, r_body_m: np.ndarray) -> np.ndarray:
    """:func:`specific_force_body` as the formula reads, in NumPy."""
    v, w = np.asarray(nu[0:3], dtype=np.float64), np.asarray(nu[3:6], dtype=np.float64)
    v_dot, w_dot = np.asarray(nu_dot[0:3], dtype=np.float64), np.asarray(nu_dot[3:6], dtype=np.float64)
    r = np.asarray(r_body_m, dtype=np.float64)
    accel = v_dot + np.cross(w, v) + np.cross(w_dot, r) + np.cross(w, np.cross(w, r))
    gravity_body = Rzyx(eta[3], eta[4], eta[5]).T @ np.array([0.0, 0.0, GRAVITY])
    return accel - gravity_body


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
        position_body_m=t.vector("position_body_m", 3, [0.0, 0.0, 0.0], min=-10.0, max=10.0),
    )
    t.reject_unknown()
    return model
