"""The follower's reference: the slot placed on the dead-reckoned leader (against the
geometry worked by hand and against finite differences of itself), and the hold / rejoin
sequence when the leader's reports stop and come back."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.failsafes import Severity
from autopilot.formation import HOLDING, IN_SLOT, JOINING, REJOINING, WAITING, FormationReference, FormationSpec, LeaderReport, slot_reference


def test_slot_geometry_by_hand():
    # leader heading east at (10, 5, 3): 4 m behind it is 4 m west, 3 m to its left is 3 m north
    report = LeaderReport(2.0, np.array([10.0, 5.0, 3.0]), np.zeros(3), math.pi / 2)
    ref = slot_reference(report, 0.0, np.array([-4.0, -3.0, 0.5]), 2.0)
    np.testing.assert_allclose(ref.eta[0:3], [13.0, 1.0, 3.5], atol=1e-12)
    assert ref.eta[5] == pytest.approx(math.pi / 2)
    np.testing.assert_allclose(ref.eta_dot, 0.0, atol=1e-12)
    # dead reckoning: 1.5 s later at 0.4 m/s north, 0.1 m/s down
    moving = LeaderReport(2.0, np.array([10.0, 5.0, 3.0]), np.array([0.4, 0.0, 0.1]), 0.0)
    ref = slot_reference(moving, 0.0, np.array([-4.0, 3.0, 0.0]), 3.5)
    np.testing.assert_allclose(ref.eta[0:3], [10.0 + 0.6 - 4.0, 8.0, 3.15], atol=1e-12)


def test_slot_derivatives_match_finite_differences():
    report = LeaderReport(0.0, np.array([1.0, 2.0, 3.0]), np.array([0.3, -0.2, 0.05]), 0.4)
    slot = np.array([-4.0, 3.0, 0.0])
    r = 0.15
    h = 1e-5
    for t in (0.3, 1.7, 4.0):
        before, mid, after = (slot_reference(report, r, slot, t + d) for d in (-h, 0.0, h))
        np.testing.assert_allclose((after.eta - before.eta) / (2 * h), mid.eta_dot, atol=1e-7)
        np.testing.assert_allclose((after.eta_dot - before.eta_dot) / (2 * h), mid.eta_ddot, atol=1e-7)
        # the slot keeps its distance from the leader while the formation turns
        leader = report.position_ned_m + report.velocity_ned_m_s * t
        assert np.linalg.norm(mid.eta[0:2] - leader[0:2]) == pytest.approx(5.0)


def _report(t: float) -> LeaderReport:
    """A leader going north at 0.5 m/s from the origin, at 3 m depth."""
    return LeaderReport(t, np.array([0.5 * t, 0.0, 3.0]), np.array([0.5, 0.0, 0.0]), 0.0)


def test_hold_announce_and_rejoin():
    spec = FormationSpec(np.array([-4.0, -3.0, 0.0]), timeout_s=3.0, rejoin_s=5.0, rejoin_speed_m_s=0.3)
    ref = FormationReference(spec)
    own = np.array([-4.0, -3.0, 1.0, 0.0, 0.0, 0.0])
    said: dict[float, list] = {}
    states = {}
    samples = {}
    heard_until, back_at = 20.0, 30.0  # the leader is silent from 20 s to 30 s
    for k in range(0, 7001):
        t = round(k * 0.01, 2)
        if t > 0 and abs(t - round(t)) < 1e-9 and (t <= heard_until or t >= back_at):
            ref.heard(_report(t - 0.3))  # reports arrive 0.3 s old, once a second
        out = ref.at(t, own)
        if out:
            said[t] = out
        states[t] = ref.state
        samples[t] = ref.sample(123.0)  # AUTO's mode time is not used
    assert states[0.0] == WAITING and states[1.0] == JOINING and states[15.0] == IN_SLOT  # 2 m to go down: 12.5 s at 0.3 m/s
    # the newest report is 19.7 s old at 22.7 s: the follower holds from the first cycle past it
    hold_t = min(t for t, s in states.items() if s == HOLDING)
    assert hold_t == pytest.approx(heard_until - 0.3 + 3.0 + 0.01)
    assert said[hold_t] == [(Severity.WARNING, "Formation: leader silent 3.0 s, holding position")]
    held = samples[hold_t].eta
    np.testing.assert_allclose(held, samples[round(hold_t - 0.01, 2)].eta, atol=0.01)  # it holds where its reference was
    for t in np.arange(hold_t, back_at, 0.5):
        np.testing.assert_array_equal(samples[round(t, 2)].eta, held)
        np.testing.assert_array_equal(samples[round(t, 2)].eta_dot, 0.0)
    assert states[back_at] == REJOINING
    assert said[back_at] == [(Severity.NOTICE, "Formation: leader heard again, rejoining the slot")]
    # the blend starts where the hold is; it lasts long enough to close the gap at 0.3 m/s over the slot's speed
    np.testing.assert_allclose(samples[back_at].eta, held, atol=1e-12)
    gap0 = held - slot_reference(_report(back_at - 0.3), 0.0, spec.slot_m, back_at).eta
    duration = max(spec.rejoin_s, 1.875 * np.linalg.norm(gap0[0:3]) / spec.rejoin_speed_m_s)
    assert duration > spec.rejoin_s  # the leader went 5 m on: the gap sets the time here
    end = round(math.ceil((back_at + duration) / 0.01 - 1e-6) * 0.01, 2)
    assert states[round(end - 0.01, 2)] == REJOINING and states[end] == IN_SLOT and said[end] == [(Severity.INFO, "Formation: in the slot")]
    closing = []
    for t0 in np.arange(back_at, end - 0.01, 0.13):
        t0 = round(t0, 2)
        a, b = samples[t0], samples[round(t0 + 0.01, 2)]
        slot = slot_reference(_report(math.floor(t0) - 0.3), 0.0, spec.slot_m, t0)
        closing.append(np.linalg.norm(a.eta_dot[0:3] - slot.eta_dot[0:3]))
        # its velocity is the derivative of its pose (trapezoid rule over one step, exact to O(dt^2))
        np.testing.assert_allclose((b.eta - a.eta) / 0.01, (a.eta_dot + b.eta_dot) / 2, atol=2e-4)
        np.testing.assert_allclose((b.eta_dot - a.eta_dot) / 0.01, (a.eta_ddot + b.eta_ddot) / 2, atol=2e-3)
    assert max(closing) <= spec.rejoin_speed_m_s + 1e-9 and max(closing) > 0.95 * spec.rejoin_speed_m_s
    slot = slot_reference(_report(math.floor(end) - 0.3), 0.0, spec.slot_m, end)
    np.testing.assert_allclose(samples[end].eta, slot.eta, atol=1e-12)


def test_stale_reports_are_counted_and_ignored():
    ref = FormationReference(FormationSpec(np.zeros(3)))
    ref.heard(_report(5.0))
    ref.heard(_report(4.0))
    ref.heard(_report(5.0))
    assert ref.reports == 1 and ref.stale_reports == 2 and ref.latest.t == 5.0
