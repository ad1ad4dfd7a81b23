"""The autopilot's steady-state cycle in one compiled call: the twin of the readable path.

Per control period the readable path (:meth:`autopilot.loop.Autopilot.cycle`) goes through
the filter's ``advance`` (fuse what the delayed horizon has passed, predict to the horizon,
predict the output to now), the failsafes, the mode's reference, the law, the allocator and
the command codec, each a Python call around its own compiled kernel. :func:`cycle_kernel`
runs the same kernels, in the same order and on the same values, inside one compiled call:
the estimator's predict and update for each sample the horizon passes, the output
prediction, the estimate's health and capabilities, the law, the allocator and the codec.
Its results are bit for bit those of the readable path (the tests hold every output equal).

What stays in Python, in :class:`CompiledCycle` and the loop: the modes (the reference comes
in as three arrays), arming, the failsafes and the events. The loop asks the compiled path
only where its outcome cannot differ from the readable one (see
:meth:`autopilot.loop.Autopilot.compiled_cover`): an estimator on the compiled backend, a
law and an allocator this module knows, a mode whose reference does not depend on this
period's estimate, and no failsafe cause present. After the call the failsafes' causes are
checked on the new estimate; when one is met the loop carries on along the readable path
from that estimate (the compiled law, allocation and commands are then dropped: they
change nothing until taken).

Everything crosses as plain arrays. The samples wait in the filter's queue, an array of rows
(time, arrival order, sensor slot, measurement) that both paths use; they arrive as rows too
(:meth:`autopilot.estimation.NavigationFilter.push_rows`, accepted by a compiled twin of the
readable ``push``), so a compiled decoder of the sensor frames can fill them directly. The
reference and the codec's memory go in as arrays; the commands, the wrench asked and the
estimate come back in one. The wrench of the commands, ``B f``, which the filter predicts
with from this period on, must be the readable path's float to the last bit. numba's
``np.dot`` calls scipy's BLAS where numpy's ``B @ f`` calls its own: two builds, which agree
on this machine's wheels (a plain loop does not: the BLAS kernels fuse multiply and add).
So the kernel computes it, and records it as the filter's input (through the actuators'
lag, as ``NavigationFilter._record_input`` does), only where :class:`CompiledCycle` has
found the two to agree on its layout; elsewhere numpy computes it and Python records it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from autopilot.allocation import kernels as allocation_kernels
from autopilot.allocation.commands import _encode
from autopilot.control import kernels as law_kernels
from autopilot.estimation import kernels as filter_kernels
from autopilot.estimation.filter import LAG_COMMAND, LAG_DELIVERED, LAG_PERIOD, LAG_T, Q_SLOT, Q_T, Q_Z, Health
from autopilot.linalg import all_finite
from autopilot.model.kinematics import COS_THETA_MIN

#: law kinds the kernel knows (``ControlLaw.compiled_form``)
LAW_COMPUTED_TORQUE, LAW_PD = 1, 2
#: allocator kinds the kernel knows (``Allocator.compiled_form``)
ALLOCATE_PSEUDO_INVERSE, ALLOCATE_PRIORITY = 1, 2

#: outcome of a due sample: fused, gated, or not fit to fuse (a GPS fix below the surface),
#: or gated past its gate timeout and the states it measures reset to it
FUSED, GATED, INVALID, RESET = 0, 1, 2, 3

# entries of the filter's settings (``filter_settings``); F_GATE_RUN: the gated samples in a
# row a gate timeout needs; with the force-bias states, their PSDs (3) follow, last
# (``filter_kernels.noise_psd`` reads them there)
F_STEP, F_PSD, F_GPS_DEPTH, F_SIGMA2, F_SIGMA, F_GATE_RUN = 0, 1, 7, 8, 9, 10
# the filter's clock (read and written): horizon time, output time (NaN: none), inputs
# [lo, hi), queue rows [head, tail), samples fused
C_HORIZON, C_OUT_T, C_IN_LO, C_IN_HI, C_Q_HEAD, C_Q_TAIL, C_FUSED = 0, 1, 2, 3, 4, 5, 6
# columns of sensor_info: is a GPS, is required, capability bit it keeps alive
S_GPS, S_REQUIRED, S_CAPABILITY = 0, 1, 2
#: capability bits, as :func:`autopilot.failsafes.capabilities` names them
CAP_DEPTH, CAP_ATTITUDE, CAP_POSITION = 1, 2, 4
CAPABILITY_NAMES = ((CAP_DEPTH, "depth"), (CAP_ATTITUDE, "attitude"), (CAP_POSITION, "position"))

# the kernel's status word: health (2 bits), capabilities (3 bits), whether the law's or
# the allocator's input was unfit (the readable path then says why), the stale bits
STATUS_HEALTH_MASK = 3
STATUS_CAPS_SHIFT = 2
STATUS_REFUSED = 1 << 5
#: the wrench of the commands was recorded as the filter's input (``_record_input``)
STATUS_RECORDED = 1 << 6
#: the estimate is unhealthy or lacks a capability the mode needs: the loop's failsafes
#: take the period on the readable path (nothing recorded)
STATUS_HAND_BACK = 1 << 7
#: the health the status word carries (``_health``): ok, degraded, unhealthy
HEALTH_OK, HEALTH_DEGRADED, HEALTH_UNHEALTHY = 0, 1, 2
STATUS_STALE_SHIFT = 8
#: the most sensors the compiled path takes (their stale bits share the status word)
MAX_COMPILED_SENSORS = 48


@njit(cache=True)
def _first_input(in_t, lo, hi, t0):
    """Index of the input in force at ``t0``: the last one in [lo, hi) that starts at or before it."""
    i = lo
    while i < hi and in_t[i] <= t0:
        i += 1
    return max(lo, i - 1)


@njit(cache=True)
def _one_segment(in_t, lo, hi, t0, t1):
    """The index of the one input held over (t0, t1], or -1 when there are several (or none)."""
    i = _first_input(in_t, lo, hi, t0)
    found = -1
    while i < hi:
        t_i = in_t[i]
        if t_i >= t1:
            break
        t_next = in_t[i + 1] if i + 1 < hi else np.inf
        if min(t1, t_next) > max(t0, t_i):
            if found >= 0:
                return -1
            found = i
        i += 1
    return found


@njit(cache=True)
def _predict_to(x, P, t_h, t, in_t, in_tau, lo, hi, step, psd, p):
    """The horizon state predicted from ``t_h`` to ``t`` through the recorded inputs, in the
    steps the filter's ``_predict_to`` takes: (x, P, new horizon time)."""
    if t <= t_h:
        return x, P, t_h
    i = _first_input(in_t, lo, hi, t_h)
    while i < hi:
        t_i = in_t[i]
        if t_i >= t:
            break
        t_next = in_t[i + 1] if i + 1 < hi else np.inf
        start = max(t_h, t_i)
        end = min(t, t_next)
        if end > start:
            now = start
            while end - now > 1e-12:
                dt = min(step, end - now)
                x, P = filter_kernels.predict(x, P, in_tau[i], dt, psd, p)
                now += dt
        i += 1
    return x, P, t


