"""Guidance (autopilot.guidance): the minimum-jerk transit against its closed form, the
waypoint follower flown with perfect tracking, and the hold.

Expectations are independent of the code: the quintic s(u) = 10u³ − 15u⁴ + 6u⁵ has
s(0) = 0, s(1) = 1, s'(0) = s'(1) = s''(0) = s''(1) = 0 and its peak slope s'(1/2) = 15/8,
so a transit of length d lasting T peaks at 1.875 d / T; continuity is checked by
differentiating the sampled pose numerically.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.guidance import Transit, WaypointFollower, hold
from autopilot.mission import Waypoint
from autopilot.model.kinematics import ssa

PROPERTY = settings(max_examples=60, deadline=None, derandomize=True)
SPEED_M_S = 0.5
YAW_RATE_RAD_S = math.radians(20.0)


def pose(n=0.0, e=0.0, d=0.0, yaw=0.0, roll=0.0, pitch=0.0) -> np.ndarray:
    return np.array([n, e, d, roll, pitch, yaw], dtype=np.float64)


def plan(start, end, t0=0.0, **kw) -> Transit:
    kw.setdefault("speed_m_s", SPEED_M_S)
    kw.setdefault("yaw_rate_rad_s", YAW_RATE_RAD_S)
    return Transit.plan(start, end, t0, **kw)


def dense(transit: Transit, n: int = 2001) -> np.ndarray:
    return np.linspace(transit.t0, transit.t0 + transit.duration_s, n)


# --------------------------------------------------------------------------------------
# Transit: ends, duration, peak speed


def test_starts_at_start_and_ends_at_end_at_rest():
    start, end = pose(1.0, -2.0, 3.0, yaw=0.2), pose(4.0, 2.0, 5.0, yaw=0.2)
    transit = plan(start, end, t0=7.0)
    first, last = transit.sample(7.0), transit.sample(7.0 + transit.duration_s)
    np.testing.assert_allclose(first.eta, start, atol=1e-12)
    np.testing.assert_allclose(last.eta, end, atol=1e-12)
    for sample in (first, last):
        np.testing.assert_allclose(sample.eta_dot, 0.0, atol=1e-12)
        np.testing.assert_allclose(sample.eta_ddot, 0.0, atol=1e-12)
    # halfway along in time is halfway along in space (s(1/2) = 1/2)
    np.testing.assert_allclose(transit.sample(7.0 + transit.duration_s / 2).eta[0:3], (start[0:3] + end[0:3]) / 2, atol=1e-12)


def test_holds_the_ends_outside_its_time_window():
    start, end = pose(0.0, 0.0, 2.0), pose(3.0, 0.0, 2.0)
    transit = plan(start, end, t0=5.0)
    before, after = transit.sample(0.0), transit.sample(5.0 + transit.duration_s + 100.0)
    np.testing.assert_allclose(before.eta, start)
    np.testing.assert_allclose(after.eta, end)
    for sample in (before, after):
        assert not sample.eta_dot.any() and not sample.eta_ddot.any()
    assert not transit.done(5.0 + transit.duration_s - 1e-6)
    assert transit.done(5.0 + transit.duration_s)


def test_distance_limited_duration_and_peak_speed_is_the_configured_speed():
    start, end = pose(0.0, 0.0, 1.0), pose(3.0, 4.0, 1.0)  # 5 m, no turn
    transit = plan(start, end)
    assert transit.duration_s == pytest.approx(1.875 * 5.0 / SPEED_M_S)
    speeds = [np.linalg.norm(transit.sample(t).eta_dot[0:3]) for t in dense(transit)]
    assert max(speeds) == pytest.approx(SPEED_M_S, rel=1e-6)
    # the peak is at mid-transit, along the straight line from start to end
    mid = transit.sample(transit.duration_s / 2)
    np.testing.assert_allclose(mid.eta_dot[0:3], SPEED_M_S * np.array([0.6, 0.8, 0.0]), atol=1e-12)


def test_turn_limited_duration_peaks_at_the_configured_turn_rate():
    start, end = pose(yaw=0.0), pose(0.1, 0.0, 0.0, yaw=math.radians(90.0))
    transit = plan(start, end)
    assert transit.duration_s == pytest.approx(1.875 * (math.pi / 2) / YAW_RATE_RAD_S)
    rates = [abs(transit.sample(t).eta_dot[5]) for t in dense(transit)]
    speeds = [np.linalg.norm(transit.sample(t).eta_dot[0:3]) for t in dense(transit)]
    assert max(rates) == pytest.approx(YAW_RATE_RAD_S, rel=1e-6)
    assert max(speeds) < SPEED_M_S  # slower than allowed: the turn sets the pace


def test_a_tiny_move_takes_the_minimum_duration():
    transit = plan(pose(), pose(0.01))
    assert transit.duration_s == 1.0
    assert plan(pose(), pose(0.01), min_duration_s=2.5).duration_s == 2.5


def test_heading_turns_the_short_way_across_pi():
    start, end = pose(yaw=math.radians(170.0)), pose(yaw=math.radians(-170.0))
    transit = plan(start, end)
    assert transit.duration_s == pytest.approx(1.875 * math.radians(20.0) / YAW_RATE_RAD_S)
    for t in dense(transit, 401)[1:-1]:
        sample = transit.sample(t)
        assert sample.eta_dot[5] > 0.0  # clockwise through 180°, never back through 0°
        assert abs(ssa(sample.eta[5] - math.pi)) <= math.radians(10.0) + 1e-12
        assert -math.pi < sample.eta[5] <= math.pi  # reported wrapped (atan2 range)
    assert ssa(transit.sample(transit.duration_s).eta[5] - end[5]) == pytest.approx(0.0, abs=1e-12)
    # and the other way round
    back = plan(end, start)
    assert all(back.sample(t).eta_dot[5] < 0.0 for t in dense(back, 101)[1:-1])


def test_roll_and_pitch_are_held_at_the_end_values():
    transit = plan(pose(roll=0.3, pitch=-0.2), pose(2.0, roll=0.05, pitch=0.1))
    for t in dense(transit, 51):
        sample = transit.sample(t)
        np.testing.assert_allclose(sample.eta[3:5], [0.05, 0.1])
        assert not sample.eta_dot[3:5].any() and not sample.eta_ddot[3:5].any()


def test_plan_does_not_mutate_its_inputs():
    start, end = pose(yaw=3.0), pose(1.0, yaw=-3.0)
    keep_start, keep_end = start.copy(), end.copy()
    plan(start, end).sample(1.0)
    np.testing.assert_array_equal(start, keep_start)
    np.testing.assert_array_equal(end, keep_end)


coordinate = st.floats(-30.0, 30.0, allow_nan=False)
heading = st.floats(-math.pi, math.pi, allow_nan=False, exclude_max=True)


@PROPERTY
@given(
    st.tuples(coordinate, coordinate, st.floats(0.0, 20.0), heading),
    st.tuples(coordinate, coordinate, st.floats(0.0, 20.0), heading),
    st.floats(0.05, 0.95),
)
def test_velocity_and_acceleration_are_the_derivatives_of_the_path(a, b, fraction):
    """Central differences of the sampled pose (heading unwrapped) match eta_dot, and those
    of eta_dot match eta_ddot: the reference has no hidden jumps."""
    transit = plan(pose(*a[:3], yaw=a[3]), pose(*b[:3], yaw=b[3]), t0=2.0)
    t = 2.0 + fraction * transit.duration_s
    h = 1e-4 * transit.duration_s
    lo, mid, hi = transit.sample(t - h), transit.sample(t), transit.sample(t + h)
    d_eta = hi.eta - lo.eta
    d_eta[5] = ssa(d_eta[5])
    scale = 1.0 + np.abs(mid.eta_dot).max()
    np.testing.assert_allclose(d_eta / (2 * h), mid.eta_dot, atol=1e-6 * scale)
    scale = 1.0 + np.abs(mid.eta_ddot).max()
    np.testing.assert_allclose((hi.eta_dot - lo.eta_dot) / (2 * h), mid.eta_ddot, atol=1e-6 * scale)
    # and never faster than allowed
    assert np.linalg.norm(mid.eta_dot[0:3]) <= SPEED_M_S * (1 + 1e-9)
    assert abs(mid.eta_dot[5]) <= YAW_RATE_RAD_S * (1 + 1e-9)


# --------------------------------------------------------------------------------------
# hold


def test_hold_is_the_pose_at_rest_and_a_copy():
    eta = pose(1.0, 2.0, 3.0, yaw=0.5)
    sample = hold(eta)
    eta[0] = 99.0
    np.testing.assert_array_equal(sample.eta, pose(1.0, 2.0, 3.0, yaw=0.5))
    assert sample.eta_dot.shape == sample.eta_ddot.shape == (6,)
    assert not sample.eta_dot.any() and not sample.eta_ddot.any()


# --------------------------------------------------------------------------------------
# WaypointFollower, flown with perfect tracking (the vehicle is where the reference is)

DT = 0.05


def fly(follower: WaypointFollower, t0: float, until_s: float, *, start: np.ndarray, eta_of=None):
    """Sample the follower every DT from t0, the vehicle starting at ``start``;
    ``eta_of(reference)`` is where the vehicle is (the last reference itself by default).
    Returns times, references and (t, seq) of each waypoint reached."""
    times, refs, reached = [], [], []
    for k in range(int(round((until_s - t0) / DT)) + 1):
        t = t0 + k * DT
        where = refs[-1].eta if refs else start
        eta = where if eta_of is None else eta_of(where)
        ref, wp = follower.sample(t, eta)
        times.append(t)
        refs.append(ref)
        if wp is not None:
            reached.append((t, wp.seq))
    return np.array(times), refs, reached


START = pose(0.0, 0.0, 2.0, yaw=0.0)


def square_mission(hold_s=(0.0, 0.0, 0.0)):
    return (
        Waypoint((4.0, 0.0, 2.0), hold_s=hold_s[0], seq=10),
        Waypoint((4.0, 3.0, 2.0), hold_s=hold_s[1], yaw_rad=math.radians(90.0), seq=11),
        Waypoint((0.0, 3.0, 3.0), hold_s=hold_s[2], seq=12),
    )


def test_visits_the_waypoints_in_order_reporting_each_once():
    mission = square_mission()
    follower = WaypointFollower(mission, START, 0.0, speed_m_s=SPEED_M_S, yaw_rate_rad_s=YAW_RATE_RAD_S)
    times, refs, reached = fly(follower, 0.0, 60.0, start=START)
    assert [seq for _, seq in reached] == [10, 11, 12]
    # with no hold, each waypoint is reached when its leg's transit ends: 1.875 d / v per leg
    legs = [4.0, 3.0, math.sqrt(4.0**2 + 1.0**2)]  # (0,0,2) → (4,0,2) → (4,3,2) → (0,3,3)
    expected = np.cumsum([1.875 * d / SPEED_M_S for d in legs])
    for (t, _), t_expected in zip(reached, expected):
        assert t_expected - 1e-9 <= t <= t_expected + len(legs) * DT + 1e-9
    assert follower.finished and follower.index == 2
    np.testing.assert_allclose(refs[-1].eta[0:3], mission[-1].position_ned_m, atol=1e-12)
    assert not refs[-1].eta_dot.any()


def test_waypoint_heading_is_flown_and_kept_after():
    mission = square_mission()
    follower = WaypointFollower(mission, START, 0.0, speed_m_s=SPEED_M_S, yaw_rate_rad_s=YAW_RATE_RAD_S)
    times, refs, reached = fly(follower, 0.0, 60.0, start=START)
    at = {seq: refs[int(np.searchsorted(times, t))] for t, seq in reached}
    assert at[10].eta[5] == pytest.approx(0.0, abs=1e-9)  # no heading: along the track, due north
    assert at[11].eta[5] == pytest.approx(math.radians(90.0), abs=1e-9)
    assert abs(at[12].eta[5]) == pytest.approx(math.pi, abs=1e-9)  # no heading: along the track, due south


def test_holds_at_each_waypoint_for_its_hold_time():
    mission = square_mission(hold_s=(2.0, 3.5, 1.0))
    follower = WaypointFollower(mission, START, 0.0, speed_m_s=SPEED_M_S, yaw_rate_rad_s=YAW_RATE_RAD_S)
    times, refs, reached = fly(follower, 0.0, 80.0, start=START)
    assert [seq for _, seq in reached] == [10, 11, 12]
    positions = np.array([r.eta[0:3] for r in refs])
    for (t_reached, seq), wp in zip(reached[:-1], mission[:-1]):
        # the reference stays on the waypoint from arrival until the hold is over, then moves on
        staying = (times >= t_reached) & (times < t_reached + wp.hold_s - 1e-9)
        np.testing.assert_allclose(positions[staying], np.tile(wp.position_ned_m, (staying.sum(), 1)), atol=1e-12)
        after = int(np.searchsorted(times, t_reached + wp.hold_s + 2 * DT - 1e-9))
        assert np.linalg.norm(positions[after] - wp.position_ned_m) > 0.0
    # the next arrival comes one leg after the hold ended
    leg_2 = 1.875 * 3.0 / SPEED_M_S
    assert reached[1][0] - (reached[0][0] + 2.0) == pytest.approx(leg_2, abs=2 * DT)
    # after the last waypoint's hold it is finished and stays there
    assert follower.finished
    np.testing.assert_allclose(positions[-1], mission[-1].position_ned_m, atol=1e-12)


def test_does_not_move_on_while_the_vehicle_is_outside_the_acceptance_radius():
    mission = (Waypoint((3.0, 0.0, 1.0), acceptance_radius_m=0.5, seq=0), Waypoint((3.0, 3.0, 1.0), seq=1))
    follower = WaypointFollower(mission, pose(0.0, 0.0, 1.0), 0.0, speed_m_s=SPEED_M_S, yaw_rate_rad_s=YAW_RATE_RAD_S)
    lagging = lambda where: where - np.array([0.6, 0.0, 0.0, 0.0, 0.0, 0.0])  # always 0.6 m short
    times, refs, reached = fly(follower, 0.0, 40.0, start=pose(0.0, 0.0, 1.0), eta_of=lagging)
    assert reached == [] and follower.index == 0 and not follower.finished
    np.testing.assert_allclose(refs[-1].eta[0:3], (3.0, 0.0, 1.0))
    # once the vehicle is within the radius (0.4 m short) it counts as reached
    close = lambda where: where - np.array([0.4, 0.0, 0.0, 0.0, 0.0, 0.0])
    _, _, reached = fly(follower, 40.0, 41.0, start=refs[-1].eta, eta_of=close)
    assert [seq for _, seq in reached] == [0]


def test_a_mission_needs_a_waypoint():
    with pytest.raises(ValueError):
        WaypointFollower((), pose(), 0.0, speed_m_s=SPEED_M_S, yaw_rate_rad_s=YAW_RATE_RAD_S)


def test_waypoint_without_heading_faces_along_the_track():
    follower = WaypointFollower((Waypoint((0.0, 5.0, 1.0)),), pose(0.0, 0.0, 1.0, yaw=0.0), 0.0, speed_m_s=SPEED_M_S, yaw_rate_rad_s=YAW_RATE_RAD_S)
    _, refs, _ = fly(follower, 0.0, 30.0, start=pose(0.0, 0.0, 1.0))
    assert refs[-1].eta[5] == pytest.approx(math.pi / 2, abs=1e-6)
