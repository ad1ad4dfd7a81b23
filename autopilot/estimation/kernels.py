"""Compiled pieces of the navigation filter's prediction (numba)."""

from __future__ import annotations

import numpy as np
from numba import njit

from autopilot.model.dynamics import state_derivative
from autopilot.model.integration import rk4_vehicle_step
from autopilot.model.kinematics import J


@njit(cache=True)
def linearise(x, tau, p):
    """A = ∂f/∂x (12 × 12) of the vehicle ODE x' = f(x, tau) at x, by central differences.

    The filter's Jacobian only (the control law's J_dot is analytic). Steps scale with each
    state so that the truncation and round-off errors balance (~1e-8 relative).
    """
    zero_current = np.zeros(3)
    A = np.empty((12, 12))
    xp = x.copy()
    for j in range(12):
        h = 1e-6 * max(1.0, abs(x[j]))
        xp[j] = x[j] + h
        fp = state_derivative(xp, tau, zero_current, p)
        xp[j] = x[j] - h
        fm = state_derivative(xp, tau, zero_current, p)
        xp[j] = x[j]
        for i in range(12):
            A[i, j] = (fp[i] - fm[i]) / (2.0 * h)
    return A


@njit(cache=True)
def transition(x, tau, dt, p):
    """F ≈ exp(A dt) to second order: I + A dt + (A dt)² / 2, with A from :func:`linearise`."""
    Ad = linearise(x, tau, p) * dt
    F = np.eye(12) + Ad + 0.5 * (Ad @ Ad)
    return F


@njit(cache=True)
def process_noise(x, accel_psd, dt):
    """Q over dt for white acceleration noise on nu (power spectral densities ``accel_psd``, 6).

    With q = diag(accel_psd) on nu_dot and eta_dot = J(eta) nu:
    Q_nn = q dt, Q_en = J q dt²/2, Q_ee = J q Jᵀ dt³/3.
    """
    Jm = J(x[0:6])
    q = np.diag(accel_psd)
    Jq = Jm @ q
    Q = np.empty((12, 12))
    Q[0:6, 0:6] = Jq @ Jm.T * (dt**3 / 3.0)
    Q[0:6, 6:12] = Jq * (dt**2 / 2.0)
    Q[6:12, 0:6] = Q[0:6, 6:12].T
    Q[6:12, 6:12] = q * dt
    return Q


@njit(cache=True)
def predict_state(x, starts, ends, taus, max_step, p):
    """x carried through consecutive input segments [starts[i], ends[i]) under taus[i] (6,),
    in RK4 steps of at most ``max_step``: the filter's output prediction (no covariance)."""
    zero_current = np.zeros(3)
    out = x.copy()
    for i in range(starts.shape[0]):
        now = starts[i]
        while ends[i] - now > 1e-12:
            dt = min(max_step, ends[i] - now)
            out = rk4_vehicle_step(out, taus[i], zero_current, dt, p)
            now += dt
    return out