@njit(cache=True)
def _fuse(x, P, sensor, z):
    """The gated update with one sensor's packed constants (``kernels.pack_sensor``)."""
    m, idx, angles, R = filter_kernels.unpack_sensor(sensor)
    return filter_kernels.gated_update(x, P, z[:m].copy(), idx, R, angles, sensor[0])


@njit(cache=True)
def _gate_outcome(xs, Ps, accepted, gate, slot, t_s, min_run, sensor, z):
    """A sample's outcome after the gate, with the gate-timeout watch
    (``filter_kernels.gate_timed_out``) and, when it times out, the reset to the sample:
    (x, P, outcome)."""
    if accepted:
        filter_kernels.gate_timed_out(gate, slot, t_s, True, min_run)
        return xs, Ps, FUSED
    if filter_kernels.gate_timed_out(gate, slot, t_s, False, min_run):
        xs, Ps = filter_kernels.reset_packed(xs, Ps, sensor, z)
        return xs, Ps, RESET
    return xs, Ps, GATED


@njit(cache=True)
def advance_filter(x, P, in_t, in_tau, clock, out_x, p, settings, sensors, sensor_info, timeouts, last_seen, q, t_now, horizon, fused, gate):
    """The filter's ``advance(t_now)``: fuse the queued samples (rows of ``q`` from
    ``clock[C_Q_HEAD]`` to ``clock[C_Q_TAIL]``) up to ``horizon`` in queue order, each one's
    [slot, NIS, outcome] written into a row of ``fused``, with the gate-timeout watch ``gate``
    (``filter_kernels.G_*`` columns per slot, written in place) and its resets; predict to
    the horizon, drop the inputs before it, predict the output to ``t_now``; the staleness
    watch.

    ``x`` (n = 12, or 15 with the force bias) and ``P`` (n × n) are written in place, and so
    is ``clock``; ``out_x`` (n) takes the output prediction. Returns (health, capability
    bits, stale bits).
    """
    t_h = clock[C_HORIZON]
    lo = int(clock[C_IN_LO])
    hi = int(clock[C_IN_HI])
    out_t = clock[C_OUT_T]
    head = int(clock[C_Q_HEAD])
    tail = int(clock[C_Q_TAIL])
    step = settings[F_STEP]
    psd = filter_kernels.noise_psd(settings, x.shape[0])
    min_run = settings[F_GATE_RUN]
    xs = x.copy()
    Ps = P.copy()
    k = 0
    while head < tail and q[head, Q_T] <= horizon:
        t_s = q[head, Q_T]
        slot = int(q[head, Q_SLOT])
        sensor = sensors[slot]
        m = int(sensor[1])
        z = q[head, Q_Z : Q_Z + 3].copy()
        head += 1
        fused[k, 0] = slot
        out_t = np.nan  # the horizon's past changes: predict the output afresh
        if sensor_info[slot, S_GPS] == 0 and t_s > t_h:
            i = _one_segment(in_t, lo, hi, t_h, t_s)
            if i >= 0:  # one held wrench: the predict and the update of one compiled call
                xs, Ps, nis, accepted = filter_kernels.predict_and_update_packed(xs, Ps, t_h, t_s, in_tau[i], settings, p, sensor, z[:m].copy())
                t_h = t_s
                fused[k, 1] = nis
                xs, Ps, outcome = _gate_outcome(xs, Ps, accepted, gate, slot, t_s, min_run, sensor, z)
                fused[k, 2] = outcome
                k += 1
                continue
        xs, Ps, t_h = _predict_to(xs, Ps, t_h, t_s, in_t, in_tau, lo, hi, step, psd, p)
        if sensor_info[slot, S_GPS] != 0 and not (xs[2] <= settings[F_GPS_DEPTH]):
            fused[k, 1] = np.nan
            fused[k, 2] = INVALID  # no GPS fix below the surface
            k += 1
            continue
        xs, Ps, nis, accepted = _fuse(xs, Ps, sensor, z)
        fused[k, 1] = nis
        xs, Ps, outcome = _gate_outcome(xs, Ps, accepted, gate, slot, t_s, min_run, sensor, z)
        fused[k, 2] = outcome
        k += 1
    if head == tail:
        head = tail = 0
    xs, Ps, t_h = _predict_to(xs, Ps, t_h, horizon, in_t, in_tau, lo, hi, step, psd, p)
    while lo + 1 < hi and in_t[lo + 1] <= t_h:
        lo += 1
    stale_bits = 0
    for s in range(timeouts.shape[0]):
        if t_now - last_seen[s] > timeouts[s]:
            stale_bits |= 1 << s
    if out_t == out_t and out_t <= t_now:  # carried forward while no fusion changed the past
        out = filter_kernels.predict_over_inputs(out_x, in_t, in_tau, lo, hi, out_t, t_now, step, p)
    else:
        out = filter_kernels.predict_over_inputs(xs, in_t, in_tau, lo, hi, t_h, t_now, step, p)
    x[:] = xs
    P[:, :] = Ps
    out_x[:] = out
    clock[C_HORIZON] = t_h
    clock[C_OUT_T] = t_now
    clock[C_IN_LO] = lo
    clock[C_Q_HEAD] = head
    clock[C_Q_TAIL] = tail
    clock[C_FUSED] = k
    return _health(out, Ps, stale_bits, sensor_info, settings[F_SIGMA2]), _capabilities(xs, Ps, stale_bits, sensor_info, settings[F_SIGMA]), stale_bits


