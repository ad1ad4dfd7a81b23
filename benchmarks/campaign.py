"""Campaign throughput: runs per second of a campaign of truth-fed seed-path-1 runs (100 s
each, both laws, model error) on a local Dask cluster over the host's cores (goal >= 50),
start-up included and in the steady state. Every run flies in the batch kernel, so the cluster
is one process with a thread per core (:func:`sitl.campaign.run_campaign`). The batch plant's
figures are in benchmarks.batch."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from benchmarks.harness import Measurement

CAMPAIGN = """
name = "bench"
scenario = "seed-path1"
laws = ["computed-torque", "pd"]
samples = {samples}
seed = 7
estimation = "truth"
[model_error]
mass = {{ uniform = [0.9, 1.1] }}
damping = {{ uniform = [0.9, 1.1] }}
"""


def campaign_rate() -> list[Measurement]:
    from sitl.campaign import load_campaign, run_campaign

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.toml"
        path.write_text(CAMPAIGN.format(samples=250))
        spec = load_campaign(path)
        stamps: list[tuple[float, int]] = []
        started = time.perf_counter()
        result = run_campaign(spec, Path(tmp) / "results.csv", progress=lambda done, total: stamps.append((time.perf_counter(), done)))
        total = time.perf_counter() - started
        (t0, n0), (t1, n1) = stamps[0], stamps[-1]
        steady = (n1 - n0) / (t1 - t0) if t1 > t0 else float("nan")
    for label, rate in (("end to end, cluster start-up included", result.ran / total), ("steady state, first to last result", steady)):
        rows.append(Measurement(f"campaign 500 x 100 s runs: {label}", "s/run", 1.0 / rate, 1.0 / rate, 1.0 / 50.0, result.ran,
                                f"{rate:.1f} runs/s (goal >= 50)"))
    return rows


STAGES = [campaign_rate]
