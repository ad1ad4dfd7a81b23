"""The navigation filter: an extended Kalman filter (filterpy) on the shared vehicle model.

State x = [eta (NED pose), nu (body velocity)], 12 entries, covariance P (12 × 12); with
``config.force_bias_psd`` set, x = [eta, nu, b], 15 entries (see *Force bias* below).

Prediction uses the vehicle model and the wrench last applied: the state by the same RK4
step as the plant, the covariance by F P Fᵀ + Q with F the model's Jacobian and Q white
acceleration noise on nu. Every measurement of this filter is linear in the state (depth,
attitude, rates, DVL velocity, USBL and GPS position), so each update is an EKF update with
a selection matrix H and angle-wrapped residuals, in the Joseph form.

Two backends compute those equations (``config.backend``). ``filterpy``: filterpy's
``ExtendedKalmanFilter`` (its ``predict`` with our ``predict_x`` and F, Q; its ``update``
with H, ``Hx`` and a residual hook), the reference. ``compiled`` (the default in the loop):
the same equations in two numba kernels, since filterpy's numpy code misses the per-sample
goal of :func:`benchmarks.stages.estimation` (one predict plus one update <= 25 µs median).
Tests hold the two to round-off.

Input. The prediction's input is the body wrench applied (:meth:`NavigationFilter.set_input`),
held until the next one. Thrusters deliver a command through a first-order lag (a T200's
time constant is 0.1 s), and a wrench that changes as fast as a stiff law asks is then far
from the one commanded for a tenth of a second: the filter's model would turn the gap into
an angular acceleration that the gyro and the AHRS contradict, beyond the gate. With
``config.input_lag_s`` > 0 the filter predicts with the wrench delivered instead: the lag's
state is carried exactly from one input to the next (the command held in between), and the
wrench recorded for the coming period is the lag's mean over a period as long as the last
one (what the plant's thrusters deliver over it when the period repeats, as it does in the
loop). The lag is linear, so for thrusters of one time constant the lagged wrench is the
wrench of the lagged thrusts.

Force bias. The model the filter predicts with is the nominal one, in still water: a
buoyancy or weight the model has wrong, or a current's drag, is a force it lacks, and a
prediction without it carries the vehicle away from its sensors between their samples (and
through the output prediction's ``fusion_delay_s``), by an error the acceleration noise
treats as white when it is not. With ``config.force_bias_psd`` set the state takes three
more entries, b (N, NED): a constant force in NED the model lacks, acting on the vehicle as
R(eta)ᵀ b added to the force part of the body wrench (no moment: it acts at the body
origin), a random walk of PSD ``force_bias_psd`` ((N)²/s), its initial standard deviation
``force_bias_initial_sigma`` (N), starting at zero. NED, because what it stands for mostly is:
a buoyancy error is vertical whatever the attitude, a current's drag at survey speed points
along the current (its change with the vehicle's speed and heading is the random walk). A
current state through the model's current argument would carry the drag's dependence on the
speed, but only through the model's damping, itself as wrong as the rest of the model, and
it leaves out the weight and buoyancy error, the largest force of the three; a force is
linear in the model and stands for all of them. The bias is observable through the velocities the DVL measures (and the depth and position the
pressure sensor and the USBL do): every sensor still measures the first 12 states. The
:class:`Estimate` keeps the pose-velocity part (``horizon_x`` (12), ``P`` 12 × 12, the
marginal) and gives the bias apart (``force_bias_ned``); :attr:`NavigationFilter.x` and
:attr:`~NavigationFilter.P` are the whole state.

Time. Samples carry the time they were measured and arrive late, each sensor by its own
latency, so out of order across sensors. The filter runs on a *delayed horizon*
(``fusion_delay_s`` behind the newest time it was advanced to, as ArduPilot's EKF does):
samples wait in a queue and are fused in time order once the horizon passes them, with the
inputs recorded for that interval; a sample older than the horizon when it arrives, or not
newer than the last one of its sensor (a duplicate), is dropped and counted as ``late``.
The queue is an array of rows in fusion order (time, then arrival), so that the compiled
cycle (:mod:`autopilot.compiled_cycle`) fuses from it too, and samples may arrive as rows
of plain numbers (:meth:`NavigationFilter.push_rows`, the compiled twin of :meth:`push`).
No prediction ever runs with dt <= 0. The estimate handed to the control law is the horizon
state predicted forward to now through the recorded inputs (state and covariance; this
output prediction is not fed back).

Rejection. A sample is ``invalid`` (never fused) when it is NaN, infinite or out of its
physical range, a DVL without bottom lock, or a GPS fix while the vehicle is below
``gps_max_depth_m``; ``gated`` when its normalised innovation squared exceeds the chi-square
bound for ``gate_probability`` (a NaN NIS fails the comparison and is gated too). A sensor
silent for longer than its timeout (no valid sample *arriving*; the fusion delay does not
count as silence) is ``stale``. :meth:`health` sums this up for the loop.

Recovery. A gate with nothing else shuts a sensor out for good once the estimate has drifted
away from it (a model that is wrong, a start far off): every later sample disagrees by more
than the covariance allows, and the filter flies on its model while it says it is sure. So,
as ArduPilot's EKF3 does for height and position after its retry time, a sensor whose samples
have all been gated for longer than its ``gate_timeout_s`` (sample time since its last fused
sample, over at least ``gate_timeout_samples`` gated samples in a row: one outlier, or a
burst shorter than the timeout, never does it) has the states it measures *reset* to the
sample that times it out: those states set to the measurement (angles wrapped), their
cross-covariances zeroed, their own covariance set to the measurement's R (what EKF3's
``ResetHeight`` sets, the measurement noise). R and not R plus the innovation squared: after
the reset the state *is* the measurement, so its error is the measurement's; the old
innovation measured the state that the reset replaced. The sample is counted ``reset``
(neither fused nor gated), and the timeout starts again from it. Every measurement of this
filter selects states directly, so the reset is the same for each kind; a sensor's
``gate_timeout_s = 0`` leaves it out.
"""

