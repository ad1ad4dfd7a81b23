"""The actuator chain: the autopilot's command codec (autopilot.allocation.commands), the
plant's thrusters (sitl.thrusters.ThrusterBank: curve, wiring, first-order lag) and the
closed loop flown through them (sitl.runner.run_closed_loop, actuators mode "thrusters")."""

from __future__ import annotations

import copy
import dataclasses
import math
import tomllib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from autopilot.allocation import ThrusterLayout
from autopilot.allocation.commands import CommandCodec
from autopilot.errors import ConfigError
from autopilot.model import vehicle_from_config
from autopilot.model.thrust_curve import ThrustCurve
from autopilot.configfiles import PROJECT_CONFIGS, load_curve, load_vehicle
from sitl.runner import run_closed_loop
from sitl.scenario import scenario_from_config
from sitl.thrusters import ThrusterBank, ThrusterError

PROPERTY = settings(max_examples=150, deadline=None)
G = 9.80665
CURVE = load_curve("t200-16v")
HEAVY = load_vehicle("bluerov2-heavy")
F_MAX, F_MIN = 5.25 * G, -4.07 * G


def _layout(reversed_mask=None, **changes) -> ThrusterLayout:
    specs = list(HEAVY.thrusters)
    if reversed_mask is not None:
        specs = [dataclasses.replace(s, reversed=bool(r)) for s, r in zip(specs, reversed_mask)]
    if changes:
        specs = [dataclasses.replace(s, **changes) for s in specs]
    return ThrusterLayout.from_specs(specs)


def _table_thrust(pwm_us) -> np.ndarray:
    """Steady thrust (N) read straight from the curve file's points, by np.interp."""
    with (PROJECT_CONFIGS / "thrusters" / "t200-16v.toml").open("rb") as fh:
        points = np.array(tomllib.load(fh)["points"], dtype=float)
    return np.interp(pwm_us, points[:, 0], points[:, 1] * G)


# ---------------------------------------------------------------------------------------
# The command codec


def test_a_step_becomes_a_ramp_of_slew_times_dt():
    layout = _layout()
    codec = CommandCodec(layout, slew_rate_n_per_s=400.0)
    memory = codec.initial_memory()
    np.testing.assert_array_equal(memory, np.zeros(8))
    demand = np.full(8, 1000.0)  # far beyond full thrust
    for k in range(1, 20):
        commands, memory = codec.encode(demand, 0.01, memory)
        expected = min(4.0 * k, F_MAX)  # 400 N/s × 10 ms per call, then the limit
        np.testing.assert_allclose(commands.forces_n, expected, rtol=1e-12)
        np.testing.assert_array_equal(memory, commands.forces_n)
        np.testing.assert_allclose(_table_thrust(commands.pwm_us), expected, rtol=1e-9)
    assert commands.pwm_us[0] == 1900.0
    # and down to full reverse at 8 N per 20 ms call
    for k in range(1, 20):
        commands, memory = codec.encode(-demand, 0.02, memory)
        np.testing.assert_allclose(commands.forces_n, max(F_MAX - 8.0 * k, F_MIN), rtol=1e-12, atol=1e-12)
    assert commands.pwm_us[0] == 1100.0


def test_slew_rate_per_thruster_and_without_memory():
    layout = _layout()
    rates = np.array([100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0])
    codec = CommandCodec(layout, slew_rate_n_per_s=rates)
    commands, _ = codec.encode(np.full(8, 30.0), 0.01, np.zeros(8))
    np.testing.assert_allclose(commands.forces_n, np.minimum(rates * 0.01, 30.0))
    # no memory: no slew limit this time
    commands, _ = codec.encode(np.full(8, 30.0), 0.01)
    np.testing.assert_allclose(commands.forces_n, 30.0)
    # no slew rate: none ever
    commands, _ = CommandCodec(layout).encode(np.full(8, 30.0), 0.01, np.zeros(8))
    np.testing.assert_allclose(commands.forces_n, 30.0)


@pytest.mark.parametrize("rate", [0.0, -1.0, np.nan])
def test_bad_slew_rates_are_refused(rate):
    with pytest.raises(ConfigError, match="slew"):
        CommandCodec(_layout(), slew_rate_n_per_s=rate)


