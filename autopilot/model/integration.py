"""The vehicle ODE's fixed-step integrator, shared by the plant and the navigation filter's
prediction (one model, one integrator)."""

from __future__ import annotations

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
