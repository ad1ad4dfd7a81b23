"""Thrusters in the plant: wire command → thrust, with first-order lag, saturation and wiring.

Each thruster takes the PWM pulse on its wire, undoes its ``reversed`` wiring, and makes the
steady thrust its curve gives (saturating at the curve's ends: the plant cannot be asked for
more than a real T200 gives); the thrust then follows that steady value with a first-order
lag of the thruster's time constant, stepped exactly over each plant step. The body wrench is
B times the mean thrust over the step.

:meth:`ThrusterBank.step` is one compiled call (:func:`_step_compiled`); the readable NumPy
step (``ThrusterBank(layout, compiled=False)``) is its twin, held equal bit for bit by
tests/sitl/test_thrusters.py (numba's ``np.interp`` and ``np.dot`` are NumPy's algorithms).
"""

from __future__ import annotations


import numpy as np
from numba import njit

from autopilot.allocation.effectiveness import ThrusterLayout
from autopilot.errors import AuvbridgeError
from autopilot.linalg import all_finite


class ThrusterError(AuvbridgeError, ValueError):
    """A thruster command the plant cannot take (wrong length, not finite)."""


class ThrusterBank:
    def __init__(self, layout: ThrusterLayout, *, compiled: bool = True):
        missing = [t.name for t in layout.thrusters if t.curve is None]
        if missing:
            raise ThrusterError(f"thrusters without a thrust curve cannot be simulated: {', '.join(missing)}")
        self.layout = layout
        self.sign = np.array([-1.0 if t.reversed else 1.0 for t in layout.thrusters])
        self.tau_s = np.array([t.time_constant_s for t in layout.thrusters])
        self.curves = [t.curve for t in layout.thrusters]
        self._shared = self.curves[0] if all(c is self.curves[0] for c in self.curves) else None
        self.neutral = np.array([c.neutral_pwm_us for c in self.curves])
        self.thrust_n = np.zeros(layout.n)  # the lagged thrust now
        self._B = np.ascontiguousarray(layout.B)
        self._dt = None
        self.compiled = compiled
        # the curves as the compiled step reads them: each thruster's row in one padded table
        unique = list({id(c): c for c in self.curves}.values())
        size = max(len(c.pwm_us) for c in unique)
        self._curve_of = np.array([next(j for j, u in enumerate(unique) if u is c) for c in self.curves], dtype=np.int64)
        self._curve_pwm = np.zeros((len(unique), size))
        self._curve_thrust = np.zeros((len(unique), size))
        self._curve_sizes = np.array([len(c.pwm_us) for c in unique], dtype=np.int64)
        for j, c in enumerate(unique):
            self._curve_pwm[j, : len(c.pwm_us)] = c.pwm_us
            self._curve_thrust[j, : len(c.pwm_us)] = c.thrust_n

    def steady_thrust(self, pwm_wire_us: np.ndarray) -> np.ndarray:
        """The steady thrust (N) each thruster makes for its wire command (reversal undone)."""
        pwm = self.neutral + self.sign * (np.asarray(pwm_wire_us, dtype=np.float64) - self.neutral)
        if self._shared is not None:
            return self._shared.thrust(pwm)
        return np.array([float(c.thrust(p)) for c, p in zip(self.curves, pwm)])

    def _lag_factors(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        if dt != self._dt:
            lagged = self.tau_s > 0.0
            tau = np.where(lagged, self.tau_s, 1.0)
            decay = np.where(lagged, np.exp(-dt / tau), 0.0)
            # mean of the exponential over the step relative to its initial gap to the target
            mean_gap = np.where(lagged, (1.0 - decay) * tau / dt, 0.0)
            self._dt, self._decay, self._mean_gap = dt, decay, mean_gap
        return self._decay, self._mean_gap

    def step(self, pwm_wire_us: np.ndarray, dt: float) -> np.ndarray:
        """Advance the thrusters over ``dt`` under the held wire commands; returns the body
        wrench (6,) of the mean thrust over the step."""
        pwm = np.asarray(pwm_wire_us, dtype=np.float64)
        if not self.compiled:
            return self._step_readable(pwm, dt)
        decay, mean_gap = self._lag_factors(dt)
        if pwm.shape == (self.layout.n,):
            result = _step_compiled(pwm, self.neutral, self.sign, self._curve_of, self._curve_pwm, self._curve_thrust, self._curve_sizes,
                                    decay, mean_gap, self.thrust_n, self._B)
            if result is not None:
                self.thrust_n, wrench = result
                return wrench
        raise ThrusterError(f"need {self.layout.n} finite PWM commands, got {pwm.tolist()}")

    def _step_readable(self, pwm: np.ndarray, dt: float) -> np.ndarray:
        if pwm.shape != (self.layout.n,) or not all_finite(pwm):
            raise ThrusterError(f"need {self.layout.n} finite PWM commands, got {pwm.tolist()}")
        target = self.steady_thrust(pwm)
        decay, mean_gap = self._lag_factors(dt)
        gap = self.thrust_n - target
        mean = target + gap * mean_gap
        self.thrust_n = target + gap * decay
        return self._B @ mean


@njit(cache=True)
def _step_compiled(pwm_wire, neutral, sign, curve_of, curve_pwm, curve_thrust, curve_sizes, decay, mean_gap, thrust_now, B):
    """:meth:`ThrusterBank._step_readable`, compiled, the same arithmetic in the same order:
    (the thrust after the step (n,), the body wrench (6,)), or None for a command that is
    not finite."""
    n = pwm_wire.shape[0]
    thrust_next = np.empty(n)
    mean = np.empty(n)
    for i in range(n):
        if not np.isfinite(pwm_wire[i]):
            return None
    for i in range(n):
        pwm = neutral[i] + sign[i] * (pwm_wire[i] - neutral[i])
        c = curve_of[i]
        size = curve_sizes[c]
        target = np.interp(pwm, curve_pwm[c, :size], curve_thrust[c, :size])
        gap = thrust_now[i] - target
        mean[i] = target + gap * mean_gap[i]
        thrust_next[i] = target + gap * decay[i]
    return thrust_next, np.dot(B, mean)