@njit(cache=True)
def _health(x_out, P, stale_bits, sensor_info, sigma2):
    """``NavigationFilter.health`` on the output prediction and the horizon's covariance."""
    if not (all_finite(x_out) and all_finite(P)):
        return HEALTH_UNHEALTHY
    degraded = False
    for s in range(sensor_info.shape[0]):
        if stale_bits >> s & 1:
            if sensor_info[s, S_REQUIRED] != 0:
                return HEALTH_UNHEALTHY
            degraded = True
    if degraded or max(P[0, 0], P[1, 1]) > sigma2:
        return HEALTH_DEGRADED
    return HEALTH_OK


@njit(cache=True)
def _capabilities(x_h, P, stale_bits, sensor_info, sigma):
    """:func:`autopilot.failsafes.capabilities` as bits: a sensor-backed capability while one
    of its sensors is not stale, position while the horizontal sigma is within its bound."""
    if not (all_finite(x_h) and all_finite(P)):
        return 0
    caps = 0
    for s in range(sensor_info.shape[0]):
        if not stale_bits >> s & 1:
            caps |= sensor_info[s, S_CAPABILITY]
    if math.sqrt(max(P[0, 0], P[1, 1])) <= sigma:
        caps |= CAP_POSITION
    return caps


@njit(cache=True)
def law_wrench(kind, eta, nu, eta_d, eta_dot_d, eta_ddot_d, gains, indices, p):
    """The law's wrench (6), or NaNs where the readable law would refuse (pitch at ±90°,
    a singular actuated system): the readable path then raises its error."""
    theta = eta[4]
    if not (np.isfinite(theta) and abs(math.cos(theta)) >= COS_THETA_MIN):
        tau = np.empty(6)
        tau[:] = np.nan
        return tau
    if kind == LAW_COMPUTED_TORQUE:
        return law_kernels.computed_torque(eta, nu, eta_d, eta_dot_d, eta_ddot_d, gains[0], gains[1], indices[0], indices[1], p)
    return law_kernels.pd(eta, nu, eta_d, eta_dot_d, gains[0], gains[1])


