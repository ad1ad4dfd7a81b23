"""Waypoints (autopilot.mission): normalised on construction, refused when not finite or out
of range, with errors that name the field."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.errors import ConfigError
from autopilot.mission import DEFAULT_ACCEPTANCE_RADIUS_M, Waypoint

PROPERTY = settings(max_examples=100, deadline=None, derandomize=True)
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


def test_defaults_keep_heading_and_use_the_default_radius():
    wp = Waypoint((1.0, 2.0, 3.0))
    assert wp.hold_s == 0.0 and wp.acceptance_radius_m == DEFAULT_ACCEPTANCE_RADIUS_M == 0.5
    assert wp.yaw_rad is None and wp.seq == 0
    assert wp.depth_m == 3.0


def test_inputs_are_normalised_to_plain_floats():
    wp = Waypoint(np.array([1, -2, 5]), hold_s=np.float32(2.5), acceptance_radius_m=1, yaw_rad=np.float64(0.25), seq=np.int64(4))
    assert wp.position_ned_m == (1.0, -2.0, 5.0) and isinstance(wp.position_ned_m, tuple)
    assert all(type(v) is float for v in (*wp.position_ned_m, wp.hold_s, wp.acceptance_radius_m, wp.yaw_rad))
    assert type(wp.seq) is int and wp.seq == 4


def test_frozen():
    wp = Waypoint((0.0, 0.0, 1.0))
    with pytest.raises(dataclasses.FrozenInstanceError):
        wp.hold_s = 3.0  # type: ignore[misc]


@pytest.mark.parametrize(
    "kwargs, key",
    [
        ({"position_ned_m": (0.0, math.nan, 1.0)}, "position_ned_m[1]"),
        ({"position_ned_m": (0.0, 0.0, math.inf)}, "position_ned_m[2]"),
        ({"position_ned_m": (0.0, 1.0)}, "position_ned_m"),
        ({"position_ned_m": 5.0}, "position_ned_m"),
        ({"position_ned_m": (0.0, "1", 2.0)}, "position_ned_m[1]"),
        ({"hold_s": -0.1}, "hold_s"),
        ({"hold_s": math.nan}, "hold_s"),
        ({"acceptance_radius_m": 0.0}, "acceptance_radius_m"),
        ({"acceptance_radius_m": -1.0}, "acceptance_radius_m"),
        ({"acceptance_radius_m": math.inf}, "acceptance_radius_m"),
        ({"yaw_rad": math.nan}, "yaw_rad"),
        ({"seq": -1}, "seq"),
        ({"seq": 1.0}, "seq"),
        ({"seq": True}, "seq"),
    ],
)
def test_bad_values_are_refused_by_name(kwargs, key):
    args = {"position_ned_m": (1.0, 2.0, 3.0)} | kwargs
    with pytest.raises(ConfigError) as info:
        Waypoint(**args)
    assert info.value.key == key
    assert isinstance(info.value, ValueError)


@PROPERTY
@given(position=st.tuples(finite, finite, finite), hold=finite.filter(lambda v: v >= 0), yaw=st.none() | finite)
def test_any_finite_waypoint_is_kept_exactly(position, hold, yaw):
    wp = Waypoint(position, hold_s=hold, yaw_rad=yaw)
    assert wp.position_ned_m == position and wp.hold_s == hold and wp.yaw_rad == yaw
    assert wp == Waypoint(list(position), hold_s=hold, yaw_rad=yaw)  # equal by value, hashable
    assert hash(wp) == hash(Waypoint(position, hold_s=hold, yaw_rad=yaw))