def test_range_limits_and_units():
    """Forces and PWM µs: the core's units (the wire units are the drivers' codecs',
    tests/drivers/test_wire_units.py)."""
    codec = CommandCodec(_layout())
    commands, _ = codec.encode(np.array([1e3, -1e3, F_MAX, F_MIN, 0.0, 1e-9, -1e-9, 20.0]), 0.01)
    np.testing.assert_allclose(commands.forces_n[:4], [F_MAX, F_MIN, F_MAX, F_MIN], rtol=1e-12)
    np.testing.assert_array_equal(commands.pwm_us[:5], [1900.0, 1100.0, 1900.0, 1100.0, 1500.0])
    assert commands.pwm_us[5] >= 1528.0 and commands.pwm_us[6] <= 1472.0  # tiny forces jump the dead band


def test_a_layout_limit_below_the_curve_limits_the_command():
    layout = _layout(max_forward_n=30.0, max_reverse_n=20.0)
    commands, _ = CommandCodec(layout).encode(np.full(8, 100.0), 0.01)
    np.testing.assert_allclose(commands.forces_n, 30.0)
    np.testing.assert_allclose(_table_thrust(commands.pwm_us), 30.0, rtol=1e-9)
    assert np.all(commands.pwm_us < 1900.0)
    commands, _ = CommandCodec(layout).encode(np.full(8, -100.0), 0.01)
    np.testing.assert_allclose(commands.forces_n, -20.0)


def test_nan_force_is_commanded_neutral():
    codec = CommandCodec(_layout(), slew_rate_n_per_s=400.0)
    commands, _ = codec.encode(np.full(8, np.nan), 0.01, np.zeros(8))
    np.testing.assert_array_equal(commands.pwm_us, 1500.0)


def test_codec_needs_curves():
    layout = ThrusterLayout.from_specs([dataclasses.replace(s, curve=None) for s in HEAVY.thrusters])
    with pytest.raises(ConfigError, match="curve"):
        CommandCodec(layout)
    with pytest.raises(ThrusterError, match="curve"):
        ThrusterBank(layout)


def test_neutral_commands():
    commands = CommandCodec(_layout()).neutral_commands()
    np.testing.assert_array_equal(commands.pwm_us, 1500.0)


def test_reversed_wiring_mirrors_about_neutral():
    mask = [False, True] * 4
    normal = CommandCodec(_layout())
    mirrored = CommandCodec(_layout(reversed_mask=mask))
    rng = np.random.default_rng(6)
    for _ in range(20):
        f = rng.uniform(F_MIN, F_MAX, size=8)
        a, _ = normal.encode(f, 0.01)
        b, _ = mirrored.encode(f, 0.01)
        np.testing.assert_array_equal(a.forces_n, b.forces_n)
        flip = np.array(mask)
        np.testing.assert_allclose(b.pwm_us[flip], 3000.0 - a.pwm_us[flip], atol=1e-9)
        np.testing.assert_array_equal(b.pwm_us[~flip], a.pwm_us[~flip])
    full, _ = mirrored.encode(np.full(8, F_MAX), 0.01)
    np.testing.assert_array_equal(full.pwm_us, [1900.0, 1100.0] * 4)


@PROPERTY
@given(
    fractions=st.lists(st.floats(0.0, 1.0), min_size=8, max_size=8),
    mask=st.lists(st.booleans(), min_size=8, max_size=8),
)
def test_force_codec_bank_round_trip_for_normal_and_reversed_wiring(fractions, mask):
    layout = _layout(reversed_mask=mask)
    f = F_MIN + np.array(fractions) * (F_MAX - F_MIN)
    commands, _ = CommandCodec(layout).encode(f, 0.01)
    assert np.all((commands.pwm_us >= 1100.0) & (commands.pwm_us <= 1900.0))
    steady = ThrusterBank(layout).steady_thrust(commands.pwm_us)
    np.testing.assert_allclose(steady, f, rtol=1e-9, atol=1e-9)


def test_reversed_from_a_vehicle_file():
    raw = {
        "name": "two",
        "rigid_body": {"mass_kg": 10.0, "inertia_kg_m2": [1.0, 1.0, 1.0]},
        "added_mass": {"diagonal": [0.0] * 6},
        "damping": {"linear": [1.0] * 6, "quadratic": [0.0] * 6},
        "restoring": {"buoyancy_n": 98.0},
        "thrusters": [
            {"name": "a", "position_body_m": [0, -0.2, 0], "axis_body": [1, 0, 0], "curve": "t200-16v", "channel": 1},
            {"name": "b", "position_body_m": [0, 0.2, 0], "axis_body": [1, 0, 0], "curve": "t200-16v", "channel": 2, "reversed": True},
        ],
    }
    layout = ThrusterLayout.from_specs(vehicle_from_config(copy.deepcopy(raw), source="two.toml", curves={"t200-16v": CURVE}).thrusters)
    assert [t.reversed for t in layout.thrusters] == [False, True]
    commands, _ = CommandCodec(layout).encode(np.array([20.0, 20.0]), 0.01)
    assert commands.pwm_us[0] > 1528.0 and commands.pwm_us[1] < 1472.0
    assert commands.pwm_us[0] + commands.pwm_us[1] == pytest.approx(3000.0)
    np.testing.assert_allclose(ThrusterBank(layout).steady_thrust(commands.pwm_us), 20.0, rtol=1e-9)


