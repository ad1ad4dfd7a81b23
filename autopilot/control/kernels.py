"""Compiled inner loops of the control laws (numba). The law classes are the entry points."""

from __future__ import annotations

import numpy as np
from numba import njit

from autopilot.linalg import solve_small
from autopilot.model.dynamics import P_M_INV, hydro_and_restoring, mat6, matvec
from autopilot.model.kinematics import J, J_dot, ssa


@njit(cache=True)
def pose_errors(eta, nu, eta_d, eta_dot_d):
    """(eta_d - eta with angles wrapped, eta_dot_d - J(eta) nu, J(eta)), errors in NED."""
    Jm = J(eta)
    e = eta_d - eta
    for i in range(3, 6):
        e[i] = ssa(e[i])
    e_dot = eta_dot_d - matvec(Jm, nu)
    return e, e_dot, Jm


@njit(cache=True)
def computed_torque(eta, nu, eta_d, eta_dot_d, eta_ddot_d, kp, kd, controlled, actuated, p):
    """The computed-torque wrench that gives every controlled axis e'' + K_d e' + K_p e = 0.

    ``controlled`` are eta indices, ``actuated`` the body wrench indices that drive them (as
    many); the other wrench components are left at zero. With the model
    nu_dot = M⁻¹ (tau - n(eta, nu)), n = C nu + D nu + g, and eta_ddot = J_dot nu + J nu_dot,
    the controlled rows c of eta_ddot equal a = eta_ddot_d + K_d e_dot + K_p e when

        (J M⁻¹)[c, actuated] u = a_c - (J_dot nu)_c + (J M⁻¹ n)_c,   tau[actuated] = u.

    With all six axes controlled this is DESIGN.md §3's tau = M J⁻¹ (a - J_dot nu) + n; with
    fewer, the uncontrolled axes (roll and pitch on the seed's vehicle) move under their own
    dynamics and the controlled ones still follow the linear error dynamics exactly.
    Returns NaNs when that system is singular (roll at ±90° takes the yaw moment's grip on
    heading away); the law turns them into a SingularityError.
    """
    e, e_dot, Jm = pose_errors(eta, nu, eta_d, eta_dot_d)
    n = hydro_and_restoring(eta, nu, p)
    JMinv = Jm @ np.ascontiguousarray(mat6(p, P_M_INV))
    drift = matvec(J_dot(eta, nu), nu) - matvec(JMinv, n)  # eta_ddot at tau = 0
    k = controlled.shape[0]
    G = np.empty((k, k))
    rhs = np.empty(k)
    for a_i in range(k):
        i = controlled[a_i]
        rhs[a_i] = eta_ddot_d[i] + kd[i] * e_dot[i] + kp[i] * e[i] - drift[i]
        for b_i in range(k):
            G[a_i, b_i] = JMinv[i, actuated[b_i]]
    u, ok = solve_small(G, rhs, 1e-6)
    tau = np.zeros(6)
    if not ok:  # the actuated wrench has (almost) no grip on a controlled axis
        tau[:] = np.nan
        return tau
    for b_i in range(k):
        tau[actuated[b_i]] = u[b_i]
    return tau


@njit(cache=True)
def pd(eta, nu, eta_d, eta_dot_d, gamma1, gamma2):
    """tau = J(eta)ᵀ [Gamma1 e + Gamma2 e_dot] with e = eta_d - eta (the stabilising sign)."""
    e, e_dot, Jm = pose_errors(eta, nu, eta_d, eta_dot_d)
    return matvec(Jm.T, gamma1 * e + gamma2 * e_dot)
