"""The benchmark stages of the in-process pipeline (plant, laws, allocation, estimation), and
:data:`STAGES`, every stage ``python -m benchmarks`` runs. Each returns a list of Measurements.

Goals: one RK4 step of the full 6-DOF model <= 10 µs median, and a 100 s ``compare`` of both
laws at a 0.01 s step <= 2 s wall. For scale, each RK4 row's note gives its ratio to
``FOSSEN_EULER_STEP_US``, one Euler step of Fossen's PythonVehicleSimulator on its 6-DOF
REMUS 100: a fixed reference figure, not timed in the run, so read that ratio as a rough scale.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from autopilot.control import VehicleState
from benchmarks.harness import Measurement, measure, summarise
from autopilot.configfiles import load_vehicle
from autopilot.model.vehicle import VehicleModel
from sitl.integrators import rk4_vehicle_step
from sitl.plant import Plant

FOSSEN_EULER_STEP_US = 80.0


def plant_step() -> list[Measurement]:
    rows = []
    rng = np.random.default_rng(2)
    for vehicle in ("seed-auv", "bluerov2-heavy"):
        params = load_vehicle(vehicle)
        for fidelity in ("full", "seed"):
            model = VehicleModel(params, fidelity)
            x = np.concatenate((rng.normal(0, 0.2, 6), rng.normal(0, 0.3, 6)))
            tau = rng.normal(0, 20.0, 6)
            current = np.array([0.2, 0.1, 0.0]) if fidelity == "full" else np.zeros(3)
            packed = model.packed
            rk4_vehicle_step(x, tau, current, 0.01, packed)
            m = measure(
                f"RK4 step, {vehicle}, {fidelity}",
                lambda: rk4_vehicle_step(x, tau, current, 0.01, packed),
                goal_us=10.0 if fidelity == "full" else None,
            )
            note = f"Fossen PVS Euler step ~{FOSSEN_EULER_STEP_US:g} µs: ratio {m.median / FOSSEN_EULER_STEP_US:.3f}"
            rows.append(replace(m, note=note))
        plant = Plant(VehicleModel(params, "full"), 0.01)
        tau = np.array([5.0, 1.0, -2.0, 0.0, 0.0, 0.5])
        rows.append(measure(f"Plant.advance (checks), {vehicle}, full", lambda: plant.advance(tau)))
    return rows


def law_evaluation() -> list[Measurement]:
    from sitl.scenario import load_scenario

    scenario = load_scenario("seed-path1")
    rows = []
    state = VehicleState(np.array([1.0, -2.0, 3.0, 0.05, -0.03, 0.4]), np.array([0.5, 0.1, -0.2, 0.01, 0.02, 0.05]))
    ref = scenario.reference.sample(12.3)
    for name in ("computed-torque", "pd"):
        law = scenario.law(name)
        rows.append(measure(f"law {name}, compute()", lambda: law.compute(12.3, state, ref)))
    rows.append(measure("reference seed-path1, sample()", lambda: scenario.reference.sample(12.3)))
    return rows


def compare_wall() -> list[Measurement]:
    """The goal (a 100 s compare of both laws <= 2 s) is set for the truth-fed loop; the
    estimate-fed loop (a scenario's default) is measured beside it, without a goal."""
    from dataclasses import replace

    from sitl.runner import run_closed_loop
    from sitl.scenario import load_scenario

    rows = []
    base = load_scenario("seed-path1")
    for mode, goal, repeats in (("truth", 2.0, 5), ("ekf", None, 3)):
        scenario = replace(base, estimation=replace(base.estimation, mode=mode))
        run_closed_loop(scenario, "computed-torque")  # compile and warm
        samples = []
        for _ in range(repeats):
            start = time.perf_counter()
            for law in ("computed-torque", "pd"):
                run_closed_loop(scenario, law)
            samples.append(time.perf_counter() - start)
        label = "truth-fed" if mode == "truth" else "on the EKF"
        rows.append(summarise(f"compare seed-path1 100 s, both laws, {label}", "s", samples, goal, f"{repeats} repeats"))
    return rows


def allocation() -> list[Measurement]:
    """Goals: pseudo-inverse <= 10 µs median for 8 thrusters, the constrained allocator
    <= 100 µs median when saturating, force -> command <= 5 µs for 8 thrusters."""
    from autopilot.allocation import ThrusterLayout, build_allocator
    from autopilot.allocation.commands import CommandCodec

    layout = ThrusterLayout.from_specs(load_vehicle("bluerov2-heavy").thrusters)
    axes = ("x", "y", "z", "phi", "theta", "psi")
    rng = np.random.default_rng(3)
    feasible = layout.B @ rng.uniform(-15.0, 15.0, layout.n)  # well inside the limits
    saturating = np.array([250.0, -180.0, 300.0, 10.0, -8.0, 20.0])
    pinv = build_allocator("pseudo-inverse", layout, axes)
    prio = build_allocator("priority", layout, axes)
    assert not prio.allocate(feasible).any_saturated and prio.allocate(saturating).any_saturated
    # a varied saturating set, so that the active-set solver's path is not one lucky case
    demands = [saturating * s for s in rng.uniform(0.7, 1.5, 64)]
    cycle = iter(range(10**9))
    codec = CommandCodec(layout, slew_rate_n_per_s=400.0)
    forces = rng.uniform(-30.0, 40.0, layout.n)
    memory = codec.initial_memory()
    return [
        measure("allocate pseudo-inverse, 8 thrusters", lambda: pinv.allocate(feasible), goal_us=10.0),
        measure("allocate priority, feasible (pinv path)", lambda: prio.allocate(feasible)),
        measure(
            "allocate priority, saturating",
            lambda: prio.allocate(demands[next(cycle) % len(demands)]),
            goal_us=100.0,
            note="64 saturating demands in turn",
        ),
        measure("force -> PWM, 8 thrusters (T200 curve)", lambda: layout.thrusters[0].curve.pwm(forces), goal_us=5.0),
        measure(
            "codec: slew+range+PWM+norm+raw, 8 thrusters",
            lambda: codec.encode(forces, 0.01, memory),
            goal_us=5.0,
            note="the whole autopilot-side chain",
        ),
    ]


def estimation() -> list[Measurement]:
    """Goal: one predict plus one update <= 25 µs median per sensor sample. filterpy's plain
    12-state KalmanFilter is timed in the same run as the reference each EKF row's note divides
    by, so the comparison holds whatever the machine."""
    from filterpy.kalman import KalmanFilter

    from autopilot.estimation import (
        AttitudeSample,
        DvlSample,
        GyroSample,
        NavigationFilter,
        PressureSample,
        UsblSample,
        estimator_config_from_table,
    )

    model = VehicleModel(load_vehicle("bluerov2-heavy"), "full")
    config = estimator_config_from_table({})
    rng = np.random.default_rng(4)
    make = {
        "pressure": lambda t: PressureSample(t, 101325.0 + 1025.0 * 9.80665 * 2.0 + rng.normal(0, 20.0)),
        "ahrs": lambda t: AttitudeSample(t, rng.normal(0, 0.005, 3)),
        "gyro": lambda t: GyroSample(t, rng.normal(0, 0.003, 3)),
        "dvl": lambda t: DvlSample(t, rng.normal(0, 0.01, 3)),
        "usbl": lambda t: UsblSample(t, np.array([0.0, 0.0, 2.0]) + rng.normal(0, 0.4, 3)),
    }
    rows = []
    for kind, sample_at in make.items():
        nav = NavigationFilter(model, config, x0=np.r_[0.0, 0.0, 2.0, np.zeros(9)])
        nav.set_input(0.0, np.array([5.0, 0.0, 1.0, 0.0, 0.0, 0.2]))
        samples = iter([sample_at(k * 0.01) for k in range(1, 5300)])  # made before the clock runs
        rows.append(
            measure(
                f"EKF predict 10 ms + update, {kind}",
                lambda: nav.process(next(samples)),
                calls=5000,
                warmup=200,
                goal_us=25.0,
            )
        )
    kf = KalmanFilter(dim_x=12, dim_z=3)
    kf.F = np.eye(12) + 0.01 * np.eye(12, k=6)
    kf.H = np.eye(3, 12, k=6)
    kf.Q *= 1e-4
    z = np.zeros(3)
    rows.append(measure("filterpy KalmanFilter 12 states, predict+update (ref)", lambda: (kf.predict(), kf.update(z)), calls=5000))
    reference = rows[-1].median
    rows = [replace(r, note=f"vs filterpy KF here: {r.median / reference:.2f}") if r.stage.startswith("EKF") else r for r in rows]
    return rows


from benchmarks import batch, campaign, can, codecs, cycle, durability, ftp, laws, load, lockstep_profile, replay, sitl_mavlink, swarm  # noqa: E402  (here, beside the STAGES list that uses them)

STAGES = [
    plant_step, law_evaluation, compare_wall, allocation, estimation,
    *sitl_mavlink.STAGES, *cycle.STAGES, *codecs.STAGES, *lockstep_profile.STAGES, *can.STAGES, *replay.STAGES, *batch.STAGES, *campaign.STAGES,
    *load.STAGES, *durability.STAGES, *laws.STAGES, *ftp.STAGES, *swarm.STAGES,
]
