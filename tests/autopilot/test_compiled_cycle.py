"""The compiled cycle (autopilot/compiled_cycle.py) is the readable cycle's twin.

Two autopilots built alike, one forced onto the readable path, fly side by side on one
simulated vehicle: each period both get the same sensor samples, and every output of every
period (estimate, covariance, reference, wrenches, forces, pulses, saturation, mode, events)
must be the same bit for bit, which is what the golden replays need as well: the pilot then
flies the compiled path everywhere. The flights: a whole seed path 1 run through six T200
on the EKF, the whole BlueROV2 Heavy survey mission, PD on the Heavy's path 1 (the priority
allocator saturating), a 400 Hz flight, and flights that leave the compiled path's cover
(a failsafe, a mode without a law, a law with memory) and come back. On both paths the cycle's ``answer`` is told the
commands once per period, and they are the output's; the compiled path tells it before the
period's output is made (before the filter's accounting), the readable one after.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from autopilot.estimation import AttitudeSample, DvlSample, EstimatorError, GyroSample, ImuSample, PressureSample, UsblSample
from autopilot.loop import Mode
from sitl.scenario import load_scenario
from sitl.vehicle_sim import SimulatedVehicle, build_autopilot


def _outputs(out) -> np.ndarray:
    """Every number of a CycleOutput in one vector (for one comparison per period)."""
    e, r, c = out.estimate, out.reference, out.commands
    return np.concatenate((
        out.state.eta_ned, out.state.nu_body, e.horizon_x, e.P.ravel(), r.eta, r.eta_dot, r.eta_ddot, out.tau_body,
        out.tau_commanded, c.forces_n, c.pwm_us, out.saturated, [e.t, e.horizon_t, e.health],
    ))


def _same(a, b, where: str) -> None:
    """Every output of two CycleOutputs equal, bit for bit (NaN equal to NaN)."""
    assert (a.t, a.mode, a.armed, a.events, a.reached) == (b.t, b.mode, b.armed, b.events, b.reached), where
    if np.array_equal(_outputs(a), _outputs(b), equal_nan=True):
        return
    pairs = {
        "eta": (a.state.eta_ned, b.state.eta_ned),
        "nu": (a.state.nu_body, b.state.nu_body),
        "horizon_x": (a.estimate.horizon_x, b.estimate.horizon_x),
        "P": (a.estimate.P, b.estimate.P),
        "eta_d": (a.reference.eta, b.reference.eta),
        "eta_dot_d": (a.reference.eta_dot, b.reference.eta_dot),
        "eta_ddot_d": (a.reference.eta_ddot, b.reference.eta_ddot),
        "tau_body": (a.tau_body, b.tau_body),
        "tau_commanded": (a.tau_commanded, b.tau_commanded),
        "forces": (a.commands.forces_n, b.commands.forces_n),
        "pwm": (a.commands.pwm_us, b.commands.pwm_us),
        "saturated": (a.saturated, b.saturated),
    }
    for name, (x, y) in pairs.items():
        assert np.array_equal(x, y, equal_nan=True), f"{name} differs {where}: max |diff| {np.nanmax(np.abs(np.asarray(x, float) - y))}"
    assert (a.estimate.t, a.estimate.horizon_t, a.estimate.health) == (b.estimate.t, b.estimate.horizon_t, b.estimate.health), where


def _same_inputs(a, b, where: str) -> None:
    """The two filters' recorded inputs (times and wrenches from the horizon on) and their
    actuators' lag state equal, bit for bit: the compiled cycle records its period's input
    inside its compiled call, the readable one through ``set_input``."""
    assert a._in_hi - a._in_lo == b._in_hi - b._in_lo, f"inputs recorded differ {where}"
    assert np.array_equal(a._in_t[a._in_lo : a._in_hi], b._in_t[b._in_lo : b._in_hi]), f"input times differ {where}"
    assert np.array_equal(a._in_tau[a._in_lo : a._in_hi], b._in_tau[b._in_lo : b._in_hi]), f"input wrenches differ {where}"
    assert np.array_equal(a._lag, b._lag), f"the lag's state differs {where}"


def side_by_side(scenario, law: str, *, keep=lambda sample, t: True, before_cycle=None, alter=None):
    """Fly ``scenario`` with both paths; returns (readable, compiled, paths of the compiled one).
    ``keep(sample, t)`` picks the samples both get, ``alter(sample, t)`` stands in for each;
    ``before_cycle(k, t, autopilot)`` acts on each autopilot alike before its cycle."""
    vehicle = SimulatedVehicle(scenario)
    readable = build_autopilot(scenario, law)
    readable.cycle_path = "readable"
    compiled = build_autopilot(scenario, law)
    assert compiled.cycle_path == "compiled"
    paths = []
    saturated = 0
    for k in range(scenario.steps + 1):
        now = vehicle.t
        samples = [s for s in vehicle.sense() if keep(s, now)]
        if alter is not None:
            samples = [alter(s, now) for s in samples]
        outs = []
        for autopilot in (readable, compiled):
            if before_cycle is not None:
                before_cycle(k, now, autopilot)
            autopilot.push(samples, now)
            answers = []
            before = autopilot.last

            def answer(pwm_us, armed, autopilot=autopilot, answers=answers, before=before):
                answers.append((None if pwm_us is None else pwm_us.copy(), armed, autopilot.last is before))

            outs.append(autopilot.cycle(now, answer=answer))
            assert len(answers) == 1, f"answered {len(answers)} times at t = {now:.4f} s"
            # the compiled path answers before the period's output is made
            assert answers[0][2] == (autopilot.last_path == "compiled"), f"at t = {now:.4f} s on the {autopilot.last_path} path"
            assert np.array_equal(answers[0][0], outs[-1].commands.pwm_us, equal_nan=True) and answers[0][1] == outs[-1].armed
        assert readable.last_path == "readable"
        paths.append(compiled.last_path)
        saturated += int(outs[1].saturated.any())
        _same(outs[0], outs[1], f"at t = {now:.4f} s (compiled path: {compiled.last_path})")
        _same_inputs(readable.navigation, compiled.navigation, f"at t = {now:.4f} s (compiled path: {compiled.last_path})")
        if k < scenario.steps:
            vehicle.advance(vehicle.actuate(pwm_wire_us=outs[1].commands.pwm_us))
    assert readable.events == compiled.events
    assert readable.mission_current == compiled.mission_current
    assert readable.navigation.report() == compiled.navigation.report()
    for name, counters in readable.navigation.counters.items():
        assert np.array_equal(counters.nis, compiled.navigation.counters[name].nis, equal_nan=True), name
    compiled.saturated_periods = saturated
    return readable, compiled, paths


def test_a_whole_seed_path_run_through_t200_on_the_ekf_is_the_same_on_both_paths():
    scenario = load_scenario("seed-path1-t200")
    assert scenario.estimation.mode == "ekf" and scenario.autopilot.actuators.allocator == "priority"
    readable, compiled, paths = side_by_side(scenario, "computed-torque")
    # every period but the mode's first goes through the compiled call
    assert paths[0] == "readable" and paths[1:].count("compiled") == len(paths) - 1
    fused = sum(c["fused"] for c in compiled.navigation.report().values())
    assert fused > 5000  # the filter fused all along: the equality covers its updates


def test_the_whole_survey_mission_is_the_same_on_both_paths():
    scenario = load_scenario("bluerov2-heavy-survey")
    readable, compiled, paths = side_by_side(scenario, "computed-torque")
    reached = [e.text for e in compiled.events if e.text.startswith("Reached waypoint")]
    assert len(reached) == len(scenario.mission)  # every waypoint, each on the readable path
    assert paths.count("readable") >= 1 + len(scenario.mission)
    # AUTO waits on the readable path until the estimate places the vehicle (a few USBL
    # fixes), then flies the mission on the compiled one
    started = paths.index("compiled")
    assert 0 < started < 10.0 / scenario.step_s
    assert paths[started:].count("compiled") > 0.99 * len(paths[started:])


def test_the_survey_with_the_force_bias_states_is_the_same_on_both_paths():
    # the filter's whole state (15, with the bias) and covariance, every period, bit for bit
    scenario = dataclasses.replace(load_scenario("bluerov2-heavy-survey"), duration_s=30.0)
    est = scenario.estimation
    biased = dataclasses.replace(est.filter, force_bias_psd=np.array([4.0, 4.0, 1.0]), force_bias_initial_sigma=np.array([10.0, 10.0, 20.0]))
    scenario = dataclasses.replace(scenario, estimation=dataclasses.replace(est, filter=biased))
    states = {"readable": [], "compiled": []}

    def before_cycle(k, t, autopilot):
        nav = autopilot.navigation
        states[autopilot.cycle_path].append(np.concatenate((nav.x, nav.P.ravel())))

    readable, compiled, paths = side_by_side(scenario, "computed-torque", before_cycle=before_cycle)
    assert compiled.navigation.x.shape == (15,)
    assert np.array_equal(np.array(states["readable"]), np.array(states["compiled"]))
    assert np.array_equal(readable.navigation.x, compiled.navigation.x)
    assert paths.count("compiled") > 0.6 * len(paths)  # AUTO waits a few seconds on the readable path
    # the model is exact: the bias is estimated (it moved) and stays near zero
    assert 1e-3 < np.max(np.abs(compiled.navigation.x[12:15])) < 1.0


def test_pd_on_the_heavy_with_its_allocator_saturating_is_the_same_on_both_paths():
    scenario = dataclasses.replace(load_scenario("bluerov2-heavy-path1"), duration_s=20.0)
    readable, compiled, paths = side_by_side(scenario, "pd")
    assert compiled.actuation.layout.n == 8
    assert paths.count("compiled") == len(paths) - 1
    assert compiled.saturated_periods > 100  # the priority allocator's QP ran, on both paths


def test_at_400_hz_the_paths_are_the_same():
    scenario = dataclasses.replace(load_scenario("seed-path1-t200"), step_s=0.0025, duration_s=5.0)
    _, _, paths = side_by_side(scenario, "computed-torque")
    assert paths.count("compiled") == len(paths) - 1


def test_a_failsafe_hands_the_period_to_the_readable_path_and_the_paths_stay_the_same():
    # the depth sensor falls silent at 3 s: depth goes stale, the filter unhealthy, the
    # failsafes trip and switch modes; both paths must do it in the same period
    scenario = dataclasses.replace(load_scenario("seed-path1-t200"), duration_s=6.0)
    keep = lambda sample, t: not (isinstance(sample, PressureSample) and t >= 3.0)  # noqa: E731
    readable, compiled, paths = side_by_side(scenario, "computed-torque", keep=keep)
    assert any(e.text.startswith("Failsafe") for e in compiled.events)
    assert compiled.mode != Mode.AUTO
    tripped = next(k for k, e in enumerate(paths) if k > 1 and e == "readable")
    assert 3.4 <= tripped * scenario.step_s <= 3.7  # the pressure timeout is 0.5 s
    assert paths[:tripped].count("readable") == 1


def test_a_lost_capability_the_mode_needs_hands_the_period_back_though_the_filter_is_healthy():
    # the AHRS, not required here, falls silent at 3 s: the estimate is only degraded, but
    # AUTO needs attitude; the compiled call must hand that period back (nothing recorded)
    # for the sensors failsafe to switch modes in the same period as the readable path
    scenario = dataclasses.replace(load_scenario("seed-path1-t200"), duration_s=6.0)
    est = scenario.estimation
    sensors = tuple(dataclasses.replace(s, required=False) if s.kind == "ahrs" else s for s in est.filter.sensors)
    scenario = dataclasses.replace(scenario, estimation=dataclasses.replace(est, filter=dataclasses.replace(est.filter, sensors=sensors)))
    keep = lambda sample, t: not (isinstance(sample, AttitudeSample) and t >= 3.0)  # noqa: E731
    readable, compiled, paths = side_by_side(scenario, "computed-torque", keep=keep)
    assert [e.text for e in compiled.events if e.text.startswith("Failsafe")] == ["Failsafe: no attitude for AUTO: MANUAL"]
    assert compiled.mode == Mode.MANUAL
    tripped = next(k for k, e in enumerate(paths) if k > 1 and e == "readable")
    assert 3.4 <= tripped * scenario.step_s <= 3.7  # the AHRS timeout is 0.5 s
    assert paths[:tripped].count("readable") == 1


def test_a_sensor_reset_after_its_gate_timeout_is_the_same_on_both_paths():
    # from 1 s the depth sensor reads 3 m deeper than the vehicle is, and the heading 0.6 rad
    # further: both are gated, then reset when their 2 s gate timeout passes; the estimate
    # jumps, the law answers it, and both paths must do it all alike
    scenario = dataclasses.replace(load_scenario("seed-path1-t200"), duration_s=6.0)
    est = scenario.estimation
    sensors = tuple(dataclasses.replace(s, gate_timeout_s=2.0) for s in est.filter.sensors)
    scenario = dataclasses.replace(scenario, estimation=dataclasses.replace(est, filter=dataclasses.replace(est.filter, sensors=sensors)))

    def alter(sample, t):
        if isinstance(sample, PressureSample) and sample.t >= 1.0:
            return dataclasses.replace(sample, pressure_pa=sample.pressure_pa + 1025.0 * 9.80665 * 3.0)
        if isinstance(sample, AttitudeSample) and sample.t >= 1.0:
            return dataclasses.replace(sample, rpy_rad=sample.rpy_rad + np.array([0.0, 0.0, 0.6]))
        return sample

    readable, compiled, paths = side_by_side(scenario, "computed-torque", alter=alter)
    report = compiled.navigation.report()
    assert report["pressure"]["reset"] == 1 and report["ahrs"]["reset"] == 1, report
    assert paths.count("compiled") == len(paths) - 1  # the resets happened in the compiled call
    assert report["pressure"]["fused"] > 50 and report["pressure"]["gated"] > 30


def test_outside_its_cover_the_loop_flies_the_readable_path_and_says_why():
    scenario = dataclasses.replace(load_scenario("seed-path1-t200"), duration_s=1.0)
    vehicle = SimulatedVehicle(scenario)
    autopilot = build_autopilot(scenario, "computed-torque")
    t = vehicle.t
    assert autopilot.compiled_cover(t) == "first cycle of AUTO"
    autopilot.push(vehicle.sense(), t)
    autopilot.cycle(t)
    assert autopilot.last_path == "readable"
    assert autopilot.compiled_cover(t + 0.01) is None
    assert autopilot.compiled_cover(t - 1.0) is not None  # time going back: the readable path raises
    with pytest.raises(EstimatorError):
        autopilot.cycle(t - 1.0)
    autopilot.set_mode(Mode.MANUAL)
    assert autopilot.compiled_cover(t + 0.01) == "no law in MANUAL"
    autopilot.cycle_path = "readable"
    assert autopilot.compiled_cover(t + 0.01) == "the readable path is forced"
    with pytest.raises(ValueError, match="cycle_path"):
        autopilot.cycle_path = "fast"


def test_mode_changes_disarming_and_a_change_of_law_keep_the_paths_the_same():
    scenario = dataclasses.replace(load_scenario("seed-path1-t200"), duration_s=8.0)
    script = {
        100: lambda a: a.set_mode(Mode.POSHOLD),
        200: lambda a: a.disarm(),  # disarmed in a law mode: still compiled, neutral commands
        260: lambda a: a.arm(force=True),
        300: lambda a: a.set_mode(Mode.MANUAL),
        350: lambda a: a.set_mode(Mode.SURFACE),
        450: lambda a: a.set_mode(Mode.GUIDED),
        460: lambda a: a.set_guided_target(np.array([1.0, 2.0, 5.0]), 0.5),
        600: lambda a: a.params.set("CTL_LAW", 1),  # PD from here on
    }

    def before_cycle(k, t, autopilot):
        if k in script:
            script[k](autopilot)

    readable, compiled, paths = side_by_side(scenario, "computed-torque", before_cycle=before_cycle)
    assert [p for p in paths[300:350]] == ["readable"] * 50  # MANUAL has no law
    assert paths[210:260].count("compiled") == 50  # disarmed in POSHOLD
    assert paths[-100:].count("compiled") == 100  # PD in GUIDED
    assert compiled.mode == Mode.GUIDED and compiled.law_name == "pd"


def _messy_stream(seed: int, n_periods: int, dt: float = 0.01):
    """Per period, seeded samples of every kind the filter takes, with what a bad link
    brings: NaN and infinite values and times, values out of range, a DVL without bottom
    lock, duplicates, samples older than the horizon, a clock far ahead, unknown sensors,
    values that are lists or float32 (which the rows do not carry as they are)."""
    rng = np.random.default_rng(seed)
    periods = []
    for k in range(n_periods):
        t = k * dt
        batch = []
        if k % 5 == 0:
            batch.append(PressureSample(t - 0.02, 101325.0 + 1025.0 * 9.80665 * (10.0 + 0.01 * rng.standard_normal())))
        if k % 2 == 0:
            batch.append(AttitudeSample(t - 0.01, np.array([0.0, 0.0, 0.3]) + 0.005 * rng.standard_normal(3)))
            batch.append(GyroSample(t - 0.01, 0.003 * rng.standard_normal(3)))
        if k % 12 == 0:
            batch.append(DvlSample(t - 0.05, 0.01 * rng.standard_normal(3), valid=bool(rng.random() > 0.2)))
        if k % 100 == 0:
            batch.append(UsblSample(t - 0.2, np.array([0.0, 0.0, 10.0]) + 0.4 * rng.standard_normal(3)))
        if k % 50 == 0:
            batch.append(ImuSample(t, np.array([0.0, 0.0, -9.8])))
        roll = rng.random()
        if roll < 0.05:
            batch.append(PressureSample(t, float("nan")))
        elif roll < 0.08:
            batch.append(AttitudeSample(t - 0.005, np.array([4.0, 0.0, 0.0])))  # roll beyond pi
        elif roll < 0.10:
            batch.append(GyroSample(float("inf"), np.zeros(3)))
        elif roll < 0.12 and batch:
            batch.append(batch[0])  # a duplicate
        elif roll < 0.14:
            batch.append(UsblSample(t - 5.0, np.array([0.0, 0.0, 10.0])))  # behind the horizon
        elif roll < 0.15:
            batch.append(GyroSample(t + 3.0, np.zeros(3)))  # a clock far ahead
        elif roll < 0.17:
            batch.append(PressureSample(t, 2.0e5, sensor="bar02"))  # not configured
        elif roll < 0.19:
            batch.append(AttitudeSample(t - 0.004, [0.0, 0.0, 0.3]))  # a list
        elif roll < 0.21:
            batch.append(GyroSample(t - 0.003, np.zeros(3, dtype=np.float32)))
        elif roll < 0.22:
            batch.append(UsblSample(t - 0.1, np.array([0.0, 0.0, 20000.0])))  # deeper than any sea
        rng.shuffle(batch)
        periods.append((t, batch))
    return periods


def test_the_compiled_acceptance_of_samples_is_the_readable_push():
    from autopilot.configfiles import load_vehicle
    from autopilot.estimation import NavigationFilter, estimator_config_from_table
    from autopilot.model import VehicleModel

    model = VehicleModel(load_vehicle("seed-auv"), "seed")
    config = estimator_config_from_table({"sensors": {k: {} for k in ("pressure", "ahrs", "gyro", "dvl", "usbl", "imu")}})
    x0 = np.array([0.0, 0.0, 10.0, 0.0, 0.0, 0.3] + [0.0] * 6)
    readable, compiled = NavigationFilter(model, config, x0=x0), NavigationFilter(model, config, x0=x0)
    hover = model.g(x0[0:6])
    for t, batch in _messy_stream(11, 600):
        for s in batch:
            readable.push(s, t)
        compiled.push_many(batch, t)
        a, b = readable.advance(t), compiled.advance(t)
        assert readable.queued == compiled.queued
        for name in ("horizon_x", "P", "eta_ned", "nu_body"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), (t, name)
        readable.set_input(t, hover)
        compiled.set_input(t, hover)
    assert readable.report() == compiled.report()
    assert readable.unknown_sensor_samples == compiled.unknown_sensor_samples > 0
    report = compiled.report()
    assert report["pressure"]["invalid"] > 0 and report["ahrs"]["invalid"] > 0 and report["gyro"]["future"] > 0
    assert report["usbl"]["late"] > 0 and report["dvl"]["invalid"] > 0 and report["imu"]["unused"] > 0
    assert sum(c["fused"] for c in report.values()) > 600  # of the ~780 good samples, less those still queued


def test_sample_rows_from_a_decoder_are_pushed_as_the_samples_they_carry():
    from autopilot.estimation import kernels

    scenario = dataclasses.replace(load_scenario("seed-path1-t200"), duration_s=0.1)
    nav = build_autopilot(scenario, "computed-torque").navigation
    slot = {s.name: i for i, s in enumerate(nav.config.sensors)}
    rows = np.zeros((4, kernels.ROW_COLUMNS))
    rows[0, : 5] = slot["pressure"], 0.01, 2.0e5, 0.0, 0.0
    rows[1, : 5] = slot["ahrs"], 0.02, 0.1, -0.1, 1.0
    rows[2, : 5] = slot["ahrs"], 0.02, 0.1, -0.1, 1.0  # a duplicate: late
    rows[3, : 5] = 99, 0.02, 0.0, 0.0, 0.0  # no such slot
    rows[:, kernels.R_VALID] = 1.0
    nav.push_rows(rows, 4, 0.03)
    assert [kernels.OUTCOMES[int(o)] for o in rows[:, kernels.R_OUTCOME]] == ["queued", "queued", "late", "unknown sensor"]
    assert nav.queued == 2 and nav.unknown_sensor_samples == 1 and nav.counters["ahrs"].late == 1
    twin = build_autopilot(scenario, "computed-torque").navigation
    assert twin.push(PressureSample(0.01, 2.0e5), 0.03) == "queued"
    assert twin.push(AttitudeSample(0.02, np.array([0.1, -0.1, 1.0])), 0.03) == "queued"
    a, b = nav.advance(0.5), twin.advance(0.5)
    assert np.array_equal(a.horizon_x, b.horizon_x) and np.array_equal(a.P, b.P)
    assert a.horizon_x[2] != 0.0  # the depth was fused
    with pytest.raises(ValueError):
        nav.push_rows(rows, 5)  # more rows than the array has: refused, nothing read past its end
    with pytest.raises(TypeError):
        nav.push_rows(rows.astype(np.float32), 1)


def test_the_compiled_call_records_the_period_s_input_through_the_lag_itself():
    """On the survey (actuators' lag 0.1 s in the filter) the kernel records each compiled
    period's wrench as the filter's input; Python's ``_record_input`` runs only where the
    kernel could not append (the input arrays full: Python compacts them), and the filters'
    inputs stay equal (side_by_side checks them every period)."""
    scenario = dataclasses.replace(load_scenario("bluerov2-heavy-survey"), duration_s=20.0)
    assert scenario.autopilot.estimation.input_lag_s > 0.0
    calls = []

    def counting(autopilot, k, t):
        if k == 0 and autopilot.cycle_path == "compiled":
            nav = autopilot.navigation
            original = nav._record_input
            nav._record_input = lambda *args: (calls.append(nav._in_hi == nav._in_t.shape[0]), original(*args))[1]

    readable, compiled, paths = side_by_side(scenario, "computed-torque", before_cycle=lambda k, t, ap: counting(ap, k, t))
    assert compiled._compiled.records_input
    assert paths.count("compiled") > 1500
    assert 0 < len(calls) < 20 and all(calls)  # about every 2 s, when the 256 rows fill; only then
    lag = compiled.navigation._lag
    assert np.any(lag != 0.0)  # the lag carried a command


def test_the_kernel_s_wrench_of_the_commands_is_numpy_s_or_it_is_left_to_numpy():
    """numba's np.dot (scipy's BLAS) gives numpy's B @ f to the bit on this machine's wheels
    for both shipped layouts; where a B is not the layout's (or the builds disagree) the
    kernel does not compute it."""
    from autopilot.compiled_cycle import _same_wrench

    for name in ("bluerov2-heavy-survey", "seed-path1-t200"):
        layout = build_autopilot(load_scenario(name), "computed-torque").actuation.layout
        assert _same_wrench(np.ascontiguousarray(layout.B), layout.B, layout.f_min, layout.f_max, samples=2000), name
        other = layout.B.copy()
        other[0, 0] = np.nextafter(other[0, 0], np.inf)
        assert not _same_wrench(other, layout.B, layout.f_min, layout.f_max)
