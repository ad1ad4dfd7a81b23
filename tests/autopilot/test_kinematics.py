"""Kinematics (autopilot.model.kinematics) against independent expectations.

R_zyx is compared with scipy's rotation composition, T_zyx with a numerical derivative of
the Euler angles of R·expm(S(ω)h), J_dot with central differences of J along
eta(t + h) = eta + h J(eta) nu, and ssa with math.remainder.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from autopilot.errors import SingularityError
from autopilot.model import J, J_dot, J_inv, Rzyx, Tzyx, Tzyx_inv, VehicleModel, check_pitch, ssa
from autopilot.model.kinematics import J_checked
from autopilot.configfiles import load_vehicle

ANGLE = st.floats(min_value=-10.0, max_value=10.0, allow_nan=False)
# pitch kept 16° away from the singularity so that 1/cos(theta) stays moderate
PITCH = st.floats(min_value=-1.3, max_value=1.3, allow_nan=False)
RATE = st.floats(min_value=-2.0, max_value=2.0, allow_nan=False)
PROPERTY = settings(max_examples=150, deadline=None)


def skew_matrix(a: np.ndarray) -> np.ndarray:
    """S(a) written out here, independently of the code's skew()."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def euler_zyx(R: np.ndarray) -> np.ndarray:
    """[phi, theta, psi] of a rotation matrix, by scipy (intrinsic Z-Y-X)."""
    psi, theta, phi = Rotation.from_matrix(R).as_euler("ZYX")
    return np.array([phi, theta, psi])


def wrapped(d: np.ndarray) -> np.ndarray:
    return np.angle(np.exp(1j * np.asarray(d)))


# ---------------------------------------------------------------------------------------
# R_zyx


@PROPERTY
@given(ANGLE, ANGLE, ANGLE)
def test_rzyx_is_orthonormal_with_det_one(phi, theta, psi):
    R = Rzyx(phi, theta, psi)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-13)


@PROPERTY
@given(ANGLE, ANGLE, ANGLE)
def test_rzyx_equals_yaw_pitch_roll_composition(phi, theta, psi):
    expected = Rotation.from_euler("ZYX", [psi, theta, phi]).as_matrix()
    np.testing.assert_allclose(Rzyx(phi, theta, psi), expected, atol=1e-13)


def test_rzyx_axes_in_ned():
    # heading 90°: the body's nose points east
    np.testing.assert_allclose(Rzyx(0.0, 0.0, math.pi / 2) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)
    # nose up (theta > 0): the body x axis has a negative down component (it points upwards)
    nose = Rzyx(0.0, 0.3, 0.0) @ [1.0, 0.0, 0.0]
    assert nose[2] == pytest.approx(-math.sin(0.3))
    # roll to starboard (phi > 0): the body y axis (starboard) points downwards
    starboard = Rzyx(0.3, 0.0, 0.0) @ [0.0, 1.0, 0.0]
    assert starboard[2] == pytest.approx(math.sin(0.3))


# ---------------------------------------------------------------------------------------
# T_zyx and its inverse


@PROPERTY
@given(ANGLE, PITCH, ANGLE, RATE, RATE, RATE)
def test_tzyx_matches_numerical_euler_rate(phi, theta, psi, p, q, r):
    omega = np.array([p, q, r])
    R = Rzyx(phi, theta, psi)
    h = 1e-6
    forward = euler_zyx(R @ expm(skew_matrix(omega) * h))
    backward = euler_zyx(R @ expm(-skew_matrix(omega) * h))
    numerical = wrapped(forward - backward) / (2.0 * h)
    analytic = Tzyx(phi, theta) @ omega
    np.testing.assert_allclose(analytic, numerical, atol=1e-6 * (1.0 + np.abs(analytic).max()))


