"""Thrusters in the plant: wire command → thrust, with first-order lag, saturation and wiring.

Each thruster takes the PWM pulse on its wire, undoes its ``reversed`` wiring, and makes the
steady thrust its curve gives (saturating at the curve's ends: the plant cannot be asked for
more than a real T200 gives); the thrust then follows that steady value with a first-order
lag of the thruster's time constant, stepped exactly over each plant step. The body wrench is
B times the mean thrust over the step.
"""

from __future__ import annotations


import numpy as np

from autopilot.allocation.effectiveness import ThrusterLayout
from autopilot.errors import AuvbridgeError
from autopilot.linalg import all_finite


class ThrusterError(AuvbridgeError, ValueError):
    """A thruster command the plant cannot take (wrong length, not finite)."""


class ThrusterBank:
    def __init__(self, layout: ThrusterLayout):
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
        if pwm.shape != (self.layout.n,) or not all_finite(pwm):
            raise ThrusterError(f"need {self.layout.n} finite PWM commands, got {pwm.tolist()}")
        target = self.steady_thrust(pwm)
        decay, mean_gap = self._lag_factors(dt)
        gap = self.thrust_n - target
        mean = target + gap * mean_gap
        self.thrust_n = target + gap * decay
        return self._B @ mean
