"""The autopilot's cycle, readable path against compiled path, with where each spends it.

Two autopilots built alike, one on each path (``Autopilot.cycle_path``), fly side by side on
one simulated vehicle: each period both are pushed the same sensor samples and cycled, the
vehicle flies the compiled one's commands, and the two outputs are checked equal (the paths
are twins), so both are timed on the same periods under the same load. Timed: ``push`` +
``cycle`` (what the pilot spends between decoding its sensor frame and encoding its
actuator message), at 100 and 400 Hz, on the BlueROV2 Heavy survey (8 × T200, full model,
EKF) and on seed path 1 through six T200 (the allocator saturates: the priority QP runs).

Each path's stages are timed by wrapping the calls that make them up: on the readable path
the samples' ``push``, the estimator's ``advance``, the failsafes (capabilities and checks),
the mode and the law, the allocator, the codec and the filter's ``set_input``, and the rest;
on the compiled path the samples' compiled acceptance (``push_many``), the mode's reference
(Python), the one compiled call, the filter's bookkeeping around it (Python) and the rest
(the loop's checks and the outputs). Medians per period, after the first two seconds.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import replace

import numpy as np

from benchmarks.harness import Measurement, summarise

SCENARIOS = ("bluerov2-heavy-survey", "seed-path1-t200")
#: the cycle's goal at 100 and 400 Hz (µs, median)
GOAL_US = 35.0


def _scenario(name: str, rate_hz: int, duration_s: float):
    from sitl.scenario import load_scenario

    scenario = load_scenario(name)
    step = 1.0 / rate_hz
    return replace(scenario, step_s=step, duration_s=duration_s)


class _Stages:
    """Per-period sums of the time spent in wrapped calls (µs)."""

    def __init__(self, names):
        self.names = tuple(names)
        self.current = dict.fromkeys(self.names, 0.0)
        self.periods = {name: [] for name in self.names}

    def wrap(self, obj, attr: str, name: str) -> None:
        fn = getattr(obj, attr)
        clock = time.perf_counter_ns
        current = self.current

        def timed(*args, **kwargs):
            start = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                current[name] += (clock() - start) / 1e3

        setattr(obj, attr, timed)

    def close_period(self) -> None:
        for name in self.names:
            self.periods[name].append(self.current[name])
            self.current[name] = 0.0


def _fly(name: str, rate_hz: int, duration_s: float, *, staged: bool):
    """Both paths side by side; per period (push + cycle) times, and the stages when ``staged``."""
    import autopilot.compiled_cycle as compiled_cycle
    from sitl.vehicle_sim import SimulatedVehicle, build_autopilot

    scenario = _scenario(name, rate_hz, duration_s)
    vehicle = SimulatedVehicle(scenario)
    readable = build_autopilot(scenario, "computed-torque")
    readable.cycle_path = "readable"
    compiled = build_autopilot(scenario, "computed-torque")
    readable_stages = _Stages(("push", "estimator", "failsafes", "mode + law", "allocator", "codec", "set_input"))
    compiled_stages = _Stages(("push", "reference (mode)", "compiled call", "filter bookkeeping", "outputs"))
    original_kernel = compiled_cycle.cycle_kernel
    if staged:
        r = readable_stages
        nav = readable.navigation
        r.wrap(nav, "push", "push")
        r.wrap(nav, "advance", "estimator")
        r.wrap(readable, "_update_capabilities", "failsafes")
        r.wrap(readable, "_check_failsafes", "failsafes")
        r.wrap(readable, "_wrench", "mode + law")
        r.wrap(readable.actuation.allocator, "allocate", "allocator")
        r.wrap(readable.actuation.codec, "encode", "codec")
        r.wrap(nav, "set_input", "set_input")
        c = compiled_stages
        c.wrap(compiled.navigation, "push_many", "push")
        c.wrap(compiled_cycle, "cycle_kernel", "compiled call")
        # the compiled path calls compute (the compiled call inside) and, after the answer, account
        c.wrap(compiled._compiled, "compute", "filter bookkeeping")  # minus the compiled call, below
        c.wrap(compiled._compiled, "account", "filter bookkeeping")
        for mode in compiled._modes.values():
            c.wrap(mode, "reference_ahead", "reference (mode)")
    clock = time.perf_counter_ns
    totals = {"readable": [], "compiled": []}
    paths = []
    try:
        for _ in range(scenario.steps):
            now = vehicle.t
            samples = vehicle.sense()
            start = clock()
            readable.push(samples, now)
            a = readable.cycle(now)
            middle = clock()
            compiled.push(samples, now)
            b = compiled.cycle(now)
            end = clock()
            totals["readable"].append((middle - start) / 1e3)
            totals["compiled"].append((end - middle) / 1e3)
            paths.append(compiled.last_path)
            if not (np.array_equal(a.commands.pwm_us, b.commands.pwm_us) and np.array_equal(a.estimate.P, b.estimate.P)):
                raise AssertionError(f"the paths differ at t = {now}")
            if staged:
                readable_stages.close_period()
                compiled_stages.close_period()
            vehicle.advance(vehicle.actuate(pwm_wire_us=b.commands.pwm_us))
    finally:
        compiled_cycle.cycle_kernel = original_kernel
    if staged:
        bookkeeping = compiled_stages.periods["filter bookkeeping"]
        kernel = compiled_stages.periods["compiled call"]
        compiled_stages.periods["filter bookkeeping"] = [b - k for b, k in zip(bookkeeping, kernel)]
        if min(compiled_stages.periods["filter bookkeeping"]) < -1.0:  # a wrapper that never ran
            raise AssertionError("the compiled call is not inside the wrapped filter calls: the stage wrappers are out of date")
        used = [sum(v) for v in zip(*(compiled_stages.periods[n] for n in compiled_stages.names if n != "outputs"))]
        compiled_stages.periods["outputs"] = [t - u for t, u in zip(totals["compiled"], used)]
        used = [sum(v) for v in zip(*readable_stages.periods.values())]
        readable_stages.periods["rest"] = [t - u for t, u in zip(totals["readable"], used)]
    return totals, paths, readable_stages.periods, compiled_stages.periods


def cycle_readable_vs_compiled() -> list[Measurement]:
    rows = []
    for name in SCENARIOS:
        for rate_hz, duration_s in ((100, 30.0), (400, 15.0)):
            skip = int(2.0 * rate_hz)
            totals, paths, _, _ = _fly(name, rate_hz, duration_s, staged=False)
            share = paths[skip:].count("compiled") / len(paths[skip:])
            readable, compiled = totals["readable"][skip:], totals["compiled"][skip:]
            ratio = statistics.median(readable) / statistics.median(compiled)
            rows.append(summarise(f"cycle {rate_hz} Hz {name}: readable", "µs", readable, None, "push + cycle"))
            rows.append(summarise(f"cycle {rate_hz} Hz {name}: compiled", "µs", compiled, GOAL_US,
                                  f"{ratio:.2f}x faster; {share:.1%} of periods compiled"))
    return rows


def cycle_stages() -> list[Measurement]:
    """Where a period goes on each path (the wrappers cost some µs of their own)."""
    rows = []
    name = SCENARIOS[0]
    for rate_hz, duration_s in ((100, 20.0), (400, 10.0)):
        skip = int(2.0 * rate_hz)
        totals, _, before, after = _fly(name, rate_hz, duration_s, staged=True)
        for label, stages, total in (("readable", before, totals["readable"]), ("compiled", after, totals["compiled"])):
            median = statistics.median(total[skip:])
            rows.append(summarise(f"{rate_hz} Hz {label}, staged", "µs", total[skip:], None, name))
            for stage, values in stages.items():
                values = values[skip:]
                rows.append(summarise(f"  {rate_hz} Hz {label}: {stage}", "µs", values, None,
                                      f"mean {statistics.fmean(values):.1f} µs; median {statistics.median(values) / median:.0%} of the period's"))
    return rows


STAGES = [cycle_readable_vs_compiled, cycle_stages]


if __name__ == "__main__":
    from benchmarks.harness import table

    print(table([row for stage in STAGES for row in stage()]))