@njit(cache=True)
def allocate(kind, tau, P_alloc, dofs, B, f_min, f_max, B_rows, level_of_row, weights, max_iter):
    """The allocator's ``allocate``: (forces, saturated); the caller has checked tau finite."""
    x0, _achieved, clipped, _finite = allocation_kernels.pinv_allocate(P_alloc, dofs, tau, B, f_min, f_max)
    if kind == ALLOCATE_PSEUDO_INVERSE or not clipped.any():
        return x0, clipped
    k = dofs.shape[0]
    rows = np.empty(k)
    for j in range(k):
        rows[j] = tau[dofs[j]]
    x, _, _ = allocation_kernels.lexicographic(B_rows, level_of_row, rows, weights, f_min, f_max, x0, max_iter)
    forces, _achieved, _ = allocation_kernels.clip_and_wrench(x, B, f_min, f_max)
    n = forces.shape[0]
    saturated = np.empty(n, dtype=np.bool_)
    for i in range(n):
        tol = 1e-9 * (f_max[i] - f_min[i])
        saturated[i] = (forces[i] >= f_max[i] - tol) | (forces[i] <= f_min[i] + tol)
    return forces, saturated


@njit(cache=True)
def _delivered(lag, t, command, T, out):
    """``NavigationFilter._delivered`` into ``out``: the wrench held from ``t`` for ``command``
    through the actuators' lag of time constant ``T`` (``lag``, the filter's LAG_* array,
    carried on in place)."""
    elapsed = t - lag[LAG_T]
    if elapsed > 0.0:
        decay = math.exp(-elapsed / T)
        for i in range(6):
            held = lag[LAG_COMMAND + i]
            lag[LAG_DELIVERED + i] = held + (lag[LAG_DELIVERED + i] - held) * decay
        lag[LAG_PERIOD] = elapsed
        lag[LAG_T] = t
    lag[LAG_COMMAND : LAG_DELIVERED] = command
    h = lag[LAG_PERIOD]
    if h <= 0.0:
        out[:] = lag[LAG_DELIVERED : LAG_DELIVERED + 6]
        return
    mean = (1.0 - math.exp(-h / T)) * T / h
    for i in range(6):
        out[i] = command[i] + (lag[LAG_DELIVERED + i] - command[i]) * mean


