"""Filter consistency by Monte Carlo: NEES and NIS over seeded runs of one scenario.

The plant is given the process noise the filter assumes (white acceleration with the
filter's ``accel_psd``), so a consistent filter has NEES ~ chi2(12) and each sensor's NIS
~ chi2(its dimension). The standard test (Bar-Shalom, Li & Kirubarajan, *Estimation with
Applications to Tracking and Navigation*, §5.4.2): at a fixed time the N runs are
independent, so N times their mean NEES is chi2(12 N); it should lie in the two-sided 95 %
interval. The mean NIS of each sensor over runs is checked against its interval the same way.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from sitl.runner import run_closed_loop
from sitl.scenario import Scenario

DIMENSION = {"pressure": 1, "ahrs": 3, "gyro": 3, "dvl": 3, "usbl": 3, "gps": 2}


@dataclass(frozen=True)
class Consistency:
    runs: int
    fixed_times_s: tuple[float, ...]
    nees_at_times: tuple[float, ...]  # mean over runs at each fixed time
    nees_time_average: float  # mean over runs of each run's time average (after skip_s)
    nees_interval: tuple[float, float]
    nis: dict[str, float]  # mean over runs of each run's mean NIS
    nis_interval: dict[str, tuple[float, float]]
    gated_share: float


def interval(runs: int, dim: int, confidence: float = 0.95) -> tuple[float, float]:
    tail = 0.5 * (1.0 - confidence)
    return float(chi2.ppf(tail, runs * dim) / runs), float(chi2.ppf(1.0 - tail, runs * dim) / runs)


def with_matched_noise(scenario: Scenario, seed: int, duration_s: float) -> Scenario:
    est = scenario.estimation
    psd = np.asarray(est.filter.accel_psd, dtype=np.float64)
    return dataclasses.replace(
        scenario, duration_s=duration_s, estimation=dataclasses.replace(est, mode="ekf", seed=seed, disturbance_psd=psd)
    )


def monte_carlo(
    scenario: Scenario,
    law: str,
    *,
    runs: int = 30,
    duration_s: float = 12.0,
    fixed_times_s: tuple[float, ...] = (4.0, 8.0, 12.0),
    skip_s: float = 3.0,
) -> Consistency:
    nees_at = []
    nees_avg = []
    nis: dict[str, list[float]] = {}
    fused = gated = 0
    for seed in range(runs):
        result = run_closed_loop(with_matched_noise(scenario, seed, duration_s), law)
        rec = result.estimation
        index = [int(np.argmin(np.abs(result.t - t))) for t in fixed_times_s]
        nees_at.append(rec.nees[index])
        nees_avg.append(float(np.nanmean(rec.nees[result.t >= skip_s])))
        for name, values in rec.nis.items():
            if len(values):
                nis.setdefault(name, []).append(float(np.mean(values)))
        for counters in rec.counters.values():
            fused += int(counters["fused"])
            gated += int(counters["gated"]) + int(counters.get("reset", 0))  # a reset was rejected at the gate too
    means = {name: float(np.mean(v)) for name, v in nis.items()}
    return Consistency(
        runs=runs,
        fixed_times_s=tuple(fixed_times_s),
        nees_at_times=tuple(float(v) for v in np.mean(nees_at, axis=0)),
        nees_time_average=float(np.mean(nees_avg)),
        nees_interval=interval(runs, 12),
        nis=means,
        nis_interval={name: interval(runs, DIMENSION[scenario.estimation.filter.by_name[name].kind]) for name in means},
        gated_share=gated / max(1, fused + gated),
    )
