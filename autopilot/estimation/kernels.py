"""Compiled pieces of the navigation filter's prediction (numba).

The state is x = [eta, nu] (12) or, with the force-bias states, x = [eta, nu, b] (15): b a
constant force in NED (N) the model lacks, acting on the vehicle as R(eta)ᵀ b added to the
force part of the body wrench. Every kernel here takes either; on 12 states each computes
what it computed before the bias existed, operation for operation.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from autopilot.model.dynamics import SCRATCH_SIZE, state_derivative, state_derivative_into, state_derivative_trig
from autopilot.model.integration import rk4_vehicle_step
from autopilot.model.kinematics import Rzyx


#: states of the filter without / with the force bias
N_PLAIN, N_BIASED = 12, 15


@njit(cache=True)
def biased_wrench(x, tau):
    """The body wrench (6) the vehicle feels under the applied ``tau`` (6) and the NED force
    bias b = x[12:15] (N): tau + [R_zyx(eta)ᵀ b, 0, 0, 0]."""
    R = Rzyx(x[3], x[4], x[5])
    bn, be, bd = x[12], x[13], x[14]
    out = tau.copy()
    out[0] += R[0, 0] * bn + R[1, 0] * be + R[2, 0] * bd
    out[1] += R[0, 1] * bn + R[1, 1] * be + R[2, 1] * bd
    out[2] += R[0, 2] * bn + R[1, 2] * be + R[2, 2] * bd
    return out


@njit(cache=True)
def filter_derivative(x, tau, p):
    """x_dot of the filter's model (12 or 15 entries, as x): the vehicle ODE without current,
    under ``tau`` plus, with the bias states, the bias's body wrench; the bias is constant
    (its random walk is process noise)."""
    zero_current = np.zeros(3)
    if x.shape[0] == N_PLAIN:
        return state_derivative(x, tau, zero_current, p)
    out = np.zeros(x.shape[0])
    out[0:12] = state_derivative(x[0:12].copy(), biased_wrench(x, tau), zero_current, p)
    return out


@njit(cache=True)
def _vehicle_derivative_into(x, tau, p, out, scratch, wrench, zero_current):
    """The vehicle's 12 entries of :func:`filter_derivative` written into ``out[0:12]``
    (only those), allocation-free, the same arithmetic: ``scratch`` (SCRATCH_SIZE) and
    ``wrench`` (6) are work space, ``zero_current`` (3) zeros."""
    if x.shape[0] == N_PLAIN:
        state_derivative_into(x, tau, zero_current, p, out, scratch)
        return
    # biased_wrench, entry by entry: R_zyx as Rzyx computes it, the sums in its order
    cphi, sphi = math.cos(x[3]), math.sin(x[3])
    cth, sth = math.cos(x[4]), math.sin(x[4])
    cpsi, spsi = math.cos(x[5]), math.sin(x[5])
    r00, r01, r02 = cpsi * cth, -spsi * cphi + cpsi * sth * sphi, spsi * sphi + cpsi * cphi * sth
    r10, r11, r12 = spsi * cth, cpsi * cphi + sphi * sth * spsi, -cpsi * sphi + sth * spsi * cphi
    r20, r21, r22 = -sth, cth * sphi, cth * cphi
    bn, be, bd = x[12], x[13], x[14]
    for i in range(6):
        wrench[i] = tau[i]
    wrench[0] += r00 * bn + r10 * be + r20 * bd
    wrench[1] += r01 * bn + r11 * be + r21 * bd
    wrench[2] += r02 * bn + r12 * be + r22 * bd
    # reads x[0:12], writes out[0:12]; the same six trigonometric values, computed once
    state_derivative_trig(x, wrench, zero_current, p, out, scratch, cphi, sphi, cth, sth, cpsi, spsi)


@njit(cache=True)
def filter_derivative_into(x, tau, p, out, scratch, wrench, zero_current):
    """:func:`filter_derivative` written into ``out`` (as long as x), allocation-free, the
    same arithmetic (:func:`_vehicle_derivative_into`; the bias's derivative is zero). For
    the loops that evaluate it dozens of times a period."""
    _vehicle_derivative_into(x, tau, p, out, scratch, wrench, zero_current)
    for i in range(12, x.shape[0]):
        out[i] = 0.0


@njit(cache=True)
def model_step_into(x, tau, dt, p, out, k, xt, scratch, wrench, zero_current):
    """:func:`model_step` written into ``out`` (as x), allocation-free, the same arithmetic;
    ``k`` (4, 12), ``xt`` (n), ``scratch``, ``wrench`` and ``zero_current`` are work space
    (:func:`_vehicle_derivative_into`). ``out`` must not be ``x``."""
    n = x.shape[0]
    for i in range(n):
        xt[i] = x[i]
    _vehicle_derivative_into(xt, tau, p, k[0], scratch, wrench, zero_current)
    for i in range(12):
        xt[i] = x[i] + 0.5 * dt * k[0, i]
    _vehicle_derivative_into(xt, tau, p, k[1], scratch, wrench, zero_current)
    for i in range(12):
        xt[i] = x[i] + 0.5 * dt * k[1, i]
    _vehicle_derivative_into(xt, tau, p, k[2], scratch, wrench, zero_current)
    for i in range(12):
        xt[i] = x[i] + dt * k[2, i]
    _vehicle_derivative_into(xt, tau, p, k[3], scratch, wrench, zero_current)
    for i in range(n):
        out[i] = x[i]
    for i in range(12):
        out[i] = x[i] + (dt / 6.0) * (k[0, i] + 2.0 * k[1, i] + 2.0 * k[2, i] + k[3, i])


@njit(cache=True)
def model_step(x, tau, dt, p):
    """x(t + dt) under the held wrench ``tau``: the plant's RK4 step (no current) on 12 states;
    on 15, the same RK4 on :func:`filter_derivative`, the bias carried unchanged."""
    if x.shape[0] == N_PLAIN:
        return rk4_vehicle_step(x, tau, np.zeros(3), dt, p)
    zero_current = np.zeros(3)
    k = np.empty((4, 12))
    xt = x.copy()
    scratch = np.empty(SCRATCH_SIZE)
    state_derivative_into(xt, biased_wrench(xt, tau), zero_current, p, k[0], scratch)
    for i in range(12):
        xt[i] = x[i] + 0.5 * dt * k[0, i]
    state_derivative_into(xt, biased_wrench(xt, tau), zero_current, p, k[1], scratch)
    for i in range(12):
        xt[i] = x[i] + 0.5 * dt * k[1, i]
    state_derivative_into(xt, biased_wrench(xt, tau), zero_current, p, k[2], scratch)
    for i in range(12):
        xt[i] = x[i] + dt * k[2, i]
    state_derivative_into(xt, biased_wrench(xt, tau), zero_current, p, k[3], scratch)
    out = x.copy()
    for i in range(12):
        out[i] = x[i] + (dt / 6.0) * (k[0, i] + 2.0 * k[1, i] + 2.0 * k[2, i] + k[3, i])
    return out


@njit(cache=True)
def linearise(x, tau, p):
    """A = ∂f/∂x (n × n, n = 12 or 15 as x) of the filter's model x' = f(x, tau)
    (:func:`filter_derivative`) at x, by forward differences.

    The filter's Jacobian only (the control law's J_dot is analytic). Steps of ~1.5e-8 of
    each state's scale keep the error near 1e-8 relative, far below what the filter's
    linearisation itself neglects. The bias's columns are M⁻¹ [R_zyxᵀ; 0] in the nu rows
    (the model is linear in b); its rows are zero.
    """
    n = x.shape[0]
    A = np.zeros((n, n))  # columns 0-2 stay zero: nothing in the model depends on position
    scratch, wrench, zero_current = np.empty(SCRATCH_SIZE), np.empty(6), np.zeros(3)
    f0 = np.empty(n)
    fp = np.empty(n)
    filter_derivative_into(x, tau, p, f0, scratch, wrench, zero_current)
    xp = x.copy()
    for j in range(3, n):
        h = 1.5e-8 * max(1.0, abs(x[j]))
        xp[j] = x[j] + h
        filter_derivative_into(xp, tau, p, fp, scratch, wrench, zero_current)
        xp[j] = x[j]
        for i in range(n):
            A[i, j] = (fp[i] - f0[i]) / h
    return A


@njit(cache=True)
def transition_and_half(x, tau, dt, p):
    """(F over dt, F over dt/2), each exp(A t) to second order: I + A t + (A t)² / 2."""
    n = x.shape[0]
    Ad = linearise(x, tau, p) * dt
    Ad2 = Ad @ Ad
    F = np.eye(n) + Ad + 0.5 * Ad2
    F_half = np.eye(n) + 0.5 * Ad + 0.125 * Ad2
    return F, F_half


@njit(cache=True)
def process_noise_simpson(F, F_half, noise_psd, dt):
    """Q = ∫₀^dt Φ(s) G q Gᵀ Φ(s)ᵀ ds by Simpson's rule, for white noise on every state from
    nu on (G = [0; I], q = diag(noise_psd), n - 6 entries: the acceleration PSDs on nu, then,
    with the bias states, the bias's random-walk PSDs, N²/s): dt/6 (G q Gᵀ + 4 Φ(dt/2) G q Gᵀ
    Φ(dt/2)ᵀ + F G q Gᵀ Fᵀ).

    Unlike q dt, it keeps the damping inside the step (a fast vehicle's velocity noise does not
    pile up as a random walk) and gives the pose block its dt³/3 exactly.
    """
    # G q Gᵀ has only the block from nu on: Φ G q Gᵀ Φᵀ = Φ[:, 6:] q Φ[:, 6:]ᵀ, summed without the zeros
    n = F.shape[0]
    m = noise_psd.shape[0]
    Q = np.zeros((n, n))
    w = dt / 6.0
    for i in range(n):
        for j in range(i, n):
            acc = 0.0
            for k in range(m):
                acc += noise_psd[k] * (4.0 * F_half[i, 6 + k] * F_half[j, 6 + k] + F[i, 6 + k] * F[j, 6 + k])
            Q[i, j] = acc * w
            Q[j, i] = Q[i, j]
    for k in range(m):
        Q[6 + k, 6 + k] += noise_psd[k] * w
    return Q


@njit(cache=True)
def noise_psd(settings, n):
    """The process noise's PSDs (n - 6) for a state of n entries from a settings array
    [max_step, accel_psd (6), ..., bias psd (3, last, when n = 15)]."""
    psd = np.empty(n - 6)
    for k in range(6):
        psd[k] = settings[1 + k]
    start = settings.shape[0] - (n - 12)
    for k in range(n - 12):
        psd[6 + k] = settings[start + k]
    return psd


@njit(cache=True)
def predict_over_inputs(x, in_t, in_tau, lo, hi, t0, t1, max_step, p):
    """x carried from t0 to t1 under the recorded inputs (in_t[i], in_tau[i]) for i in
    [lo, hi), each held until the next, in RK4 steps of at most ``max_step`` that end at
    every input change (the steps the horizon's prediction takes too)."""
    n = x.shape[0]
    out = x.copy()
    other = np.empty(n)  # the steps ping-pong between the two (model_step_into's out is not its x)
    k, xt, scratch, wrench, zero_current = np.empty((4, 12)), np.empty(n), np.empty(SCRATCH_SIZE), np.empty(6), np.zeros(3)
    i = lo
    while i + 1 < hi and in_t[i + 1] <= t0:
        i += 1
    now = t0
    while i < hi and t1 - now > 1e-12:
        end = t1
        if i + 1 < hi and in_t[i + 1] < t1:
            end = in_t[i + 1]
        while end - now > 1e-12:
            dt = min(max_step, end - now)
            model_step_into(out, in_tau[i], dt, p, other, k, xt, scratch, wrench, zero_current)
            out, other = other, out
            now += dt
        now = end
        i += 1
    return out


@njit(cache=True)
def predict(x, P, tau, dt, psd, p):
    """One EKF prediction over dt: (RK4 of the model, F P Fᵀ + Q), P kept symmetric; ``psd``
    as :func:`process_noise_simpson` takes it."""
    F, F_half = transition_and_half(x, tau, dt, p)
    Q = process_noise_simpson(F, F_half, psd, dt)
    x_next = model_step(x, tau, dt, p)
    P_next = F @ P @ F.T + Q
    return x_next, 0.5 * (P_next + P_next.T)


@njit(cache=True)
def _inverse_small(S):
    """S⁻¹ for the 1-3 dimensional innovation covariance, by Gauss-Jordan with partial
    pivoting (LAPACK's call costs more than the arithmetic at this size)."""
    m = S.shape[0]
    A = S.copy()
    inv = np.eye(m)
    for col in range(m):
        piv = col
        for r in range(col + 1, m):
            if abs(A[r, col]) > abs(A[piv, col]):
                piv = r
        if piv != col:
            for j in range(m):
                A[col, j], A[piv, j] = A[piv, j], A[col, j]
                inv[col, j], inv[piv, j] = inv[piv, j], inv[col, j]
        d = A[col, col]
        for j in range(m):
            A[col, j] /= d
            inv[col, j] /= d
        for r in range(m):
            if r != col:
                factor = A[r, col]
                for j in range(m):
                    A[r, j] -= factor * A[col, j]
                    inv[r, j] -= factor * inv[col, j]
    return inv


@njit(cache=True)
def gated_update(x, P, z, idx, R, angles, gate):
    """EKF update with a selection H (rows ``idx``) in the Joseph form, if the normalised
    innovation squared passes ``gate`` (a NaN NIS does not). Angle residuals are wrapped.

    The same equations as filterpy's ``ExtendedKalmanFilter.update`` (K = P Hᵀ S⁻¹,
    P = (I - K H) P (I - K H)ᵀ + K R Kᵀ), compiled: the tests hold the two to round-off.
    Roll and heading are kept in (-pi, pi]. Returns (x, P, nis, accepted).
    """
    m = idx.shape[0]
    n = x.shape[0]
    y = np.empty(m)
    for a in range(m):
        v = z[a] - x[idx[a]]
        if angles[a]:
            v = (v + np.pi) % (2.0 * np.pi)
            if v == 0.0:
                v = 2.0 * np.pi
            v -= np.pi
        y[a] = v
    S = np.empty((m, m))
    PHt = np.empty((n, m))
    for i in range(n):
        for a in range(m):
            PHt[i, a] = P[i, idx[a]]
    for a in range(m):
        for b in range(m):
            S[a, b] = PHt[idx[a], b] + R[a, b]
    Si = _inverse_small(S)
    nis = 0.0
    for a in range(m):
        for b in range(m):
            nis += y[a] * Si[a, b] * y[b]
    if not (nis <= gate):
        return x, P, nis, False
    K = PHt @ Si
    x_new = x + K @ y
    IKH = np.eye(n)
    for i in range(n):
        for a in range(m):
            IKH[i, idx[a]] -= K[i, a]
    P_new = IKH @ P @ IKH.T + K @ R @ K.T
    for i in (3, 5):  # keep roll and heading in (-pi, pi]
        if not (-np.pi < x_new[i] <= np.pi):
            v = (x_new[i] + np.pi) % (2.0 * np.pi)
            x_new[i] = (2.0 * np.pi if v == 0.0 else v) - np.pi
    return x_new, 0.5 * (P_new + P_new.T), nis, True


@njit(cache=True)
def predict_and_update(x, P, t0, t1, tau, max_step, psd, p, z, idx, R, angles, gate):
    """Predict from t0 to t1 under one held wrench (steps of at most ``max_step``), then the
    gated update: the common case of one sample, in one call. Returns (x, P, nis, accepted)."""
    now = t0
    while t1 - now > 1e-12:
        dt = min(max_step, t1 - now)
        x, P = predict(x, P, tau, dt, psd, p)
        now += dt
    return gated_update(x, P, z, idx, R, angles, gate)


def pack_sensor(idx: np.ndarray, R: np.ndarray, angles: np.ndarray, gate: float) -> np.ndarray:
    """One sensor's update constants in one float array for :func:`predict_and_update_packed`:
    [gate, m, idx (m), angle flags (m), R (m × m, row-major)]."""
    m = len(idx)
    return np.concatenate(([gate, float(m)], np.asarray(idx, dtype=np.float64), np.asarray(angles, dtype=np.float64), np.asarray(R, dtype=np.float64).ravel()))


@njit(cache=True)
def unpack_sensor(sensor):
    """One sensor's constants from :func:`pack_sensor`: (m, idx, angle flags, R)."""
    m = int(sensor[1])
    idx = np.empty(m, dtype=np.int64)
    angles = np.empty(m, dtype=np.bool_)
    for a in range(m):
        idx[a] = int(sensor[2 + a])
        angles[a] = sensor[2 + m + a] != 0.0
    R = sensor[2 + 2 * m : 2 + 2 * m + m * m].copy().reshape((m, m))
    return m, idx, angles, R


@njit(cache=True)
def predict_and_update_packed(x, P, t0, t1, tau, settings, p, sensor, z):
    """:func:`predict_and_update` with its constants packed (numba's dispatch costs ~0.3 µs
    per argument): ``settings`` = [max_step, accel_psd (6), ..., bias psd (3) with the bias
    states] (:func:`noise_psd`), ``sensor`` from :func:`pack_sensor`."""
    m, idx, angles, R = unpack_sensor(sensor)
    return predict_and_update(x, P, t0, t1, tau, settings[0], noise_psd(settings, x.shape[0]), p, z, idx, R, angles, sensor[0])


@njit(cache=True)
def wrap_angle(v):
    """v wrapped into (-pi, pi], by the arithmetic :func:`gated_update` wraps with."""
    w = (v + np.pi) % (2.0 * np.pi)
    if w == 0.0:
        w = 2.0 * np.pi
    return w - np.pi


@njit(cache=True)
def reset_to_measurement(x, P, z, idx, R, angles):
    """The states a sensor measures (rows ``idx``) set to its measurement ``z`` (angles
    wrapped into (-pi, pi]), their cross-covariances with every other state zeroed and their
    own block set to the measurement's covariance ``R``: after the reset the state's error
    is the measurement's. Returns new (x, P); the inputs are not written."""
    m = idx.shape[0]
    x_new = x.copy()
    P_new = P.copy()
    for a in range(m):
        x_new[idx[a]] = wrap_angle(z[a]) if angles[a] else z[a]
    n = x.shape[0]
    for a in range(m):
        i = idx[a]
        for j in range(n):
            P_new[i, j] = 0.0
            P_new[j, i] = 0.0
    for a in range(m):
        for b in range(m):
            P_new[idx[a], idx[b]] = R[a, b]
    return x_new, P_new


@njit(cache=True)
def reset_packed(x, P, sensor, z):
    """:func:`reset_to_measurement` with one sensor's packed constants (:func:`pack_sensor`)."""
    m, idx, angles, R = unpack_sensor(sensor)
    return reset_to_measurement(x, P, z[:m].copy(), idx, R, angles)


# columns of the gate-timeout watch (one row per sensor slot): the sensor's timeout (s; 0:
# none), the measurement time of its last fused sample (or of its last reset), and how many
# of its samples in a row the gate has rejected since
G_TIMEOUT, G_PASS_T, G_RUN = 0, 1, 2
GATE_COLUMNS = 3


@njit(cache=True)
def gate_timed_out(gate, slot, t_s, accepted, min_run):
    """The gate-timeout watch after one sample of sensor ``slot`` measured at ``t_s`` went
    through the gate (``accepted``): True when the states it measures are to be reset to it,
    which is when it was rejected, at least ``min_run`` samples in a row were, and its last
    fused sample is more than its timeout older. ``gate`` (slots, GATE_COLUMNS) is written."""
    if accepted:
        gate[slot, G_PASS_T] = t_s
        gate[slot, G_RUN] = 0.0
        return False
    run = gate[slot, G_RUN] + 1.0
    timeout = gate[slot, G_TIMEOUT]
    if timeout > 0.0 and run >= min_run and t_s - gate[slot, G_PASS_T] > timeout:
        gate[slot, G_PASS_T] = t_s
        gate[slot, G_RUN] = 0.0
        return True
    gate[slot, G_RUN] = run
    return False


# the sensor kinds as the compiled acceptance knows them
KIND_CODES = {"pressure": 0, "ahrs": 1, "gyro": 2, "dvl": 3, "usbl": 4, "gps": 5, "imu": 6}
K_PRESSURE, K_AHRS, K_GYRO, K_DVL, K_USBL, K_GPS, K_IMU = 0, 1, 2, 3, 4, 5, 6
# columns of a sample row: sensor slot, measurement time, values (3: Pa for pressure, rad,
# rad/s, m/s or m as the sample's kind has them), valid (a DVL's bottom lock), outcome
R_SLOT, R_T, R_VALUES, R_VALID, R_OUTCOME = 0, 1, 2, 5, 6
ROW_COLUMNS = 7
#: what became of a row, as :meth:`NavigationFilter.push` says it
QUEUED, UNKNOWN, INVALID, LATE, FUTURE, UNUSED = 0, 1, 2, 3, 4, 5
OUTCOMES = ("queued", "unknown sensor", "invalid", "late", "future", "unused")


@njit(cache=True)
def _py_max(a, b):
    """max(a, b) as Python's max picks (b only if b > a)."""
    return b if b > a else a


@njit(cache=True)
def _within(row, m, bound):
    for a in range(m):
        v = row[R_VALUES + a]
        if not (-bound <= v <= bound):  # NaN fails
            return False
    return True


@njit(cache=True)
def accept_rows(rows, n, kinds, q, head, tail, seq, last_t, last_seen, t_h, newest, arrived_t, surface_pa, rho_g, max_future_s):
    """``NavigationFilter._accept`` and ``_enqueue`` for ``n`` sample rows in order: each
    row's outcome written into it, last_t and last_seen (per slot) updated, the accepted
    measurements put in the queue ``q`` (live rows [head, tail), room for ``n`` more after
    tail). ``arrived_t`` NaN: not given. Returns (tail, seq)."""
    n_slots = kinds.shape[0]
    for k in range(n):
        s = rows[k, R_SLOT]
        if not (0.0 <= s < n_slots):
            rows[k, R_OUTCOME] = UNKNOWN
            continue
        slot = int(s)
        t = rows[k, R_T]
        if not np.isfinite(t):
            rows[k, R_OUTCOME] = INVALID
            continue
        if t < t_h or t <= last_t[slot]:
            rows[k, R_OUTCOME] = LATE
            continue
        if t > _py_max(newest, t_h) + max_future_s:
            rows[k, R_OUTCOME] = FUTURE
            continue
        seen = newest if arrived_t != arrived_t else arrived_t
        kind = kinds[slot]
        if kind == K_IMU:
            rows[k, R_OUTCOME] = UNUSED
            last_t[slot] = t
            last_seen[slot] = _py_max(_py_max(last_seen[slot], t), seen)
            continue
        z = np.zeros(3)
        m = 3
        ok = True
        if kind == K_PRESSURE:
            p = rows[k, R_VALUES]
            ok = 0.0 < p < 1.2e8  # vacuum to beyond the deepest ocean; NaN fails too
            z[0] = (p - surface_pa) / rho_g
            m = 1
        elif kind == K_AHRS:
            v = rows[k, R_VALUES : R_VALUES + 3]
            ok = abs(v[0]) <= math.pi and abs(v[1]) <= math.pi / 2 and abs(v[2]) <= 4 * math.pi
            z[:] = v
        elif kind == K_GYRO:
            ok = _within(rows[k], 3, 35.0)
            z[:] = rows[k, R_VALUES : R_VALUES + 3]
        elif kind == K_DVL:
            ok = rows[k, R_VALID] != 0.0 and _within(rows[k], 3, 20.0)
            z[:] = rows[k, R_VALUES : R_VALUES + 3]
        elif kind == K_USBL:
            ok = _within(rows[k], 3, 1e6) and -10.0 <= rows[k, R_VALUES + 2] <= 11000.0
            z[:] = rows[k, R_VALUES : R_VALUES + 3]
        else:  # GPS: north, east
            ok = _within(rows[k], 2, 1e7)
            z[0:2] = rows[k, R_VALUES : R_VALUES + 2]
            m = 2
        if not ok:
            rows[k, R_OUTCOME] = INVALID
            continue
        rows[k, R_OUTCOME] = QUEUED
        last_t[slot] = t
        last_seen[slot] = _py_max(_py_max(last_seen[slot], t), seen)
        pos = tail
        while pos > head and q[pos - 1, 0] > t:
            pos -= 1
        for r in range(tail, pos, -1):
            q[r, :] = q[r - 1, :]
        q[pos, :] = 0.0
        q[pos, 0] = t
        q[pos, 1] = seq
        q[pos, 2] = slot
        for a in range(m):
            q[pos, 3 + a] = z[a]
        tail += 1
        seq += 1
    return tail, seq