@njit(cache=True)
def _record_input(in_t, in_tau, clock, t, tau, lag, lag_s):
    """``NavigationFilter._record_input`` where it appends (``t`` after the last input, room
    left): the wrench ``tau`` (through the lag when ``lag_s`` > 0) as the input from ``t``,
    and True; False, nothing done, otherwise."""
    hi = int(clock[C_IN_HI])
    if not t > in_t[hi - 1] or hi == in_t.shape[0]:
        return False
    if lag_s > 0.0:
        _delivered(lag, t, tau, lag_s, in_tau[hi])
    else:
        in_tau[hi] = tau
    in_t[hi] = t
    clock[C_IN_HI] = hi + 1
    return True


@njit(cache=True)
def cycle_kernel(
    x, P, in_t, in_tau, clock, out_x, p, settings, sensors, sensor_info, timeouts, last_seen, q, t_now, horizon, fused, gate,
    eta_d, eta_dot_d, eta_ddot_d, law_kind, law_gains, law_indices, law_p,
    alloc_kind, alloc_P, dofs, B, f_min, f_max, B_rows, level_of_row, weights, max_iter,
    codec_memory, dt, per_thruster, tables, lengths, armed, result, record, needs_bits, lag, lag_s,
):
    """One period: :func:`advance_filter`, then the law on the estimate, the allocator and
    the codec. ``result`` takes [output prediction (12), wrench asked (6), forces (n),
    pulses (n), saturated (n, 0 or 1), wrench of the commands (6)]; returns the status word
    (health, capabilities, refused, recorded).

    STATUS_HAND_BACK: the estimate is unhealthy or lacks a capability in ``needs_bits``
    (the loop's failsafes then take the period). With ``record``, the wrench of the
    commands, B f, is computed (by the BLAS numpy's ``B @ f`` uses: the caller has checked
    they agree) and, unless the period is handed back, recorded as the filter's input from
    ``t_now`` as its ``_record_input`` records it (``lag``, ``lag_s``: its actuators' lag);
    STATUS_RECORDED says it was."""
    health, caps, stale_bits = advance_filter(x, P, in_t, in_tau, clock, out_x, p, settings, sensors, sensor_info, timeouts, last_seen, q, t_now, horizon, fused, gate)
    status = health | (caps << STATUS_CAPS_SHIFT) | (stale_bits << STATUS_STALE_SHIFT)
    n = f_min.shape[0]
    result[0:12] = out_x[0:12]
    tau = law_wrench(law_kind, out_x[0:6], out_x[6:12], eta_d, eta_dot_d, eta_ddot_d, law_gains, law_indices, law_p)
    if not all_finite(tau):
        return status | STATUS_REFUSED
    if not armed:
        result[12:18] = 0.0
        result[18 : 18 + n] = 0.0
        for i in range(n):
            result[18 + n + i] = per_thruster[i, 3]  # neutral
        result[18 + 2 * n : 18 + 3 * n] = 0.0
    else:
        result[12:18] = tau
        forces, saturated = allocate(alloc_kind, tau, alloc_P, dofs, B, f_min, f_max, B_rows, level_of_row, weights, max_iter)
        limited, pwm = _encode(forces, codec_memory, dt, per_thruster, tables, lengths)
        result[18 : 18 + n] = limited
        result[18 + n : 18 + 2 * n] = pwm
        for i in range(n):
            result[18 + 2 * n + i] = 1.0 if saturated[i] else 0.0
    if health == HEALTH_UNHEALTHY or needs_bits & ~caps != 0:
        status |= STATUS_HAND_BACK
    if record:
        tau_commanded = np.dot(B, result[18 : 18 + n])
        result[18 + 3 * n : 24 + 3 * n] = tau_commanded
        if not status & STATUS_HAND_BACK and _record_input(in_t, in_tau, clock, t_now, tau_commanded, lag, lag_s):
            status |= STATUS_RECORDED
    return status