from __future__ import annotations

import bisect
import enum
import math
from dataclasses import dataclass

import numpy as np
from scipy.special import gammaincinv

from autopilot.counters import Counters, not_reported
from autopilot.errors import AuvbridgeError
from autopilot.estimation import kernels
from autopilot.estimation.config import EstimatorConfig, SensorSpec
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
from autopilot.model.kinematics import ssa, ssa_array
from autopilot.model.vehicle import VehicleModel
from autopilot.model.integration import rk4_vehicle_step
from autopilot.linalg import all_finite

SAMPLE_KIND = {
    PressureSample: "pressure",
    AttitudeSample: "ahrs",
    GyroSample: "gyro",
    ImuSample: "imu",
    DvlSample: "dvl",
    UsblSample: "usbl",
    GpsSample: "gps",
}


#: the measurement values of a sample, by kind (pressure and imu apart)
_VALUES = {
    "ahrs": lambda s: s.rpy_rad,
    "gyro": lambda s: s.rates_body,
    "dvl": lambda s: s.velocity_body,
    "usbl": lambda s: s.position_ned,
    "gps": lambda s: s.north_east,
}


#: a sample may be stamped at most this far ahead of the newest time the filter has seen (s):
#: sensors run a little ahead of the loop's clock, not by more
MAX_FUTURE_S = 1.0
#: the actuators' lag state (``NavigationFilter._lag``): entries and size
LAG_T, LAG_PERIOD, LAG_COMMAND, LAG_DELIVERED = 0, 1, 2, 8
LAG_SIZE = 14

# columns of the queue's rows: measurement time, arrival order, sensor slot, measurement (3)
Q_T, Q_SEQ, Q_SLOT, Q_Z = 0, 1, 2, 3
QUEUE_COLUMNS = 6


class EstimatorError(AuvbridgeError, ValueError):
    """A call the filter cannot honour (time going backwards, a wrench that is not finite)."""


class Health(enum.IntEnum):
    """What the loop may do on this estimate: fly (OK), fly carefully (DEGRADED: an aiding
    sensor is stale or the horizontal position uncertain), or stop (UNHEALTHY: depth or
    attitude stale, or the state not finite)."""

    OK = 0
    DEGRADED = 1
    UNHEALTHY = 2


@dataclass
class SensorCounters(Counters):
    fused: int = 0
    gated: int = 0
    reset: int = 0  # gated past the gate timeout: the states it measures were reset to it
    invalid: int = 0
    late: int = 0
    future: int = 0
    unused: int = 0
    stale: bool = False
    last_t: float = not_reported(-math.inf)  # newest measurement time accepted into the queue
    nis: list[float] = not_reported(default_factory=list)  # NIS of every sample that reached the gate


@dataclass(frozen=True)
class Estimate:
    """The estimate at ``t`` (pose NED, velocity body, (6,) each) predicted from the filter's
    horizon; ``horizon_t``, ``horizon_x`` (12,) and ``P`` (12 × 12) are the filter's own pose
    and velocity at its horizon and their covariance, where it holds (NEES is taken there).
    ``force_bias_ned``: with the force-bias states, their value at the horizon (N, NED, (3,));
    None without."""

    t: float
    eta_ned: np.ndarray
    nu_body: np.ndarray
    horizon_t: float
    horizon_x: np.ndarray
    P: np.ndarray
    health: Health
    force_bias_ned: np.ndarray | None = None


def _model_ekf(packed: np.ndarray, n: int):
    """filterpy's EKF over ``n`` states with the state prediction done by the vehicle model
    (RK4). filterpy is imported here, by the backend that uses it: importing it loads
    scipy.stats and scipy.ndimage, most of a pilot process's start-up."""
    from filterpy.kalman import ExtendedKalmanFilter

    class ModelEKF(ExtendedKalmanFilter):
        def __init__(self):
            super().__init__(dim_x=n, dim_z=1)

        def predict_x(self, u=0):
            tau, dt = u
            self.x = _rk4(self.x, tau, dt, packed)

    return ModelEKF()


class _Moments:
    """The state and its covariance: all the compiled backend keeps of an EKF (its kernels
    compute the rest)."""

    __slots__ = ("x", "P")

    def __init__(self, n: int):
        self.x = np.zeros(n)
        self.P = np.eye(n)