# ---------------------------------------------------------------------------------------
# The plant's thrusters


def test_held_step_follows_the_first_order_lag():
    layout = _layout()
    bank = ThrusterBank(layout)
    T, dt = 0.1, 0.01
    pwm = np.array([1700.0, 1300.0, 1900.0, 1100.0, 1500.0, 1530.0, 1470.0, 1650.0])
    f_ss = _table_thrust(pwm)
    assert f_ss[4] == 0.0 and f_ss[2] == pytest.approx(F_MAX)
    for k in range(1, 61):
        wrench = bank.step(pwm, dt)
        t1, t0 = k * dt, (k - 1) * dt
        np.testing.assert_allclose(bank.thrust_n, f_ss * (1.0 - math.exp(-t1 / T)), rtol=1e-12, atol=1e-12)
        # the wrench is B times the mean thrust over the step: (1/dt) ∫ f_ss (1 - e^{-t/T}) dt
        mean = np.array([quad(lambda t, f=f: f * (1.0 - math.exp(-t / T)), t0, t1, epsabs=1e-13)[0] / dt for f in f_ss])
        np.testing.assert_allclose(wrench, layout.B @ mean, rtol=1e-9, atol=1e-10)
    # five time constants on: within 1 % of the steady thrust, and below it
    assert np.all(np.abs(bank.thrust_n - f_ss) <= 0.01 * np.abs(f_ss) + 1e-12)
    assert np.all(np.abs(bank.thrust_n) <= np.abs(f_ss))


def test_a_new_command_starts_from_the_current_thrust():
    layout = _layout()
    bank = ThrusterBank(layout)
    T = 0.1
    up, down = np.full(8, 1800.0), np.full(8, 1200.0)
    for _ in range(10):
        bank.step(up, 0.01)
    f0 = bank.thrust_n.copy()
    f_down = _table_thrust(down)
    for k in range(1, 11):
        bank.step(down, 0.005)  # a different step size: the lag is exact whatever the step
        np.testing.assert_allclose(bank.thrust_n, f_down + (f0 - f_down) * math.exp(-k * 0.005 / T), rtol=1e-12)


def test_two_half_steps_equal_one_step():
    pwm = np.array([1700.0, 1300.0, 1900.0, 1100.0, 1500.0, 1530.0, 1470.0, 1650.0])
    a, b = ThrusterBank(_layout()), ThrusterBank(_layout())
    for _ in range(7):
        wa = a.step(pwm, 0.02)
        wb = 0.5 * (b.step(pwm, 0.01) + b.step(pwm, 0.01))
        np.testing.assert_allclose(a.thrust_n, b.thrust_n, rtol=1e-12)
        np.testing.assert_allclose(wa, wb, rtol=1e-10, atol=1e-12)


def test_per_thruster_time_constants_and_no_lag():
    specs = [dataclasses.replace(s, time_constant_s=tc) for s, tc in zip(HEAVY.thrusters, [0.0, 0.05, 0.1, 0.2, 0.4, 0.8, 1.6, 3.2])]
    layout = ThrusterLayout.from_specs(specs)
    bank = ThrusterBank(layout)
    pwm = np.full(8, 1750.0)
    f_ss = _table_thrust(pwm)
    wrench = bank.step(pwm, 0.01)
    tc = np.array([t.time_constant_s for t in specs])
    expected = np.where(tc > 0, f_ss * (1 - np.exp(-0.01 / np.where(tc > 0, tc, 1.0))), f_ss)
    np.testing.assert_allclose(bank.thrust_n, expected, rtol=1e-12)
    assert bank.thrust_n[0] == pytest.approx(f_ss[0])  # no lag: the steady thrust at once
    mean0 = f_ss[0]
    mean = np.where(tc > 0, f_ss - f_ss * np.where(tc > 0, tc, 1.0) / 0.01 * (1 - np.exp(-0.01 / np.where(tc > 0, tc, 1.0))), mean0)
    np.testing.assert_allclose(wrench, layout.B @ mean, rtol=1e-10, atol=1e-12)


