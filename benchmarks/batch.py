"""The batch runner's speed (sitl.batch).

Goals, set for two cores (the parallel kernel's gain grows with them): the batch plant steps
1,000 vehicles at >= 5 M vehicle-steps per second (<= 0.2 µs per vehicle-step, checks
included), >= 3x the single-vehicle ``Plant.advance`` measured in the same run. Beside it, the
row kernel ``batch_rk4_step_serial`` (``rk4_vehicle_step`` per vehicle) the plant's blocks
replaced, on the same vehicles, so that the gain of the structure of arrays shows. The truth-fed
closed loop through ``run_batch_truth`` is reported in runs per second beside
``run_closed_loop``'s, without a goal.
"""

from __future__ import annotations

import gc
import time
from dataclasses import replace

import numpy as np

from autopilot.model.vehicle import VehicleModel
from benchmarks.harness import Measurement, summarise
from autopilot.configfiles import load_vehicle
from sitl.batch import BatchPlant, batch_rk4_step, batch_rk4_step_serial, run_batch_truth
from sitl.plant import Plant

VEHICLES = 1000
VEHICLE_STEPS_PER_S_GOAL = 5e6
SPEED_UP_GOAL = 3.0
CAMPAIGN_RUNS = 50


def _models(n: int, rng: np.random.Generator) -> list[VehicleModel]:
    """``n`` models, each its own: two vehicles at both fidelities, damping scaled ±20 %."""
    bases = [(load_vehicle(name), fidelity) for name in ("seed-auv", "bluerov2-heavy") for fidelity in ("seed", "full")]
    models = []
    for i in range(n):
        params, fidelity = bases[i % len(bases)]
        factor = rng.uniform(0.8, 1.2)
        params = replace(params, damping_linear=params.damping_linear * factor, damping_quadratic=params.damping_quadratic * factor)
        models.append(VehicleModel(params, fidelity))
    return models


def _timed(make, step, *, blocks: int, calls: int, per: int) -> list[float]:
    """µs per unit of each call of ``step(state)``, on a fresh ``make()`` every block (so that
    no vehicle drifts far from where it started)."""
    samples = []
    clock = time.perf_counter_ns
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        for _ in range(blocks):
            state = make()
            step(state)  # warm
            for _ in range(calls):
                start = clock()
                step(state)
                samples.append((clock() - start) / 1e3 / per)
    finally:
        if gc_was_enabled:
            gc.enable()
    return samples


def batch_plant() -> list[Measurement]:
    rng = np.random.default_rng(5)
    models = _models(VEHICLES, rng)
    eta0 = np.concatenate((rng.normal(0.0, 2.0, (VEHICLES, 3)), rng.normal(0.0, 0.1, (VEHICLES, 3))), axis=1)
    nu0 = rng.normal(0.0, 0.2, (VEHICLES, 6))
    tau = rng.normal(0.0, 1.0, (VEHICLES, 6)) * np.array([20.0, 20.0, 20.0, 0.2, 0.2, 1.0])

    def plant_rows(parallel: bool | None, goal: float | None, note: str) -> Measurement:
        samples = _timed(
            lambda: BatchPlant(models, 0.01, eta0, nu0, parallel=parallel), lambda p: p.advance(tau), blocks=20, calls=25, per=VEHICLES
        )
        kind = "kernel by timing" if parallel is None else f"parallel={parallel}"
        return summarise(f"BatchPlant.advance {VEHICLES} veh, {kind}", "µs", samples, goal, note)

    batch = plant_rows(None, 1e6 / VEHICLE_STEPS_PER_S_GOAL, "")
    parallel = plant_rows(True, None, "per vehicle-step, the parallel kernel")
    serial = plant_rows(False, None, "per vehicle-step, one thread")
    X = np.concatenate((eta0, nu0), axis=1)
    packed = np.stack([m.packed for m in models])
    current = np.zeros((VEHICLES, 3))
    kernel = summarise(
        f"batch_rk4_step {VEHICLES} veh, no checks",
        "µs",
        _timed(lambda: None, lambda _: batch_rk4_step(X, tau, current, 0.01, packed), blocks=1, calls=500, per=VEHICLES),
        None,
        "per vehicle-step, the row kernel, parallel",
    )
    rows_serial = summarise(
        f"batch_rk4_step_serial {VEHICLES} veh, no checks",
        "µs",
        _timed(lambda: None, lambda _: batch_rk4_step_serial(X, tau, current, 0.01, packed), blocks=1, calls=500, per=VEHICLES),
        None,
        "per vehicle-step, the row kernel, one thread (compare parallel=False above)",
    )

    def make_single() -> list[Plant]:
        return [Plant(models[i], 0.01, eta0=eta0[i], nu0=nu0[i]) for i in range(4)]

    def step_single(plants: list[Plant]) -> None:
        for i, plant in enumerate(plants):
            plant.advance(tau[i])

    single = summarise(
        "Plant.advance (checks), one vehicle",
        "µs",
        _timed(make_single, step_single, blocks=20, calls=250, per=4),
        None,
        "the same models, the four kinds in turn",
    )
    speed_up = single.median / batch.median
    batch = replace(
        batch,
        note=f"per vehicle-step: {1.0 / batch.median:.2f} M vehicle-steps/s (goal >= {VEHICLE_STEPS_PER_S_GOAL / 1e6:g} M); "
        f"{speed_up:.1f}x Plant.advance (goal >= {SPEED_UP_GOAL:g}x{'' if speed_up >= SPEED_UP_GOAL else ': NOT MET'})",
    )
    return [batch, parallel, serial, kernel, rows_serial, single, *campaign()]


def campaign() -> list[Measurement]:
    """Truth-fed seed-path1 100 s runs, half per law, each from its own initial pose."""
    from sitl.runner import run_closed_loop
    from sitl.scenario import load_scenario

    base = load_scenario("seed-path1")
    rng = np.random.default_rng(6)
    runs = []
    for i in range(CAMPAIGN_RUNS):
        eta0 = np.concatenate((rng.normal(0.0, 2.0, 3), [0.0, 0.0], rng.uniform(-np.pi, np.pi, 1)))
        runs.append((replace(base, initial_eta=eta0), ("computed-torque", "pd")[i % 2]))
    run_batch_truth(runs[:2])  # compile (or load the cache) and warm
    samples = []
    for _ in range(3):
        start = time.perf_counter()
        results = run_batch_truth(runs)
        samples.append((time.perf_counter() - start) * 1e3 / CAMPAIGN_RUNS)
    failed = sum(not hasattr(r, "eta_ned") for r in results)
    truth = replace(base, estimation=replace(base.estimation, mode="truth"))
    single = []
    for law in ("computed-torque", "pd"):
        start = time.perf_counter()
        run_closed_loop(truth, law)
        single.append((time.perf_counter() - start) * 1e3)
    row = summarise(f"run_batch_truth path1 100 s, {CAMPAIGN_RUNS} runs", "ms", samples, None)
    note = (
        f"per run, both laws: {1e3 / row.median:.0f} runs/s; run_closed_loop truth-fed {np.mean(single):.0f} ms per run here "
        f"({np.mean(single) / row.median:.0f}x); {failed} failed"
    )
    return [replace(row, note=note)]


STAGES = [batch_plant]
