"""Fixed-step integrators.

:func:`rk4_vehicle_step` is the plant's compiled classical Runge-Kutta step of the vehicle
ODE with the wrench held over the step (zero-order hold, as an actuator command is).
:func:`rk4_step` is the same scheme for any Python callable ``f(t, x)``, for closed-loop
checks where the law is evaluated inside the step.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from numba import njit

from autopilot.model.dynamics import SCRATCH_SIZE, state_derivative_into


@njit(cache=True)
def rk4_vehicle_step(x, tau, v_c_ned, dt, p):
    """x(t + dt) for x = [eta, nu] (12) under a constant wrench and NED current over the step."""
    k = np.empty((4, 12))
    xt = np.empty(12)
    scratch = np.empty(SCRATCH_SIZE)
    state_derivative_into(x, tau, v_c_ned, p, k[0], scratch)
    for i in range(12):
        xt[i] = x[i] + 0.5 * dt * k[0, i]
    state_derivative_into(xt, tau, v_c_ned, p, k[1], scratch)
    for i in range(12):
        xt[i] = x[i] + 0.5 * dt * k[1, i]
    state_derivative_into(xt, tau, v_c_ned, p, k[2], scratch)
    for i in range(12):
        xt[i] = x[i] + dt * k[2, i]
    state_derivative_into(xt, tau, v_c_ned, p, k[3], scratch)
    out = np.empty(12)
    for i in range(12):
        out[i] = x[i] + (dt / 6.0) * (k[0, i] + 2.0 * k[1, i] + 2.0 * k[2, i] + k[3, i])
    return out


def rk4_step(f: Callable[[float, np.ndarray], np.ndarray], t: float, x: np.ndarray, dt: float) -> np.ndarray:
    """One classical RK4 step of x' = f(t, x)."""
    k1 = f(t, x)
    k2 = f(t + 0.5 * dt, x + 0.5 * dt * k1)
    k3 = f(t + 0.5 * dt, x + 0.5 * dt * k2)
    k4 = f(t + dt, x + dt * k3)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
