"""Kinetics of a marine craft in Fossen's notation (Fossen 2021, ch. 3, 6, 7, 10):

    M nu_r_dot + C(nu_r) nu_r + D(nu_r) nu_r + g(eta) = tau
    nu_r = nu - nu_c,  nu_c = [R_zyxᵀ v_c_ned, 0, 0, 0]

``M = M_RB + M_A`` (rigid body + added mass, both symmetric), ``C = C_RB + C_A`` built
from M by Fossen's Theorem 3.2, ``D(nu) = diag(d_lin + d_quad |nu|)`` and ``g(eta)`` the
restoring forces of weight W at r_g and buoyancy B at r_b (Fossen eq. 4.6, ``gvect``).
The current is irrotational and constant in NED over a step, so (Fossen Property 8.1)
the rigid-body terms may be written in the relative velocity too, and
``nu_dot = nu_r_dot + [-omega × v_c_body, 0]``.

Every function here returns a new array and leaves its inputs alone. They are compiled
with numba: the plant's RK4 step and the computed-torque law call them in their inner
loops. :class:`autopilot.model.vehicle.VehicleModel` is the documented entry point.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from autopilot.model.kinematics import Rzyx, Tzyx, skew


class ModelArrays(NamedTuple):
    """The vehicle model reduced to the arrays the compiled kernels take (SI units).

    M, M_inv: 6 × 6 total mass matrix (rigid body + added) and its inverse.
    d_lin, d_quad: 6, diagonal linear and quadratic damping (positive).
    weight, buoyancy: N. r_g, r_b: 3, centres of gravity and buoyancy in body (m).
    g_const: 6, the constant restoring vector used when ``full_restoring`` is False.
    with_coriolis: include C(nu) nu. full_restoring: g(eta) from W, B, r_g, r_b.
    """

    M: np.ndarray
    M_inv: np.ndarray
    d_lin: np.ndarray
    d_quad: np.ndarray
    weight: float
    buoyancy: float
    r_g: np.ndarray
    r_b: np.ndarray
    g_const: np.ndarray
    with_coriolis: bool
    full_restoring: bool


def rigid_body_mass(mass: float, inertia_cg: np.ndarray, r_g: np.ndarray) -> np.ndarray:
    """M_RB about the body origin (Fossen eq. 3.44), 6 × 6.

    ``inertia_cg`` is the 3 × 3 inertia about the centre of gravity (kg m²); the parallel
    axis theorem moves it to the origin: I_o = I_g - m S(r_g)².
    """
    S = np.asarray(skew(np.asarray(r_g, dtype=np.float64)))
    M_rb = np.zeros((6, 6))
    M_rb[0:3, 0:3] = mass * np.eye(3)
    M_rb[0:3, 3:6] = -mass * S
    M_rb[3:6, 0:3] = mass * S
    M_rb[3:6, 3:6] = inertia_cg - mass * S @ S
    return M_rb


@njit(cache=True)
def coriolis_matrix(M, nu):
    """C(nu) from a symmetric mass matrix by Fossen's Theorem 3.2 (``m2c``), 6 × 6.

    Skew-symmetric for every nu, so nuᵀ C(nu) nu = 0: C does no work. Linear in M, so
    C_RB + C_A = coriolis_matrix(M_RB + M_A).
    """
    Mnu = np.ascontiguousarray(M) @ np.ascontiguousarray(nu)
    Sa = skew(Mnu[0:3])
    C = np.zeros((6, 6))
    C[0:3, 3:6] = -Sa
    C[3:6, 0:3] = -Sa
    C[3:6, 3:6] = -skew(Mnu[3:6])
    return C


@njit(cache=True)
def coriolis_force(M, nu):
    """C(nu) nu without forming C: [nu2 × a, nu1 × a + nu2 × b] (N, N m), 6."""
    Mnu = matvec(M, nu)
    a = Mnu[0:3]
    b = Mnu[3:6]
    nu1 = nu[0:3]
    nu2 = nu[3:6]
    out = np.empty(6)
    out[0:3] = np.cross(nu2, a)
    out[3:6] = np.cross(nu1, a) + np.cross(nu2, b)
    return out


@njit(cache=True)
def damping_force(d_lin, d_quad, nu):
    """D(nu) nu with D(nu) = diag(d_lin + d_quad |nu|) (N, N m), 6."""
    return (d_lin + d_quad * np.abs(nu)) * nu


@njit(cache=True)
def damping_matrix(d_lin, d_quad, nu):
    """D(nu) = diag(d_lin + d_quad |nu|), 6 × 6."""
    return np.diag(d_lin + d_quad * np.abs(nu))


@njit(cache=True)
def restoring_force(eta, weight, buoyancy, r_g, r_b):
    """g(eta), restoring forces and moments in body of weight at r_g, buoyancy at r_b (Fossen eq. 4.6)."""
    cphi = math.cos(eta[3])
    sphi = math.sin(eta[3])
    cth = math.cos(eta[4])
    sth = math.sin(eta[4])
    W = weight
    B = buoyancy
    g = np.empty(6)
    g[0] = (W - B) * sth
    g[1] = -(W - B) * cth * sphi
    g[2] = -(W - B) * cth * cphi
    g[3] = -(r_g[1] * W - r_b[1] * B) * cth * cphi + (r_g[2] * W - r_b[2] * B) * cth * sphi
    g[4] = (r_g[2] * W - r_b[2] * B) * sth + (r_g[0] * W - r_b[0] * B) * cth * cphi
    g[5] = -(r_g[0] * W - r_b[0] * B) * cth * sphi - (r_g[1] * W - r_b[1] * B) * sth
    return g


# --------------------------------------------------------------------------------------
# The model packed into one float array, for the compiled kernels: a NamedTuple argument
# costs numba ~4 µs of dispatch per call, one array ~0.5 µs. Offsets into the packed array:
P_M = 0  # 36, M row-major
P_M_INV = 36  # 36, M⁻¹ row-major
P_D_LIN = 72  # 6
P_D_QUAD = 78  # 6
P_WEIGHT = 84
P_BUOYANCY = 85
P_R_G = 86  # 3
P_R_B = 89  # 3
P_G_CONST = 92  # 6
P_WITH_CORIOLIS = 98  # 1.0 or 0.0
P_FULL_RESTORING = 99  # 1.0 or 0.0
P_SIZE = 100


def pack(arrays: ModelArrays) -> np.ndarray:
    """The :class:`ModelArrays` as one contiguous float64 array (the layout above)."""
    p = np.zeros(P_SIZE)
    p[P_M : P_M + 36] = np.asarray(arrays.M, dtype=np.float64).ravel()
    p[P_M_INV : P_M_INV + 36] = np.asarray(arrays.M_inv, dtype=np.float64).ravel()
    p[P_D_LIN : P_D_LIN + 6] = arrays.d_lin
    p[P_D_QUAD : P_D_QUAD + 6] = arrays.d_quad
    p[P_WEIGHT] = arrays.weight
    p[P_BUOYANCY] = arrays.buoyancy
    p[P_R_G : P_R_G + 3] = arrays.r_g
    p[P_R_B : P_R_B + 3] = arrays.r_b
    p[P_G_CONST : P_G_CONST + 6] = arrays.g_const
    p[P_WITH_CORIOLIS] = 1.0 if arrays.with_coriolis else 0.0
    p[P_FULL_RESTORING] = 1.0 if arrays.full_restoring else 0.0
    return p


@njit(cache=True, inline="always")
def mat6(p, offset):
    return p[offset : offset + 36].reshape((6, 6))


@njit(cache=True)
def matvec(A, x):
    """A x for a small dense matrix, as a plain loop (BLAS costs more than it saves at 6 × 6)."""
    n, m = A.shape
    out = np.zeros(n)
    for i in range(n):
        acc = 0.0
        for j in range(m):
            acc += A[i, j] * x[j]
        out[i] = acc
    return out


@njit(cache=True)
def restoring(eta, p):
    """g(eta) as the packed model ``p`` defines it: from W, B, r_g, r_b, or constant."""
    if p[P_FULL_RESTORING] != 0.0:
        return restoring_force(eta, p[P_WEIGHT], p[P_BUOYANCY], p[P_R_G : P_R_G + 3], p[P_R_B : P_R_B + 3])
    return p[P_G_CONST : P_G_CONST + 6].copy()


@njit(cache=True)
def current_in_body(R, v_c_ned):
    """nu_c = [Rᵀ v_c_ned, 0, 0, 0]: an irrotational current seen in body (m/s), 6; R = R_zyx(eta)."""
    nu_c = np.zeros(6)
    for i in range(3):
        nu_c[i] = R[0, i] * v_c_ned[0] + R[1, i] * v_c_ned[1] + R[2, i] * v_c_ned[2]
    return nu_c


@njit(cache=True)
def hydro_and_restoring(eta, nu_r, p):
    """C(nu_r) nu_r + D(nu_r) nu_r + g(eta): everything on the left but M nu_r_dot, 6."""
    n = damping_force(p[P_D_LIN : P_D_LIN + 6], p[P_D_QUAD : P_D_QUAD + 6], nu_r) + restoring(eta, p)
    if p[P_WITH_CORIOLIS] != 0.0:
        n += coriolis_force(mat6(p, P_M), nu_r)
    return n


@njit(cache=True)
def state_derivative(x, tau, v_c_ned, p):
    """x_dot for x = [eta, nu] (12) under body wrench ``tau`` (6) and NED current ``v_c_ned`` (3).

    ``p`` is the packed model (:func:`pack`). Does not check the pitch singularity: callers
    on a hot path check cos(theta) once per step (:func:`autopilot.model.kinematics.check_pitch`).
    """
    eta = x[0:6]
    nu = x[6:12]
    R = Rzyx(eta[3], eta[4], eta[5])
    nu_c = current_in_body(R, v_c_ned)
    nu_r = nu - nu_c
    nu_r_dot = matvec(mat6(p, P_M_INV), tau - hydro_and_restoring(eta, nu_r, p))
    xdot = np.empty(12)
    xdot[0:3] = matvec(R, nu[0:3])
    xdot[3:6] = matvec(Tzyx(eta[3], eta[4]), nu[3:6])
    xdot[6:12] = nu_r_dot
    # d/dt of the current seen in body: -omega × v_c_body (v_c constant in NED)
    xdot[6:9] -= np.cross(nu[3:6], nu_c[0:3])
    return xdot