@PROPERTY
@given(ANGLE, PITCH)
def test_tzyx_inv_is_the_inverse(phi, theta):
    T = Tzyx(phi, theta)
    Ti = Tzyx_inv(phi, theta)
    np.testing.assert_allclose(T @ Ti, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(Ti @ T, np.eye(3), atol=1e-12)


@PROPERTY
@given(ANGLE, PITCH, ANGLE, st.floats(-100, 100), st.floats(-100, 100), st.floats(-100, 100))
def test_j_inv_is_the_inverse_of_j(phi, theta, psi, x, y, z):
    eta = np.array([x, y, z, phi, theta, psi])
    np.testing.assert_allclose(J(eta) @ J_inv(eta), np.eye(6), atol=1e-12)
    # J maps body velocity to eta_dot: the position block is R_zyx, the angle block T_zyx
    Jm = J(eta)
    np.testing.assert_allclose(Jm[0:3, 0:3], Rotation.from_euler("ZYX", [psi, theta, phi]).as_matrix(), atol=1e-13)
    np.testing.assert_array_equal(Jm[0:3, 3:6], 0.0)
    np.testing.assert_array_equal(Jm[3:6, 0:3], 0.0)


def test_tzyx_at_level_attitude_is_identity():
    np.testing.assert_allclose(Tzyx(0.0, 0.0), np.eye(3), atol=0.0)


# ---------------------------------------------------------------------------------------
# J_dot


@PROPERTY
@given(
    ANGLE,
    PITCH,
    ANGLE,
    st.lists(st.floats(-3.0, 3.0), min_size=6, max_size=6),
)
def test_j_dot_matches_central_difference_along_the_motion(phi, theta, psi, nu):
    eta = np.array([1.0, -2.0, 3.0, phi, theta, psi])
    nu = np.array(nu)
    eta_dot = J(eta) @ nu
    h = 1e-6
    numerical = (J(eta + h * eta_dot) - J(eta - h * eta_dot)) / (2.0 * h)
    analytic = J_dot(eta, nu)
    scale = 1.0 + np.abs(numerical).max()
    np.testing.assert_allclose(analytic, numerical, atol=2e-6 * scale)


def test_j_dot_is_zero_at_rest():
    eta = np.array([1.0, 2.0, 3.0, 0.2, -0.3, 1.0])
    np.testing.assert_array_equal(J_dot(eta, np.zeros(6)), 0.0)


# ---------------------------------------------------------------------------------------
# ssa


def reference_ssa(angle: float) -> float:
    """(-pi, pi] by math.remainder (IEEE remainder gives [-pi, pi]; -pi maps to +pi)."""
    r = math.remainder(angle, 2.0 * math.pi)
    return math.pi if r <= -math.pi else r


@pytest.mark.parametrize(
    "angle, expected",
    [
        (0.0, 0.0),
        (math.pi, math.pi),
        (-math.pi, math.pi),
        (3.0 * math.pi, math.pi),
        (-3.0 * math.pi, math.pi),
        (2.0 * math.pi, 0.0),
        (-2.0 * math.pi, 0.0),
        (math.pi / 2, math.pi / 2),
        (-math.pi / 2, -math.pi / 2),
        (1.5 * math.pi, -0.5 * math.pi),
        (-1.5 * math.pi, 0.5 * math.pi),
        (7.0, 7.0 - 2.0 * math.pi),
        (-7.0, -7.0 + 2.0 * math.pi),
    ],
)
def test_ssa_known_values(angle, expected):
    result = ssa(angle)
    assert -math.pi < result <= math.pi
    assert result == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize("angle", [1e3, -1e3, 12345.678, -98765.4321, 1e6, -1e6])
def test_ssa_large_values_against_remainder(angle):
    result = ssa(angle)
    assert -math.pi < result <= math.pi
    assert result == pytest.approx(reference_ssa(angle), abs=1e-9)
    # and against atan2, a third, unrelated way of wrapping
    assert result == pytest.approx(math.atan2(math.sin(angle), math.cos(angle)), abs=1e-9)


@PROPERTY
@given(st.floats(min_value=-1e4, max_value=1e4, allow_nan=False))
def test_ssa_property(angle):
    result = ssa(angle)
    assert -math.pi < result <= math.pi
    # same angle: differs from the input by a whole number of turns
    turns = (angle - result) / (2.0 * math.pi)
    assert turns == pytest.approx(round(turns), abs=1e-9)
    # agrees with the independent wrap up to which end of the boundary it lands on
    difference = math.remainder(result - reference_ssa(angle), 2.0 * math.pi)
    assert abs(difference) < 1e-9


@PROPERTY
@given(st.floats(min_value=-math.pi, max_value=math.pi, exclude_min=True))
def test_ssa_is_identity_inside_the_interval(angle):
    assert ssa(angle) == pytest.approx(angle, abs=1e-15)


# ---------------------------------------------------------------------------------------
# The pitch singularity


@pytest.mark.parametrize("theta", [math.pi / 2, -math.pi / 2, math.pi / 2 - 1e-4, -math.pi / 2 + 1e-4, 1.5 * math.pi])
def test_check_pitch_raises_near_90_degrees(theta):
    with pytest.raises(SingularityError) as info:
        check_pitch(theta)
    assert isinstance(info.value, ArithmeticError)


def test_check_pitch_raises_for_nan():
    with pytest.raises(SingularityError, match="not finite"):
        check_pitch(float("nan"))


@pytest.mark.parametrize("theta", [float("inf"), float("-inf")])
def test_check_pitch_raises_singularity_error_for_infinite_pitch(theta):
    # check_pitch has a branch for non-finite pitch ("is not finite"), but math.cos(inf)
    # raises ValueError("math domain error") before that branch is reached.
    with pytest.raises(SingularityError, match="not finite"):
        check_pitch(theta)


@pytest.mark.parametrize("theta", [0.0, 0.5, -1.0, math.pi / 2 - 0.01, -(math.pi / 2 - 0.01), math.pi])
def test_check_pitch_accepts_regular_pitch(theta):
    check_pitch(theta)  # raises nothing


@pytest.mark.parametrize("theta", [math.pi / 2, -math.pi / 2, float("nan")])
def test_j_checked_raises_at_singularity(theta):
    eta = np.array([0.0, 0.0, 0.0, 0.1, theta, 0.2])
    with pytest.raises(SingularityError):
        J_checked(eta)


def test_j_checked_equals_j_where_regular():
    eta = np.array([1.0, 2.0, 3.0, 0.1, 0.4, -2.0])
    np.testing.assert_array_equal(J_checked(eta), J(eta))


@pytest.mark.parametrize("fidelity", ["seed", "full"])
@pytest.mark.parametrize("theta", [math.pi / 2, -math.pi / 2, float("nan")])
def test_vehicle_derivative_raises_at_singularity(fidelity, theta):
    model = VehicleModel(load_vehicle("seed-auv"), fidelity)
    eta = np.array([0.0, 0.0, 5.0, 0.0, theta, 0.0])
    with pytest.raises(SingularityError) as info:
        model.derivative(eta, np.zeros(6), np.zeros(6))
    assert isinstance(info.value, ArithmeticError)


def test_euler_principal_is_the_same_attitude_in_the_reported_ranges():
    """Any Euler triple (pitch past ±90°, angles past a turn) comes back as scipy's ZYX
    decomposition of the same rotation: roll and yaw in (-pi, pi], pitch in [-pi/2, pi/2]."""
    from autopilot.model.kinematics import euler_principal

    rng = np.random.default_rng(31)
    triples = rng.uniform(-3.0 * math.pi, 3.0 * math.pi, (2000, 3))
    triples[:200, 1] = rng.choice([-1.0, 1.0], 200) * rng.uniform(0.5 * math.pi + 1e-6, math.pi, 200)  # past the pole
    for phi, theta, psi in triples:
        roll, pitch, yaw = euler_principal(phi, theta, psi)
        assert -math.pi < roll <= math.pi and -math.pi < yaw <= math.pi and -0.5 * math.pi <= pitch <= 0.5 * math.pi
        np.testing.assert_allclose(Rzyx(roll, pitch, yaw), Rzyx(phi, theta, psi), atol=1e-12)
        z, y, x = Rotation.from_matrix(Rzyx(phi, theta, psi)).as_euler("ZYX")
        assert math.isclose(pitch, y, abs_tol=1e-9)
        assert abs(ssa(roll - x)) < 1e-7 and abs(ssa(yaw - z)) < 1e-7
    assert euler_principal(0.1, 0.2, 0.3) == (0.1, 0.2, 0.3)  # already in range: unchanged


def test_the_compiled_euler_quaternion_gives_python_s_floats():
    """quaternion_wxyz (compiled, called by the HIL and DroneCAN encoders and inside the
    simulator's compiled frame close) returns the floats the same expressions give in
    Python, to the bit, and a unit quaternion whose rotation is R_zyx."""
    import random

    from autopilot.model.kinematics import Rzyx, quaternion_wxyz

    def in_python(phi, theta, psi):
        cr, sr = math.cos(phi / 2), math.sin(phi / 2)
        cp, sp = math.cos(theta / 2), math.sin(theta / 2)
        cy, sy = math.cos(psi / 2), math.sin(psi / 2)
        return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)

    rng = random.Random(17)
    for _ in range(20000):
        angles = [rng.uniform(-7.0, 7.0) if rng.random() < 0.9 else rng.choice([0.0, -0.0, 1e-300, math.pi, -math.pi, 1e10]) for _ in range(3)]
        assert quaternion_wxyz(*angles) == in_python(*angles), angles
    w, x, y, z = quaternion_wxyz(0.3, -0.2, 2.5)
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    np.testing.assert_allclose(R, Rzyx(0.3, -0.2, 2.5), atol=1e-15)