def _same_wrench(B_kernel: np.ndarray, B: np.ndarray, f_min: np.ndarray, f_max: np.ndarray, samples: int = 64) -> bool:
    """Whether the kernel's ``np.dot(B_kernel, f)`` is numpy's ``B @ f`` to the bit, on forces
    across the thrusters' range (seeded): numba calls scipy's BLAS and numpy its own, two
    builds that agree on this machine's wheels (the tests hold them to it) but need not."""
    if B_kernel.shape != B.shape or not np.array_equal(B_kernel, B):
        return False
    rng = np.random.default_rng(20261222)
    lo, hi = np.asarray(f_min, dtype=np.float64), np.asarray(f_max, dtype=np.float64)
    for _ in range(samples):
        f = rng.uniform(lo, hi)
        if not np.array_equal(_wrench(B_kernel, f), B @ f):
            return False
    return True


@njit(cache=True)
def _wrench(B, f):
    return np.dot(B, f)


class CompiledCycle:
    """The compiled path's side of one autopilot: the filter's and the actuators' constants
    packed once, the buffers the kernel writes, and the glue that keeps the filter's own
    state (the same arrays and counters its ``advance`` uses) as the readable path leaves it.

    ``navigation`` on the compiled backend, ``actuation`` with an allocator and a codec."""

    def __init__(self, navigation, actuation):
        nav = navigation
        config = nav.config
        self.navigation = nav
        self.actuation = actuation
        specs = config.sensors
        self._slot = {s.name: i for i, s in enumerate(specs)}
        self._counters = [nav.counters[s.name] for s in specs]
        width = max(len(c) for c in nav._sensor_constants.values()) if nav._sensor_constants else 2
        self.sensors = np.zeros((len(specs), width))
        for i, s in enumerate(specs):
            if s.name in nav._sensor_constants:
                packed = nav._sensor_constants[s.name]
                self.sensors[i, : packed.size] = packed
        self.sensor_info = np.zeros((len(specs), 3), dtype=np.int64)
        for i, s in enumerate(specs):
            self.sensor_info[i, S_GPS] = s.kind == "gps"
            self.sensor_info[i, S_REQUIRED] = s.required
            self.sensor_info[i, S_CAPABILITY] = CAP_DEPTH if s.kind == "pressure" else CAP_ATTITUDE if s.kind == "ahrs" else 0
        # health compares the variance with sigma**2 as Python squares it, the capabilities
        # the standard deviation with sigma: both as the readable path does
        sigma = config.position_sigma_degraded_m
        own = [config.gps_max_depth_m, sigma**2, sigma, float(nav._gate_min_run)]
        self.settings = np.concatenate((nav._settings[:F_GPS_DEPTH], own, nav._settings[F_GPS_DEPTH:]))  # the bias's PSDs last
        self.timeouts = np.array([s.timeout_s for s in specs], dtype=np.float64)
        self.fused = np.zeros((16, 3))
        self.clock = np.zeros(7)
        layout = actuation.layout
        self.n = layout.n
        self.result = np.zeros(24 + 3 * layout.n)
        #: where ``result`` has the wrench of the commands
        self.tau_commanded_at = 18 + 3 * layout.n
        codec = actuation.codec
        self._codec = (codec._per_thruster, codec._tables, codec._lengths)
        self.allocator = actuation.allocator.compiled_form()
        #: whether the kernel computes the wrench of the commands and records it as the
        #: filter's input: where its B is the layout's and its BLAS gives numpy's ``B @ f``
        self.records_input = _same_wrench(self.allocator[3], layout.B, layout.f_min, layout.f_max)
        #: capability bits → the frozenset the failsafes use
        self.capability_sets = tuple(frozenset(name for bit, name in CAPABILITY_NAMES if bits & bit) for bits in range(8))
        self._healths = (Health.OK, Health.DEGRADED, Health.UNHEALTHY)

    def compute(self, t_now: float, reference, law_form, armed: bool, codec_memory: np.ndarray, step_s: float, needs_bits: int):
        """Advance the filter to ``t_now`` and compute the law, allocation and commands for
        ``reference`` (the mode's :class:`~autopilot.reference.ReferenceSample`), for a mode
        that needs the capability bits ``needs_bits``. The caller has checked ``t_now``
        (finite, not before the filter's newest time).

        The filter's clock and queue are left as its ``advance`` leaves them, and its inputs
        as ``_record_input`` leaves them where STATUS_RECORDED says the kernel recorded the
        period's wrench. Returns (status, result): ``result`` as :func:`cycle_kernel` fills
        it (this object's buffer, valid until the next call); STATUS_REFUSED or
        STATUS_HAND_BACK: the readable path takes the period from the new estimate. The
        filter's counters and the estimate wait for :meth:`account`, which must follow before
        anything reads the filter (the commands can go out in between)."""
        nav = self.navigation
        nav._newest = t_now
        horizon = max(nav._t, t_now - nav.config.fusion_delay_s)
        if nav._q_tail - nav._q_head > self.fused.shape[0]:
            self.fused = np.zeros((2 * (nav._q_tail - nav._q_head), 3))
        ekf = nav._ekf
        clock = self.clock
        clock[C_HORIZON] = nav._t
        clock[C_OUT_T] = np.nan if nav._out_t is None else nav._out_t
        clock[C_IN_LO] = nav._in_lo
        clock[C_IN_HI] = nav._in_hi
        clock[C_Q_HEAD] = nav._q_head
        clock[C_Q_TAIL] = nav._q_tail
        law_kind, law_gains, law_indices, law_p = law_form
        a = self.allocator
        per_thruster, tables, lengths = self._codec
        fused = self.fused
        status = cycle_kernel(
            ekf.x, ekf.P, nav._in_t, nav._in_tau, clock, nav._out_x, nav._packed, self.settings, self.sensors, self.sensor_info,
            self.timeouts, nav._last_seen, nav._q, t_now, horizon, fused, nav._gate,
            reference.eta, reference.eta_dot, reference.eta_ddot, law_kind, law_gains, law_indices, law_p,
            a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7], a[8], a[9],
            codec_memory, step_s, per_thruster, tables, lengths, armed, self.result,
            self.records_input, needs_bits, nav._lag, nav._lag_s,
        )
        nav._t = float(clock[C_HORIZON])
        nav._in_lo = int(clock[C_IN_LO])
        nav._in_hi = int(clock[C_IN_HI])
        nav._q_head = int(clock[C_Q_HEAD])
        nav._q_tail = int(clock[C_Q_TAIL])
        nav._out_t = t_now
        return status, self.result

    def account(self, t_now: float, status: int):
        """What follows :meth:`compute`: the samples' outcomes into the
        filter's counters, the stale flags, and the estimate at ``t_now``."""
        nav = self.navigation
        fused = self.fused
        counters = self._counters
        for k in range(int(self.clock[C_FUSED])):
            c = counters[int(fused[k, 0])]
            outcome = fused[k, 2]
            if outcome == INVALID:
                c.invalid += 1
                continue
            c.nis.append(float(fused[k, 1]))
            if outcome == FUSED:
                c.fused += 1
            elif outcome == RESET:
                c.reset += 1
            else:
                c.gated += 1
        stale_bits = status >> STATUS_STALE_SHIFT
        if stale_bits != nav._stale_bits:
            for slot, c in enumerate(counters):
                c.stale = bool(stale_bits >> slot & 1)
            nav._stale_bits = stale_bits
        return nav._estimate(t_now, self.result[0:12].copy(), self._healths[status & STATUS_HEALTH_MASK])

    def capabilities(self, status: int) -> frozenset[str]:
        return self.capability_sets[(status >> STATUS_CAPS_SHIFT) & 7]

    def health(self, status: int) -> Health:
        return self._healths[status & STATUS_HEALTH_MASK]
