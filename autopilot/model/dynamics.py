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

from autopilot.model.kinematics import skew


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
    out = np.empty(12)
    state_derivative_into(x, tau, v_c_ned, p, out, np.empty(SCRATCH_SIZE))
    return out


#: floats of scratch space :func:`state_derivative_into` needs
SCRATCH_SIZE = 24


@njit(cache=True)
def state_derivative_into(x, tau, v_c_ned, p, out, scratch):
    """:func:`state_derivative` written into ``out`` (12), allocation-free for the RK4 loop.

    The same equations as the small functions above (R_zyx, T_zyx, the current in body,
    C(nu_r) nu_r by Theorem 3.2, D(nu_r) nu_r, g(eta)), fused so that the trigonometric
    terms are computed once and no temporary arrays are made: the plant's step costs four
    of these.
    """
    state_derivative_trig(x, tau, v_c_ned, p, out, scratch, math.cos(x[3]), math.sin(x[3]), math.cos(x[4]), math.sin(x[4]),
                          math.cos(x[5]), math.sin(x[5]))


@njit(cache=True, inline="always")  # inlined where it is called: the plant's RK4 step stays one function, as fast as before
def state_derivative_trig(x, tau, v_c_ned, p, out, scratch, cphi, sphi, cth, sth, cpsi, spsi):
    """:func:`state_derivative_into` given the cosines and sines of x[3], x[4], x[5] (phi,
    theta, psi), for a caller that needs them too (the filter's model, which turns its force
    bias by the same rotation): the same arithmetic on the same values."""
    r00 = cpsi * cth
    r01 = -spsi * cphi + cpsi * sth * sphi
    r02 = spsi * sphi + cpsi * cphi * sth
    r10 = spsi * cth
    r11 = cpsi * cphi + sphi * sth * spsi
    r12 = -cpsi * sphi + sth * spsi * cphi
    r20 = -sth
    r21 = cth * sphi
    r22 = cth * cphi

    u, v, w, pr, qr, rr = x[6], x[7], x[8], x[9], x[10], x[11]
    # eta_dot = J(eta) nu
    out[0] = r00 * u + r01 * v + r02 * w
    out[1] = r10 * u + r11 * v + r12 * w
    out[2] = r20 * u + r21 * v + r22 * w
    tth = sth / cth
    out[3] = pr + (sphi * qr + cphi * rr) * tth
    out[4] = cphi * qr - sphi * rr
    out[5] = (sphi * qr + cphi * rr) / cth

    # current in body, nu_c = R^T v_c
    uc = r00 * v_c_ned[0] + r10 * v_c_ned[1] + r20 * v_c_ned[2]
    vc = r01 * v_c_ned[0] + r11 * v_c_ned[1] + r21 * v_c_ned[2]
    wc = r02 * v_c_ned[0] + r12 * v_c_ned[1] + r22 * v_c_ned[2]

    nu_r = scratch[0:6]
    nu_r[0] = u - uc
    nu_r[1] = v - vc
    nu_r[2] = w - wc
    nu_r[3] = pr
    nu_r[4] = qr
    nu_r[5] = rr

    # rhs = tau - D(nu_r) nu_r - g(eta) - C(nu_r) nu_r
    rhs = scratch[6:12]
    for i in range(6):
        rhs[i] = tau[i] - (p[P_D_LIN + i] + p[P_D_QUAD + i] * abs(nu_r[i])) * nu_r[i]
    if p[P_FULL_RESTORING] != 0.0:
        W = p[P_WEIGHT]
        B = p[P_BUOYANCY]
        xg, yg, zg = p[P_R_G], p[P_R_G + 1], p[P_R_G + 2]
        xb, yb, zb = p[P_R_B], p[P_R_B + 1], p[P_R_B + 2]
        rhs[0] -= (W - B) * sth
        rhs[1] -= -(W - B) * cth * sphi
        rhs[2] -= -(W - B) * cth * cphi
        rhs[3] -= -(yg * W - yb * B) * cth * cphi + (zg * W - zb * B) * cth * sphi
        rhs[4] -= (zg * W - zb * B) * sth + (xg * W - xb * B) * cth * cphi
        rhs[5] -= -(xg * W - xb * B) * cth * sphi - (yg * W - yb * B) * sth
    else:
        for i in range(6):
            rhs[i] -= p[P_G_CONST + i]
    if p[P_WITH_CORIOLIS] != 0.0:
        Mnu = scratch[12:18]
        for i in range(6):
            acc = 0.0
            for j in range(6):
                acc += p[P_M + 6 * i + j] * nu_r[j]
            Mnu[i] = acc
        a0, a1, a2, b0, b1, b2 = Mnu[0], Mnu[1], Mnu[2], Mnu[3], Mnu[4], Mnu[5]
        n0, n1, n2 = nu_r[0], nu_r[1], nu_r[2]
        # C nu = [nu2 x a, nu1 x a + nu2 x b]
        rhs[0] -= qr * a2 - rr * a1
        rhs[1] -= rr * a0 - pr * a2
        rhs[2] -= pr * a1 - qr * a0
        rhs[3] -= (n1 * a2 - n2 * a1) + (qr * b2 - rr * b1)
        rhs[4] -= (n2 * a0 - n0 * a2) + (rr * b0 - pr * b2)
        rhs[5] -= (n0 * a1 - n1 * a0) + (pr * b1 - qr * b0)

    # nu_dot = M^-1 rhs - omega x nu_c
    for i in range(6):
        acc = 0.0
        for j in range(6):
            acc += p[P_M_INV + 6 * i + j] * rhs[j]
        out[6 + i] = acc
    out[6] -= qr * wc - rr * vc
    out[7] -= rr * uc - pr * wc
    out[8] -= pr * vc - qr * uc