def _chi2_quantile(probability: float, dof: int) -> float:
    """The chi-square distribution's ``probability`` quantile for ``dof`` degrees of freedom
    (scipy.stats.chi2.ppf computes it the same way: 2 P⁻¹(dof/2, probability))."""
    return float(2.0 * gammaincinv(0.5 * dof, probability))


_NO_CURRENT = np.zeros(3)


def _rk4(x: np.ndarray, tau: np.ndarray, dt: float, packed: np.ndarray) -> np.ndarray:
    # the filter does not know the current: it is part of the process noise (and, with the
    # force-bias states, of the bias)
    if x.shape[0] == kernels.N_PLAIN:
        return rk4_vehicle_step(x, tau, _NO_CURRENT, dt, packed)
    return kernels.model_step(x, tau, dt, packed)


class NavigationFilter:
    """EKF over x = [eta, nu] (or [eta, nu, b] with the force bias) for one vehicle model;
    see the module docstring. ``x0``: the initial pose and velocity (12; the bias starts at
    zero), or the whole initial state."""

    def __init__(self, model: VehicleModel, config: EstimatorConfig, *, t0: float = 0.0, x0: np.ndarray | None = None):
        self.model = model
        self.config = config
        self._packed = model.packed
        self._compiled = config.backend == "compiled"
        bias_psd = np.asarray(config.force_bias_psd, dtype=np.float64)
        n = kernels.N_BIASED if bias_psd.size else kernels.N_PLAIN
        self._n = n
        self._ekf = _Moments(n) if self._compiled else _model_ekf(self._packed, n)
        self._ekf.x = np.zeros(n)
        if x0 is not None:
            x0 = np.array(x0, dtype=np.float64)
            if x0.shape not in ((kernels.N_PLAIN,), (n,)):
                raise EstimatorError(f"the initial state must have {kernels.N_PLAIN} or {n} entries, got shape {x0.shape}")
            self._ekf.x[: x0.shape[0]] = x0
        sigma = np.asarray(config.initial_sigma, dtype=np.float64)
        if n == kernels.N_BIASED:
            sigma = np.concatenate((sigma, np.asarray(config.force_bias_initial_sigma, dtype=np.float64)))
        self._ekf.P = np.diag(sigma**2)
        self._t = float(t0)  # the horizon: time of x and P
        self._newest = float(t0)  # the newest time the filter was advanced to
        # the queue: samples accepted, waiting for the horizon, in fusion order (time, then
        # arrival); live rows [_q_head, _q_tail) of [t, seq, sensor slot, z (3)]
        self._q = np.zeros((64, QUEUE_COLUMNS))
        self._q_head, self._q_tail = 0, 0
        self._seq = 0
        # the wrenches applied, from the horizon on: times (s) and wrenches in [_in_lo, _in_hi)
        self._in_t = np.empty(256)
        self._in_tau = np.empty((256, 6))
        self._in_t[0], self._in_tau[0] = float(t0), 0.0
        self._in_lo, self._in_hi = 0, 1
        # the actuators' lag (config.input_lag_s), in one array (LAG_*) that the compiled
        # cycle writes too: the time of the last input, the length of the last input period
        # (s), the command held since then and the wrench delivered then
        self._lag_s = float(config.input_lag_s)
        self._lag = np.zeros(LAG_SIZE)
        self._lag[LAG_T] = float(t0)
        # the output prediction last made, carried forward while no fusion changes the past
        self._out_t: float | None = None
        self._out_x = np.zeros(n)
        self.counters: dict[str, SensorCounters] = {s.name: SensorCounters() for s in config.sensors}
        # per sensor slot (the order of config.sensors): its name, measurement size, newest
        # measurement time accepted, and when a valid sample last arrived
        self._names = tuple(s.name for s in config.sensors)
        self._slot = {name: i for i, name in enumerate(self._names)}
        self._z_size = tuple(len(s.indices) for s in config.sensors)
        self._last_t = np.full(len(self._names), -math.inf)
        self._last_seen = np.full(len(self._names), float(t0))
        # (slot, counters, timeout, required) per sensor: the staleness watch of every advance
        self._watch = [(i, self.counters[s.name], s.timeout_s, s.required) for i, s in enumerate(config.sensors)]
        #: the staleness flags as bits (slot i: bit i) as the counters hold them; -1 unknown
        self._stale_bits = -1
        self._counter_list = [self.counters[name] for name in self._names]
        self._kinds = np.array([kernels.KIND_CODES[s.kind] for s in config.sensors], dtype=np.int64)
        self._rows = np.zeros((16, kernels.ROW_COLUMNS))
        # the gate-timeout watch per slot (kernels.G_*): timeout, last fused time, gated run
        self._gate = np.zeros((len(self._names), kernels.GATE_COLUMNS))
        self._gate[:, kernels.G_TIMEOUT] = [s.gate_timeout_s for s in config.sensors]
        self._gate[:, kernels.G_PASS_T] = float(t0)
        self._gate_min_run = int(config.gate_timeout_samples)
        self._accel_psd = np.asarray(config.accel_psd, dtype=np.float64)
        # the process noise's PSDs from nu on (kernels.process_noise_simpson): nu's, then the bias's
        self._noise_psd = np.concatenate((self._accel_psd, bias_psd))
        self._gates = {s.name: _chi2_quantile(config.gate_probability, len(s.indices)) for s in config.sensors if s.indices}
        self._H = {s.name: _selection(s.indices, n) for s in config.sensors}
        self._index = {s.name: np.array(s.indices, dtype=np.intp) for s in config.sensors}
        self._angle_mask = {s.name: np.array(s.angles, dtype=np.bool_) for s in config.sensors}
        self._R = {s.name: np.diag(self._measurement_sigma(s) ** 2) for s in config.sensors}
        self.unknown_sensor_samples = 0
        # [max_step, accel_psd (6), bias psd (3, with the bias)] (kernels.noise_psd)
        self._settings = np.concatenate(([config.predict_step_s], self._accel_psd, bias_psd))
        self._sensor_constants = {
            s.name: kernels.pack_sensor(self._index[s.name], self._R[s.name], self._angle_mask[s.name], self._gates[s.name])
            for s in config.sensors
            if s.indices
        }

    # ----------------------------------------------------------------------------------
    # inputs

    @property
    def t(self) -> float:
        """Time of the filter's horizon state (s)."""
        return self._t

    @property
    def x(self) -> np.ndarray:
        return self._ekf.x.copy()

    @property
    def P(self) -> np.ndarray:
        return self._ekf.P.copy()

    def set_input(self, t: float, tau_body: np.ndarray) -> None:
        """The body wrench applied from time ``t`` on (the prediction's input)."""
        tau = np.asarray(tau_body, dtype=np.float64)
        if tau.shape != (6,) or not all_finite(tau):
            raise EstimatorError(f"the applied wrench must be 6 finite numbers, got {tau_body!r}")
        last = self._in_t[self._in_hi - 1]
        if t < last:
            raise EstimatorError(f"inputs must come in time order: {t} after {last}")
        if self._lag_s > 0.0:
            tau = self._delivered(t, tau)
        if self._out_t is not None and t < self._out_t:
            self._out_t = None  # the output prediction used the old input over [t, out_t]
        if t == last:
            self._in_tau[self._in_hi - 1] = tau
            return
        if self._in_hi == self._in_t.shape[0]:
            self._compact_inputs()
        self._in_t[self._in_hi] = t
        self._in_tau[self._in_hi] = tau
        self._in_hi += 1

    def _record_input(self, t: float, tau_body: np.ndarray) -> None:
        """:meth:`set_input` for the compiled cycle, whose wrench is six finite float64s (the
        wrench of commands within their limits) at the time of the cycle just made."""
        hi = self._in_hi
        last = self._in_t[hi - 1]
        if not t > last or (self._out_t is not None and t < self._out_t):
            self.set_input(t, tau_body)  # the rarer cases, and what it refuses
            return
        if self._lag_s > 0.0:
            tau_body = self._delivered(t, tau_body)
        if hi == self._in_t.shape[0]:
            self._compact_inputs()
            hi = self._in_hi
        self._in_t[hi] = t
        self._in_tau[hi] = tau_body
        self._in_hi = hi + 1

    def _delivered(self, t: float, command: np.ndarray) -> np.ndarray:
        """The wrench to hold from ``t`` (not before the last input's time) for the command
        ``command`` applied then, through the actuators' lag: the lag carried to ``t`` under
        the command held since the last input, then its mean over a period as long as the
        last (the lag's value at ``t`` before any period is known). A new array."""
        T = self._lag_s
        lag = self._lag
        held, delivered = lag[LAG_COMMAND:LAG_DELIVERED], lag[LAG_DELIVERED:]
        elapsed = float(t - lag[LAG_T])
        if elapsed > 0.0:
            delivered[:] = held + (delivered - held) * math.exp(-elapsed / T)
            lag[LAG_PERIOD] = elapsed
            lag[LAG_T] = t
        held[:] = command
        h = float(lag[LAG_PERIOD])
        if h <= 0.0:
            return delivered.copy()
        return command + (delivered - command) * ((1.0 - math.exp(-h / T)) * T / h)

    def _compact_inputs(self) -> None:
        lo, hi = self._in_lo, self._in_hi
        n = hi - lo
        cap = self._in_t.shape[0]
        if n > cap // 2:  # mostly live: grow
            cap *= 2
        t_new, tau_new = np.empty(cap), np.empty((cap, 6))
        t_new[:n], tau_new[:n] = self._in_t[lo:hi], self._in_tau[lo:hi]
        self._in_t, self._in_tau, self._in_lo, self._in_hi = t_new, tau_new, 0, n

    def push(self, sample: Sample, arrived_t: float | None = None) -> str:
        """Queue a sample for fusion; returns ``"queued"`` or why it was refused."""
        accepted = self._accept(sample, arrived_t)
        if isinstance(accepted, str):
            return accepted
        self._enqueue(sample.t, self._slot[sample.sensor], accepted)
        return "queued"

    def push_many(self, samples, arrived_t: float | None = None) -> None:
        """:meth:`push` for each of ``samples`` in order, through the compiled acceptance
        (:meth:`push_rows`) where a sample is well formed: the same outcomes and counts."""
        if arrived_t is not None and not math.isfinite(arrived_t):
            for sample in samples:
                self.push(sample, arrived_t)
            return
        rows = self._rows
        n = 0
        for sample in samples:
            if n == rows.shape[0] or not self._fill_row(rows[n], sample):
                self.push_rows(rows, n, arrived_t)
                n = 0
                if not self._fill_row(rows[0], sample):
                    self.push(sample, arrived_t)  # not of a form the rows carry: the readable push says why
                    continue
            n += 1
        self.push_rows(rows, n, arrived_t)

    def _fill_row(self, row: np.ndarray, sample: Sample) -> bool:
        """Write ``sample`` into a sample row (see :meth:`push_rows`); False where the row
        cannot carry it as it is (an unknown sensor, a time or a value that is not a float)."""
        kind = SAMPLE_KIND.get(type(sample))
        spec = self.config.by_name.get(getattr(sample, "sensor", None))
        t = sample.t
        if kind is None or spec is None or spec.kind != kind or not isinstance(t, (int, float)):
            return False
        slot = self._slot[spec.name]
        row[kernels.R_SLOT] = slot
        row[kernels.R_T] = t
        row[kernels.R_VALID] = 1.0
        if kind == "imu":
            return True
        if kind == "pressure":
            p = sample.pressure_pa
            if not isinstance(p, (int, float)):
                return False
            row[kernels.R_VALUES] = p
            return True
        values = _VALUES[kind](sample)
        if not (isinstance(values, np.ndarray) and values.dtype == np.float64 and values.shape == (self._z_size[slot],)):
            return False
        row[kernels.R_VALUES : kernels.R_VALUES + values.shape[0]] = values
        if kind == "dvl":
            valid = sample.valid
            if not isinstance(valid, (bool, np.bool_)):
                return False
            row[kernels.R_VALID] = 1.0 if valid else 0.0
        return True

    def push_rows(self, rows: np.ndarray, n: int, arrived_t: float | None = None) -> None:
        """:meth:`push` for ``n`` samples given as rows of plain numbers, in order (what a
        compiled decoder of the sensor frames can fill directly): ``rows`` (>= n, 7) of
        [sensor slot (index into ``config.sensors``), measurement time (s), values (3), valid,
        outcome]. Values are Pa for pressure, [roll, pitch, yaw] rad, body rates rad/s, DVL
        body velocity m/s (valid: bottom lock, 1 or 0), USBL NED position m, GPS [north,
        east] m (the rest 0). Each row's outcome (``kernels.OUTCOMES``) is written into it."""
        if not (isinstance(rows, np.ndarray) and rows.dtype == np.float64 and rows.ndim == 2 and rows.shape[1] == kernels.ROW_COLUMNS):
            raise TypeError(f"sample rows must be a float64 array of {kernels.ROW_COLUMNS} columns, got {getattr(rows, 'shape', type(rows))}")
        if not 0 <= n <= rows.shape[0]:
            raise ValueError(f"{n} rows asked of an array of {rows.shape[0]}")
        if n == 0:
            return
        if self._q_tail + n > self._q.shape[0]:
            self._compact_queue(n)
        self._q_tail, self._seq = kernels.accept_rows(
            rows, n, self._kinds, self._q, self._q_head, self._q_tail, self._seq, self._last_t, self._last_seen,
            self._t, self._newest, math.nan if arrived_t is None else float(arrived_t), self.config.surface_pressure_pa,
            self.config.water_density_kg_m3 * GRAVITY, MAX_FUTURE_S,
        )
        counters, last_t = self._counter_list, self._last_t
        for k in range(n):
            outcome = rows[k, kernels.R_OUTCOME]
            if outcome == kernels.QUEUED or outcome == kernels.UNUSED:
                slot = int(rows[k, kernels.R_SLOT])
                c = counters[slot]
                c.last_t = float(last_t[slot])
                if outcome == kernels.UNUSED:
                    c.unused += 1
            elif outcome == kernels.UNKNOWN:
                self.unknown_sensor_samples += 1
            else:
                c = counters[int(rows[k, kernels.R_SLOT])]
                if outcome == kernels.INVALID:
                    c.invalid += 1
                elif outcome == kernels.LATE:
                    c.late += 1
                else:
                    c.future += 1

    def _enqueue(self, t: float, slot: int, z: np.ndarray) -> None:
        """Put a measurement in the queue after every queued one not later than it."""
        if self._q_tail == self._q.shape[0]:
            self._compact_queue(1)
        q, head, tail = self._q, self._q_head, self._q_tail
        pos = tail
        while pos > head and q[pos - 1, Q_T] > t:
            pos -= 1
        q[pos + 1 : tail + 1] = q[pos:tail]
        q[pos] = 0.0
        q[pos, Q_T], q[pos, Q_SEQ], q[pos, Q_SLOT] = t, self._seq, slot
        q[pos, Q_Z : Q_Z + len(z)] = z
        self._q_tail = tail + 1
        self._seq += 1

    def _compact_queue(self, room: int) -> None:
        """Move the live rows to the front, and grow the queue until ``room`` more fit."""
        head, tail = self._q_head, self._q_tail
        n = tail - head
        cap = self._q.shape[0]
        while n + room > cap // 2:
            cap *= 2
        q = np.zeros((cap, QUEUE_COLUMNS))
        q[:n] = self._q[head:tail]
        self._q, self._q_head, self._q_tail = q, 0, n

    @property
    def queued(self) -> int:
        """How many accepted samples wait for the horizon."""
        return self._q_tail - self._q_head

    def _accept(self, sample: Sample, arrived_t: float | None = None, *, live: bool = True) -> np.ndarray | str:
        """The sample's measurement vector, or why it is refused (counted)."""
        kind = SAMPLE_KIND.get(type(sample))
        spec = self.config.by_name.get(getattr(sample, "sensor", None))
        if kind is None or spec is None or spec.kind != kind:
            self.unknown_sensor_samples += 1
            return "unknown sensor"
        counters = self.counters[spec.name]
        slot = self._slot[spec.name]
        t = sample.t
        if not (isinstance(t, (int, float)) and math.isfinite(t)):
            counters.invalid += 1
            return "invalid"
        if t < self._t or t <= self._last_t[slot]:
            counters.late += 1
            return "late"
        if live and t > max(self._newest, self._t) + MAX_FUTURE_S:
            counters.future += 1  # stamped ahead of the filter's clock: a bad clock, or a forgery
            return "future"
        if kind == "imu":
            counters.unused += 1
            counters.last_t = self._last_t[slot] = t
            self._last_seen[slot] = max(self._last_seen[slot], t, self._newest if arrived_t is None else arrived_t)
            return "unused"
        z = self._measurement(sample, spec)
        if z is None:
            counters.invalid += 1
            return "invalid"
        counters.last_t = self._last_t[slot] = t
        # a sensor is alive when its samples arrive (``arrived_t``, else the newest time the
        # filter was advanced to), not when the horizon reaches them
        self._last_seen[slot] = max(self._last_seen[slot], t, self._newest if arrived_t is None else arrived_t)
        return z

    def process(self, sample: Sample) -> str:
        """Predict to the sample's time and fuse it now, without the fusion delay (replay of a
        time-ordered log, benchmarks). Returns what :meth:`push` refuses with, or "fused" /
        "gated" / "reset"."""
        z = self._accept(sample, live=False)  # a time-ordered log: its clock is the samples'
        if isinstance(z, str):
            return z
        counters = self.counters[sample.sensor]
        before = counters.fused, counters.reset
        self._predict_and_fuse(sample.t, sample.sensor, z)
        self._newest = max(self._newest, sample.t)
        if counters.fused > before[0]:
            return "fused"
        return "reset" if counters.reset > before[1] else "gated"

    # ----------------------------------------------------------------------------------
    # time

    def advance(self, t_now: float) -> Estimate:
        """Fuse what the horizon (t_now - fusion delay) has passed; the estimate at ``t_now``."""
        if not math.isfinite(t_now) or t_now < self._newest:
            raise EstimatorError(f"time must not go backwards: advance({t_now}) after {self._newest}")
        self._newest = t_now
        horizon = max(self._t, t_now - self.config.fusion_delay_s)
        q = self._q
        while self._q_head < self._q_tail and q[self._q_head, Q_T] <= horizon:
            row = q[self._q_head]
            self._q_head += 1
            slot = int(row[Q_SLOT])
            self._predict_and_fuse(float(row[Q_T]), self._names[slot], row[Q_Z : Q_Z + self._z_size[slot]].copy())
        if self._q_head == self._q_tail:
            self._q_head = self._q_tail = 0
        self._predict_to(horizon)
        self._prune_inputs()
        last_seen = self._last_seen
        for slot, counters, timeout_s, _ in self._watch:
            counters.stale = bool(t_now - last_seen[slot] > timeout_s)
        self._stale_bits = -1
        x = self._output_prediction(t_now)
        return self._estimate(t_now, x, self.health(x, self._ekf.P))

    def _estimate(self, t_now: float, x_out: np.ndarray, health: Health) -> Estimate:
        """The :class:`Estimate` at ``t_now`` of the output prediction ``x_out`` and the horizon's
        state (pose and velocity; the bias apart)."""
        x, P = self._ekf.x, self._ekf.P
        if self._n == kernels.N_PLAIN:
            return Estimate(t_now, x_out[0:6], x_out[6:12], self._t, x.copy(), P.copy(), health)
        return Estimate(t_now, x_out[0:6], x_out[6:12], self._t, x[0:12].copy(), P[0:12, 0:12].copy(), health, x[12:15].copy())

    def _segments(self, t0: float, t1: float) -> list[tuple[float, float, np.ndarray]]:
        """(start, end, tau) pieces of [t0, t1] with the recorded inputs."""
        times = self._in_t
        lo, hi = self._in_lo, self._in_hi
        # the input in force at t0 is the last one that starts at or before it
        i = max(lo, bisect.bisect_right(times, t0, lo, hi) - 1)
        out = []
        while i < hi:
            t_i = times[i]
            if t_i >= t1:
                break
            t_next = times[i + 1] if i + 1 < hi else math.inf
            start, end = max(t0, t_i), min(t1, t_next)
            if end > start:
                out.append((start, end, self._in_tau[i]))
            i += 1
        return out

    def _predict_to(self, t: float) -> None:
        if t <= self._t:
            return
        ekf = self._ekf
        step = self.config.predict_step_s
        for start, end, tau in self._segments(self._t, t):
            now = start
            while end - now > 1e-12:
                dt = min(step, end - now)
                if self._compiled:
                    ekf.x, ekf.P = kernels.predict(ekf.x, ekf.P, tau, dt, self._noise_psd, self._packed)
                else:
                    ekf.F, F_half = kernels.transition_and_half(ekf.x, tau, dt, self._packed)
                    ekf.Q = kernels.process_noise_simpson(ekf.F, F_half, self._noise_psd, dt)
                    ekf.predict(u=(tau, dt))
                    ekf.P = 0.5 * (ekf.P + ekf.P.T)
                now += dt
        self._t = t

    def _output_prediction(self, t: float) -> np.ndarray:
        """The state at ``t`` predicted from the horizon. While no fusion has changed the
        horizon's past, the last prediction carried forward is the same prediction (the
        horizon moved along the same RK4 steps), at a fraction of the cost."""
        if self._out_t is not None and self._out_t <= t:
            start, x = self._out_t, self._out_x
        else:
            start, x = self._t, self._ekf.x
        out = kernels.predict_over_inputs(
            x, self._in_t, self._in_tau, self._in_lo, self._in_hi, start, t, self.config.predict_step_s, self._packed
        )
        self._out_t, self._out_x = t, out
        return out.copy()

    def _prune_inputs(self) -> None:
        lo, hi = self._in_lo, self._in_hi
        while lo + 1 < hi and self._in_t[lo + 1] <= self._t:
            lo += 1
        self._in_lo = lo

    # ----------------------------------------------------------------------------------
    # measurements

    def _measurement_sigma(self, spec: SensorSpec) -> np.ndarray:
        if spec.kind == "pressure":  # the sample is Pa, the measurement is depth (m)
            return spec.sigma / (self.config.water_density_kg_m3 * GRAVITY)
        return spec.sigma

    def depth_from_pressure(self, pressure_pa: float) -> float:
        """Hydrostatic depth (m): (p - p_surface) / (rho g)."""
        return (pressure_pa - self.config.surface_pressure_pa) / (self.config.water_density_kg_m3 * GRAVITY)

    def _measurement(self, sample: Sample, spec: SensorSpec) -> np.ndarray | None:
        """The measurement vector of a sample, or None if it is not fit to fuse."""
        kind = spec.kind
        if kind == "pressure":
            p = float(sample.pressure_pa)
            if not (0.0 < p < 1.2e8):  # vacuum to beyond the deepest ocean; NaN fails too
                return None
            return np.array([self.depth_from_pressure(p)])
        if kind == "ahrs":
            z = np.asarray(sample.rpy_rad, dtype=np.float64)
            if z.shape != (3,) or not (abs(z[0]) <= math.pi and abs(z[1]) <= math.pi / 2 and abs(z[2]) <= 4 * math.pi):
                return None
            return z  # the update wraps the angle residuals
        if kind == "gyro":
            z = np.asarray(sample.rates_body, dtype=np.float64)
            return z if z.shape == (3,) and _all_within(z, 35.0) else None
        if kind == "dvl":
            z = np.asarray(sample.velocity_body, dtype=np.float64)
            return z if bool(sample.valid) and z.shape == (3,) and _all_within(z, 20.0) else None
        if kind == "usbl":
            z = np.asarray(sample.position_ned, dtype=np.float64)
            return z if z.shape == (3,) and _all_within(z, 1e6) and -10.0 <= z[2] <= 11000.0 else None
        if kind == "gps":
            z = np.asarray(sample.north_east, dtype=np.float64)
            return z if z.shape == (2,) and _all_within(z, 1e7) else None
        return None

    def _predict_and_fuse(self, t_s: float, name: str, z: np.ndarray) -> None:
        spec = self.config.by_name[name]
        self._out_t = None  # the horizon's past changes: predict the output afresh
        if self._compiled and spec.kind != "gps" and t_s > self._t:
            segments = self._segments(self._t, t_s)
            if len(segments) == 1:  # one held wrench: predict and update in one compiled call
                ekf = self._ekf
                counters = self.counters[spec.name]
                ekf.x, ekf.P, nis, accepted = kernels.predict_and_update_packed(
                    ekf.x, ekf.P, self._t, t_s, segments[0][2], self._settings, self._packed, self._sensor_constants[spec.name], z
                )
                self._t = t_s
                counters.nis.append(nis)
                if accepted:
                    counters.fused += 1
                    self._gate_passed(self._slot[spec.name], t_s)
                else:
                    self._gated(spec, counters, t_s, z)
                return
        self._predict_to(t_s)
        self._fuse(name, z, t_s)

    def _gate_passed(self, slot: int, t_s: float) -> None:
        """The gate-timeout watch after a fused sample."""
        kernels.gate_timed_out(self._gate, slot, t_s, True, self._gate_min_run)

    def _gated(self, spec: SensorSpec, counters: SensorCounters, t_s: float, z: np.ndarray) -> None:
        """A sample the gate rejected: counted gated, or, when it times the sensor's gate out
        (:func:`kernels.gate_timed_out`, the watch the compiled cycle keeps too), the states
        it measures reset to it and counted reset."""
        if not kernels.gate_timed_out(self._gate, self._slot[spec.name], t_s, False, self._gate_min_run):
            counters.gated += 1
            return
        ekf = self._ekf
        if self._compiled:
            ekf.x, ekf.P = kernels.reset_packed(ekf.x, ekf.P, self._sensor_constants[spec.name], z)
        else:
            ekf.x, ekf.P = _reset_to_measurement(ekf.x, ekf.P, z, self._index[spec.name], self._R[spec.name], spec.angles)
        counters.reset += 1

    def _fuse(self, name: str, z: np.ndarray, t_s: float) -> None:
        spec = self.config.by_name[name]
        counters = self.counters[spec.name]
        ekf = self._ekf
        if spec.kind == "gps" and not (ekf.x[2] <= self.config.gps_max_depth_m):
            counters.invalid += 1  # no GPS fix below the surface
            return
        idx = self._index[spec.name]
        H, R = self._H[spec.name], self._R[spec.name]
        if self._compiled:
            ekf.x, ekf.P, nis, accepted = kernels.gated_update(
                ekf.x, ekf.P, z, idx, R, self._angle_mask[spec.name], self._gates[spec.name]
            )
            counters.nis.append(nis)
            if not accepted:
                self._gated(spec, counters, t_s, z)
                return
            counters.fused += 1
            self._gate_passed(self._slot[spec.name], t_s)
            return
        y = z - ekf.x[idx]
        for k, angle in enumerate(spec.angles):
            if angle:
                y[k] = ssa(y[k])
        S = ekf.P[idx[:, None], idx] + R
        try:
            nis = float(y @ np.linalg.solve(S, y))
        except np.linalg.LinAlgError:
            nis = math.nan
        counters.nis.append(nis)
        if not (nis <= self._gates[spec.name]):  # NaN fails this comparison and is gated
            self._gated(spec, counters, t_s, z)
            return
        angles = spec.angles
        ekf.update(z, HJacobian=lambda x, H=H: H, Hx=lambda x, H=H: H @ x, R=R, residual=_residual(angles))
        ekf.P = 0.5 * (ekf.P + ekf.P.T)
        self._wrap_angles()
        counters.fused += 1
        self._gate_passed(self._slot[spec.name], t_s)

    def _wrap_angles(self) -> None:
        x = self._ekf.x
        for i in (3, 5):  # keep roll and heading in (-pi, pi]
            if not -math.pi < x[i] <= math.pi:
                x[i] = ssa(x[i])

    # ----------------------------------------------------------------------------------
    # health

    def health(self, x: np.ndarray | None = None, P: np.ndarray | None = None) -> Health:
        x = self._ekf.x if x is None else x
        P = self._ekf.P if P is None else P
        if not (all_finite(x) and all_finite(P)):
            return Health.UNHEALTHY
        degraded = False
        for _, counters, _, required in self._watch:
            if counters.stale:
                if required:
                    return Health.UNHEALTHY
                degraded = True
        if degraded or max(P[0, 0], P[1, 1]) > self.config.position_sigma_degraded_m**2:
            return Health.DEGRADED
        return Health.OK

    def report(self) -> dict[str, dict[str, object]]:
        """Counters per sensor (fused, gated, reset, invalid, late, future, unused, stale)."""
        return {name: c.as_dict() for name, c in self.counters.items()}