def test_saturation_at_the_curve_ends_and_reversed_wiring():
    layout = _layout(reversed_mask=[False, True] * 4, time_constant_s=0.0)
    bank = ThrusterBank(layout)
    wire = np.array([2500.0, 2500.0, 500.0, 500.0, 1900.0, 1100.0, 1500.0, 1490.0])
    bank.step(wire, 0.01)
    np.testing.assert_allclose(bank.thrust_n, [F_MAX, F_MIN, F_MIN, F_MAX, F_MAX, F_MAX, 0.0, 0.0], rtol=1e-12)


@pytest.mark.parametrize(
    "pwm",
    [np.full(8, np.nan), np.r_[np.full(7, 1500.0), np.nan], np.r_[np.full(7, 1500.0), np.inf], np.full(7, 1500.0), np.full(9, 1500.0), np.full((8, 1), 1500.0)],
)
def test_bad_commands_raise_thruster_error(pwm):
    bank = ThrusterBank(_layout())
    before = bank.thrust_n.copy()
    with pytest.raises(ThrusterError) as info:
        bank.step(pwm, 0.01)
    assert isinstance(info.value, ValueError)
    np.testing.assert_array_equal(bank.thrust_n, before)


def test_a_curve_per_thruster():
    # two curves: the shipped one and a linear ±20 N one; each thruster follows its own
    linear = ThrustCurve.from_points("linear", [1100, 1300, 1500, 1700, 1900], [-20.0, -10.0, 0.0, 10.0, 20.0])
    specs = [dataclasses.replace(s, curve=linear if i % 2 else s.curve, max_forward_n=20.0 if i % 2 else s.max_forward_n,
                                 max_reverse_n=20.0 if i % 2 else s.max_reverse_n) for i, s in enumerate(HEAVY.thrusters)]
    layout = ThrusterLayout.from_specs(specs)
    f = np.array([15.0, 15.0, -15.0, -15.0, 40.0, 20.0, -5.0, -5.0])
    commands, _ = CommandCodec(layout).encode(f, 0.01)
    np.testing.assert_allclose(commands.pwm_us[1::2], 1500.0 + np.array([15.0, -15.0, 20.0, -5.0]) * 20.0)
    np.testing.assert_allclose(ThrusterBank(layout).steady_thrust(commands.pwm_us), f, rtol=1e-9)


# ---------------------------------------------------------------------------------------
# The closed loop through the thrusters


def _scenario(reference: dict, duration_s: float, allocator: str):
    raw = {
        "name": "thrusters-test",
        "duration_s": duration_s,
        "step_s": 0.01,
        "plant": {"vehicle": "bluerov2-heavy", "fidelity": "full"},
        "reference": reference,
        "control": {
            "laws": ["computed-torque"],
            "axes": ["x", "y", "z", "phi", "theta", "psi"],
            "natural_frequency_rad_s": [1.0, 1.0, 1.0, 4.0, 4.0, 1.0],
            "damping_ratio": 1.0,
        },
        "actuators": {"mode": "thrusters", "allocator": allocator, "slew_rate_n_per_s": 400.0},
        "estimation": {"mode": "truth"},  # the bounds below are of the actuator chain alone
    }
    # the source sits in configs/scenarios so that the vehicle name resolves beside it
    return scenario_from_config(raw, source=str(PROJECT_CONFIGS / "scenarios" / "test.toml"))


def _errors(result) -> np.ndarray:
    error = result.eta_ned - result.eta_d_ned
    error[:, 3:] = (error[:, 3:] + math.pi) % (2 * math.pi) - math.pi
    return error


def _check_actuation(result):
    record = result.thrusters
    assert record is not None and result.actuators == "thrusters"
    assert record.commanded_n.shape == (result.t.size, 8)
    assert np.all(record.commanded_n <= record.f_max) and np.all(record.commanded_n >= record.f_min)
    assert np.all((record.pwm_us >= 1100.0) & (record.pwm_us <= 1900.0))
    assert np.all(record.thrust_n <= record.f_max + 1e-9) and np.all(record.thrust_n >= record.f_min - 1e-9)
    assert np.all(np.isfinite(result.eta_ned)) and np.all(np.isfinite(result.applied))


