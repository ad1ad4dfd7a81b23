"""The in-process closed loop behind ``auvbridge compare``: reference → law → plant.

The law is fed the plant's true state for now (the estimator arrives with issue 4) and
its wrench is applied to the plant through ideal actuators, held over each step. No
sockets, no wall-clock pacing: a run is deterministic and as fast as the CPU allows.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from autopilot.control import VehicleState
from sitl.plant import Plant
from sitl.scenario import Scenario

#: progress(law_name, fraction_done in [0, 1])
Progress = Callable[[str, float], None]


@dataclass(frozen=True)
class RunResult:
    """One closed-loop run, sampled at every control step k = 0..N (arrays have N + 1 rows).

    ``tau_body[k]`` is the wrench applied over [t_k, t_k+1] (the last row is what the law
    asked for at the final time). Poses NED (m, rad), velocities body, wrench body.
    """

    scenario: str
    law: str
    gains: dict[str, list[float]]
    t: np.ndarray
    eta_ned: np.ndarray
    nu_body: np.ndarray
    eta_d_ned: np.ndarray
    eta_dot_d_ned: np.ndarray
    tau_body: np.ndarray
    wall_s: float = field(default=0.0, compare=False)


def run_closed_loop(scenario: Scenario, law_name: str, *, progress: Progress | None = None) -> RunResult:
    """Fly ``law_name`` on ``scenario`` from its initial state for its duration."""
    law = scenario.law(law_name)
    plant = Plant(
        scenario.plant_model(),
        scenario.step_s,
        eta0=scenario.initial_eta,
        nu0=scenario.initial_nu,
        current=scenario.current(),
    )
    reference = scenario.reference
    n = scenario.steps
    t = np.empty(n + 1)
    eta = np.empty((n + 1, 6))
    nu = np.empty((n + 1, 6))
    eta_d = np.empty((n + 1, 6))
    eta_dot_d = np.empty((n + 1, 6))
    tau = np.empty((n + 1, 6))
    memory = law.initial_memory()
    report_every = max(1, n // 100)
    started = time.perf_counter()
    for k in range(n + 1):
        now = plant.t
        ref = reference.sample(now)
        pose, velocity = plant.eta_ned, plant.nu_body
        out = law.compute(now, VehicleState(pose, velocity), ref, memory)
        memory = out.memory
        t[k] = now
        eta[k] = pose
        nu[k] = velocity
        eta_d[k] = ref.eta
        eta_dot_d[k] = ref.eta_dot
        tau[k] = out.tau_body
        if k < n:
            plant.advance(out.tau_body)
        if progress is not None and k % report_every == 0:
            progress(law_name, k / n if n else 1.0)
    if progress is not None:
        progress(law_name, 1.0)
    return RunResult(
        scenario=scenario.name,
        law=law_name,
        gains=law.gains(),
        t=t,
        eta_ned=eta,
        nu_body=nu,
        eta_d_ned=eta_d,
        eta_dot_d_ned=eta_dot_d,
        tau_body=tau,
        wall_s=time.perf_counter() - started,
    )