def _all_within(z: np.ndarray, bound: float) -> bool:
    """Every entry finite and within ±bound (scalar compares: cheaper than numpy on 2-3 entries;
    a NaN fails the comparison)."""
    return all(-bound <= v <= bound for v in z.tolist())


def _reset_to_measurement(x: np.ndarray, P: np.ndarray, z: np.ndarray, idx: np.ndarray, R: np.ndarray, angles: tuple[bool, ...]):
    """The reset of :func:`kernels.reset_to_measurement` in numpy (the filterpy backend's):
    the measured states set to ``z`` (angles wrapped into (-pi, pi]), their rows and columns
    of P zeroed, their block set to R. Returns new (x, P)."""
    x = x.copy()
    x[idx] = [_wrap(v) if angle else v for v, angle in zip(z.tolist(), angles)]
    P = P.copy()
    P[idx, :] = 0.0
    P[:, idx] = 0.0
    P[np.ix_(idx, idx)] = R
    return x, P


def _wrap(v: float) -> float:
    """v wrapped into (-pi, pi] (the compiled update's arithmetic)."""
    w = (v + math.pi) % (2.0 * math.pi)
    return (2.0 * math.pi if w == 0.0 else w) - math.pi


def _selection(indices: tuple[int, ...], n: int) -> np.ndarray:
    H = np.zeros((len(indices), n))
    for row, col in enumerate(indices):
        H[row, col] = 1.0
    return H


def _residual(angles: tuple[bool, ...]):
    if not any(angles):
        return np.subtract
    mask = np.array(angles)

    def residual(z, hx):
        y = np.subtract(z, hx)
        y[mask] = ssa_array(y[mask])
        return y

    return residual