@pytest.mark.parametrize("allocator", ["priority", "pseudo-inverse"])
def test_setpoint_a_few_metres_away_converges_through_the_thrusters(allocator):
    reference = {"kind": "setpoint", "position_ned_m": [3.0, -2.0, 2.0], "attitude_deg": [0.0, 0.0, 30.0]}
    result = run_closed_loop(_scenario(reference, 30.0, allocator), "computed-torque")
    _check_actuation(result)
    # the 3.6 m step asks for more than the thrusters give at first: the limits are exercised
    assert result.thrusters.saturated.any()
    assert np.isclose(np.abs(result.thrusters.commanded_n), np.maximum(-result.thrusters.f_min, result.thrusters.f_max)).any()
    error = _errors(result)
    late = result.t >= 20.0
    # measured: |error| after 20 s below 1.5e-6 m and 4e-7 rad with both allocators
    assert np.abs(error[late, 0:3]).max() < 1e-4
    assert np.abs(error[late, 3:6]).max() < 1e-4
    np.testing.assert_allclose(result.eta_ned[-1], [3.0, -2.0, 2.0, 0.0, 0.0, math.radians(30.0)], atol=1e-5)
    if allocator == "priority":
        # roll and pitch ranked first stay within a few degrees (measured 4.8 and 7.0 deg);
        # the clipped pseudo-inverse lets the roll go past 60 deg on the same step
        assert np.abs(result.eta_ned[:, 3:5]).max() < math.radians(10.0)


def test_slow_circle_is_tracked_through_the_thrusters():
    # seed path 1 scaled down: radius 2 m at 1/(10 s): 0.2 m/s, within a BlueROV2's reach
    reference = {"kind": "seed-path1", "radius_m": 2.0, "time_scale_s": 10.0, "depth_m": 2.0, "heading_deg": 90.0}
    result = run_closed_loop(_scenario(reference, 40.0, "priority"), "computed-torque")
    _check_actuation(result)
    speed = np.linalg.norm(result.eta_dot_d_ned[:, 0:2], axis=1)
    np.testing.assert_allclose(speed, 0.2, rtol=1e-9)
    error = _errors(result)
    late = result.t >= 25.0
    # measured after 25 s: 4.3 mm in x, 4.1 mm in y (the thrusters' 0.1 s lag, which the
    # computed-torque law does not model), < 1e-9 m in z, 5.2e-4 rad in heading
    assert np.abs(error[late, 0:2]).max() < 0.01
    assert np.abs(error[late, 2]).max() < 1e-3
    assert np.abs(error[late, 3:5]).max() < 1e-3
    assert np.abs(error[late, 5]).max() < 2e-3
    # late in the run nothing saturates: the demand is feasible
    assert not result.thrusters.saturated[late].any()


@pytest.mark.parametrize("scenario", ["seed-path1-t200", "bluerov2-heavy-survey"])
def test_the_compiled_step_is_the_readable_one_bit_for_bit(scenario):
    """Random commands (beyond the curve's ends too), reversed thrusters, per-thruster time
    constants and curves, changing step sizes: the compiled step gives the readable step's
    thrust and wrench to the bit."""
    from sitl.scenario import load_scenario

    specs = list(load_scenario(scenario).vehicle.thrusters)
    rng = np.random.default_rng(11)
    specs = [dataclasses.replace(s, reversed=bool(rng.integers(2)), time_constant_s=float(rng.choice([0.0, 0.05, 0.1, 0.3]))) for s in specs]
    specs[0] = dataclasses.replace(specs[0], curve=dataclasses.replace(specs[0].curve, thrust_n=specs[0].curve.thrust_n * 0.9))
    layout = ThrusterLayout.from_specs(specs)
    fast, readable = ThrusterBank(layout), ThrusterBank(layout, compiled=False)
    assert len(set(id(c) for c in fast.curves)) == 2  # one thruster on a curve of its own
    for k in range(2000):
        pwm = rng.uniform(900.0, 2100.0, layout.n) if k % 3 else np.full(layout.n, 1500.0) + rng.normal(0.0, 30.0, layout.n)
        dt = 0.01 if k % 50 else 0.0025
        w_fast, w_readable = fast.step(pwm, dt), readable.step(pwm, dt)
        assert w_fast.tobytes() == w_readable.tobytes(), k
        assert fast.thrust_n.tobytes() == readable.thrust_n.tobytes(), k
    assert np.abs(fast.thrust_n).max() > 1.0
