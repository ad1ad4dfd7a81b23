"""Compiled inner loops of the control laws (numba). The law classes are the entry points."""

from __future__ import annotations

import numpy as np
from numba import njit

from autopilot.model.dynamics import P_M, hydro_and_restoring, mat6, matvec
from autopilot.model.kinematics import J, J_dot, J_inv, ssa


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
def computed_torque(eta, nu, eta_d, eta_dot_d, eta_ddot_d, kp, kd, mask, p):
    """tau = M nu_dot_d + C nu + D nu + g, nu_dot_d = J⁻¹ (a - J_dot nu).

    a = eta_ddot_d + K_d e_dot + K_p e on the controlled axes (mask 1) and 0 elsewhere;
    the body wrench of an uncontrolled axis is left at zero (left to restoring forces).
    """
    e, e_dot, _ = pose_errors(eta, nu, eta_d, eta_dot_d)
    a = mask * (eta_ddot_d + kd * e_dot + kp * e)
    nu_dot_d = matvec(J_inv(eta), a - matvec(J_dot(eta, nu), nu))
    tau = matvec(mat6(p, P_M), nu_dot_d) + hydro_and_restoring(eta, nu, p)
    return tau * mask


@njit(cache=True)
def pd(eta, nu, eta_d, eta_dot_d, gamma1, gamma2):
    """tau = J(eta)ᵀ [Gamma1 e + Gamma2 e_dot] with e = eta_d - eta (the stabilising sign)."""
    e, e_dot, Jm = pose_errors(eta, nu, eta_d, eta_dot_d)
    return matvec(Jm.T, gamma1 * e + gamma2 * e_dot)
