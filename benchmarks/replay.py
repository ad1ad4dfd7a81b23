"""Replay speed in recorded seconds per wall second: the real ArduSub log
through the full pipeline (parse every packet, the estimator on its sensors, MANUAL mode on
its sticks; goal >= 200), and a recorded SITL run through the pilot: per control cycle,
goal >= 500x real time (at its 100 Hz, 20 µs a cycle)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from benchmarks.harness import Measurement, summarise

ROOT = Path(__file__).resolve().parents[1]
LOG = ROOT.parent / "shared" / "data" / "ardusub" / "bluerov2-heavy-manual-2023-04-18.tlog"


def replay_speed() -> list[Measurement]:
    from drivers.ardusub_log import replay_ardusub_log
    from drivers.replay import replay

    rows = []
    if LOG.is_file():
        speeds = [replay_ardusub_log(LOG).figures()["speed_recorded_s_per_wall_s"] for _ in range(3)]
        m = summarise("replay real ArduSub log (313 s)", "x", speeds, None)
        rows.append(Measurement(m.stage, "s/s", 1.0 / m.median, 1.0 / min(speeds), 1.0 / 200.0, m.calls,
                                f"{m.median:.0f} recorded s per wall s (goal >= 200); wall s per recorded s"))
    golden = ROOT / "tests" / "golden" / "path1-computed-torque"
    replay(golden)  # compiled and warm
    results = [replay(golden) for _ in range(5)]
    per_cycle = [r.wall_s / len(r.outputs["t"]) * 1e6 for r in results]
    step_us = float(np.median(np.diff(results[0].outputs["t"]))) * 1e6
    goal_x = 500.0
    m = summarise("replay SITL record: per control cycle", "µs", per_cycle, step_us / goal_x)
    rows.append(replace(m, note=f"{step_us / m.median:.0f}x real time (goal >= {goal_x:g}x); golden path1-computed-torque, "
                                f"{len(results[0].outputs['t'])} cycles, 5 replays"))
    return rows


STAGES = [replay_speed]
