"""Fixed-step integrators.

:func:`rk4_vehicle_step` (from :mod:`autopilot.model.integration`, shared with the filter)
is the plant's compiled classical Runge-Kutta step of the vehicle ODE with the wrench held
over the step (zero-order hold, as an actuator command is).
:func:`rk4_step` is the same scheme for any Python callable ``f(t, x)``, for closed-loop
checks where the law is evaluated inside the step.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from autopilot.model.integration import rk4_vehicle_step  # noqa: F401  (re-exported for the plant)


def rk4_step(f: Callable[[float, np.ndarray], np.ndarray], t: float, x: np.ndarray, dt: float) -> np.ndarray:
    """One classical RK4 step of x' = f(t, x)."""
    k1 = f(t, x)
    k2 = f(t + 0.5 * dt, x + 0.5 * dt * k1)
    k3 = f(t + 0.5 * dt, x + 0.5 * dt * k2)
    k4 = f(t + dt, x + dt * k3)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
