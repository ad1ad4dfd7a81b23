"""Kinematics of a marine craft in Fossen's notation (Fossen 2021, *Handbook of Marine
Craft Hydrodynamics and Motion Control*, 2nd ed., ch. 2).

``eta = [x, y, z, phi, theta, psi]`` is position in NED (m) and ZYX Euler angles (rad);
``nu = [u, v, w, p, q, r]`` is the body-fixed (FRD) velocity (m/s, rad/s).

    eta_dot = J(eta) nu,   J(eta) = blockdiag(R_zyx(phi, theta, psi), T_zyx(phi, theta))

The functions are compiled with numba so that the plant and the control laws can call
them in their inner loops; called from Python they take and return NumPy arrays.
``T_zyx`` and everything built on it are singular at theta = ±90°: the ``*_checked``
wrappers raise :class:`~autopilot.errors.SingularityError` there instead of returning
infinities.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from autopilot.errors import SingularityError

#: |cos(theta)| below this is treated as the pitch singularity (theta within ~0.06° of ±90°).
COS_THETA_MIN = 1e-3


@njit(cache=True)
def ssa(angle):
    """Smallest signed angle: ``angle`` wrapped to (-pi, pi] (rad)."""
    wrapped = (angle + math.pi) % (2.0 * math.pi)  # [0, 2 pi), Python's sign rule
    if wrapped == 0.0:
        wrapped = 2.0 * math.pi
    return wrapped - math.pi


@njit(cache=True)
def skew(a):
    """S(a), the 3 × 3 skew-symmetric matrix with S(a) b = a × b."""
    S = np.empty((3, 3))
    S[0, 0] = 0.0
    S[0, 1] = -a[2]
    S[0, 2] = a[1]
    S[1, 0] = a[2]
    S[1, 1] = 0.0
    S[1, 2] = -a[0]
    S[2, 0] = -a[1]
    S[2, 1] = a[0]
    S[2, 2] = 0.0
    return S


@njit(cache=True)
def quaternion_wxyz(phi, theta, psi):
    """The unit quaternion (w, x, y, z), as a tuple, of the rotation body → NED for ZYX
    Euler angles (the half-angle products; plain Python floats in, the same floats out as
    the same expressions in Python: the tests hold it)."""
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


@njit(cache=True)
def Rzyx(phi, theta, psi):
    """R_zyx, the rotation body (FRD) → NED for ZYX Euler angles (Fossen eq. 2.18)."""
    cphi = math.cos(phi)
    sphi = math.sin(phi)
    cth = math.cos(theta)
    sth = math.sin(theta)
    cpsi = math.cos(psi)
    spsi = math.sin(psi)
    R = np.empty((3, 3))
    R[0, 0] = cpsi * cth
    R[0, 1] = -spsi * cphi + cpsi * sth * sphi
    R[0, 2] = spsi * sphi + cpsi * cphi * sth
    R[1, 0] = spsi * cth
    R[1, 1] = cpsi * cphi + sphi * sth * spsi
    R[1, 2] = -cpsi * sphi + sth * spsi * cphi
    R[2, 0] = -sth
    R[2, 1] = cth * sphi
    R[2, 2] = cth * cphi
    return R


@njit(cache=True)
def Tzyx(phi, theta):
    """T_zyx, body rates [p, q, r] → Euler-angle rates (Fossen eq. 2.28). Singular at cos θ = 0."""
    cphi = math.cos(phi)
    sphi = math.sin(phi)
    cth = math.cos(theta)
    tth = math.tan(theta)
    T = np.empty((3, 3))
    T[0, 0] = 1.0
    T[0, 1] = sphi * tth
    T[0, 2] = cphi * tth
    T[1, 0] = 0.0
    T[1, 1] = cphi
    T[1, 2] = -sphi
    T[2, 0] = 0.0
    T[2, 1] = sphi / cth
    T[2, 2] = cphi / cth
    return T


@njit(cache=True)
def Tzyx_inv(phi, theta):
    """T_zyx⁻¹, Euler-angle rates → body rates; regular everywhere."""
    cphi = math.cos(phi)
    sphi = math.sin(phi)
    cth = math.cos(theta)
    sth = math.sin(theta)
    Ti = np.empty((3, 3))
    Ti[0, 0] = 1.0
    Ti[0, 1] = 0.0
    Ti[0, 2] = -sth
    Ti[1, 0] = 0.0
    Ti[1, 1] = cphi
    Ti[1, 2] = cth * sphi
    Ti[2, 0] = 0.0
    Ti[2, 1] = -sphi
    Ti[2, 2] = cth * cphi
    return Ti


@njit(cache=True)
def J(eta):
    """J(eta) = blockdiag(R_zyx, T_zyx), 6 × 6: body velocity → eta_dot."""
    out = np.zeros((6, 6))
    out[0:3, 0:3] = Rzyx(eta[3], eta[4], eta[5])
    out[3:6, 3:6] = Tzyx(eta[3], eta[4])
    return out


@njit(cache=True)
def J_inv(eta):
    """J(eta)⁻¹ = blockdiag(R_zyxᵀ, T_zyx⁻¹), 6 × 6: eta_dot → body velocity."""
    out = np.zeros((6, 6))
    out[0:3, 0:3] = Rzyx(eta[3], eta[4], eta[5]).T
    out[3:6, 3:6] = Tzyx_inv(eta[3], eta[4])
    return out


@njit(cache=True)
def J_dot(eta, nu):
    """dJ/dt along a motion with velocity ``nu``, analytic, 6 × 6.

    The rotation block is R S(omega) (since R_dot = R S(omega)); the Euler block is
    dT/dphi * phi_dot + dT/dtheta * theta_dot with [phi_dot, theta_dot] = (T omega)[0:2].
    """
    phi = eta[3]
    theta = eta[4]
    cphi = math.cos(phi)
    sphi = math.sin(phi)
    cth = math.cos(theta)
    sth = math.sin(theta)
    tth = sth / cth
    sec2 = 1.0 / (cth * cth)
    p = nu[3]
    q = nu[4]
    r = nu[5]
    phi_dot = p + (sphi * q + cphi * r) * tth
    theta_dot = cphi * q - sphi * r

    out = np.zeros((6, 6))
    R = Rzyx(phi, theta, eta[5])
    S = skew(nu[3:6])
    for i in range(3):
        for j in range(3):
            out[i, j] = R[i, 0] * S[0, j] + R[i, 1] * S[1, j] + R[i, 2] * S[2, j]
    # d/dt of each entry of T_zyx
    out[3, 4] = cphi * tth * phi_dot + sphi * sec2 * theta_dot
    out[3, 5] = -sphi * tth * phi_dot + cphi * sec2 * theta_dot
    out[4, 4] = -sphi * phi_dot
    out[4, 5] = -cphi * phi_dot
    out[5, 4] = (cphi * phi_dot + sphi * tth * theta_dot) / cth
    out[5, 5] = (-sphi * phi_dot + cphi * tth * theta_dot) / cth
    return out


def check_pitch(theta: float, *, integrated: bool = False) -> None:
    """Raise :class:`SingularityError` when the Euler kinematics are singular at ``theta``.

    ``integrated``: ``theta`` is a state integrated from within (-90°, 90°) (the plant's),
    so that one past ±90° (cos theta < 0) has crossed the singularity inside a step, where
    the roll and yaw rates are unbounded and the step's attitude is wrong: refused too."""
    if not math.isfinite(theta):
        raise SingularityError(f"pitch theta = {theta!r} is not finite")
    if integrated and not math.cos(theta) >= COS_THETA_MIN:
        raise SingularityError(
            f"pitch theta = {math.degrees(theta):.3f} deg has reached or crossed ±90 deg, where the ZYX Euler kinematics "
            "are singular: the vehicle pitched over"
        )
    if not abs(math.cos(theta)) >= COS_THETA_MIN:
        margin_deg = math.degrees(math.asin(COS_THETA_MIN))
        raise SingularityError(
            f"pitch theta = {math.degrees(theta):.3f} deg is within {margin_deg:.3f} deg of "
            "±90 deg, where the ZYX Euler kinematics are singular"
        )


def J_checked(eta: np.ndarray) -> np.ndarray:
    """:func:`J` that raises :class:`SingularityError` at theta = ±90° instead of returning inf."""
    check_pitch(float(eta[4]))
    return J(np.ascontiguousarray(eta, dtype=np.float64))


def ssa_array(angles: np.ndarray) -> np.ndarray:
    """:func:`ssa` over an array (a new array, same shape)."""
    wrapped = np.mod(np.asarray(angles, dtype=np.float64) + np.pi, 2.0 * np.pi)
    wrapped[wrapped == 0.0] = 2.0 * np.pi
    return wrapped - np.pi


def euler_principal(phi: float, theta: float, psi: float) -> tuple[float, float, float]:
    """The ZYX Euler angles of the same rotation as ``(phi, theta, psi)`` with roll and yaw in
    (-pi, pi] and pitch in [-pi/2, pi/2], as an attitude is reported (ArduPilot's AHRS takes
    pitch as an arcsine). A filter's Euler state is wrapped angle by angle, so a pitch past
    ±90° stays the other triple of the same attitude: (phi + pi, pi - theta, psi + pi)."""
    def wrapped(angle: float) -> float:  # an angle already in range is left to the bit
        return angle if -math.pi < angle <= math.pi else float(ssa(angle))

    theta = wrapped(theta)
    if theta > 0.5 * math.pi:
        phi, theta, psi = phi + math.pi, math.pi - theta, psi + math.pi
    elif theta < -0.5 * math.pi:
        phi, theta, psi = phi + math.pi, -math.pi - theta, psi + math.pi
    return wrapped(phi), theta, wrapped(psi)
