"""The in-process closed loop behind ``auvbridge compare``: reference → law → actuation → plant.

The law is fed the plant's true state for now (the estimator arrives with issue 4). Its
wrench reaches the plant either as it is (ideal actuators) or through the whole actuator
chain a vehicle has: allocation over the thrusters, the autopilot-side command codec (slew
and range limits, thrust curve, PWM), and the plant's thrusters (curve, lag, saturation).
No sockets, no wall-clock pacing: a run is deterministic and as fast as the CPU allows.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from autopilot.allocation import ThrusterLayout, build_allocator
from autopilot.allocation.commands import CommandCodec
from autopilot.control import VehicleState
from sitl.plant import Plant
from sitl.scenario import Scenario
from sitl.thrusters import ThrusterBank

#: progress(law_name, fraction_done in [0, 1])
Progress = Callable[[str, float], None]


@dataclass(frozen=True)
class ThrusterRecord:
    """Per step (N + 1 rows) and thruster (n columns): commanded force (N), wire PWM (µs),
    the plant's thrust at the start of the step (N), and the allocator's saturation flags."""

    names: tuple[str, ...]
    commanded_n: np.ndarray
    pwm_us: np.ndarray
    thrust_n: np.ndarray
    saturated: np.ndarray
    f_min: np.ndarray
    f_max: np.ndarray


@dataclass(frozen=True)
class RunResult:
    """One closed-loop run, sampled at every control step k = 0..N (arrays have N + 1 rows).

    ``tau_body[k]`` is the wrench the law asked for over [t_k, t_k+1]; ``tau_applied[k]`` the
    wrench that reached the plant (the same with ideal actuators). Poses NED (m, rad),
    velocities body, wrenches body.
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
    tau_applied: np.ndarray | None = None
    actuators: str = "ideal"
    thrusters: ThrusterRecord | None = None
    wall_s: float = field(default=0.0, compare=False)

    @property
    def applied(self) -> np.ndarray:
        return self.tau_body if self.tau_applied is None else self.tau_applied


class _ThrusterChain:
    """Allocator → command codec → the plant's thrusters, for one run."""

    def __init__(self, scenario: Scenario, steps: int):
        layout = ThrusterLayout.from_specs(scenario.vehicle.thrusters)
        self.allocator = build_allocator(scenario.actuators.allocator, layout, scenario.control.axes)
        self.codec = CommandCodec(layout, slew_rate_n_per_s=scenario.actuators.slew_rate_n_per_s)
        self.bank = ThrusterBank(layout)
        self.memory = self.codec.initial_memory()
        self.layout = layout
        n = layout.n
        self.commanded = np.empty((steps + 1, n))
        self.pwm = np.empty((steps + 1, n))
        self.thrust = np.empty((steps + 1, n))
        self.saturated = np.zeros((steps + 1, n), dtype=bool)

    def apply(self, k: int, tau: np.ndarray, dt: float) -> np.ndarray:
        allocation = self.allocator.allocate(tau)
        commands, self.memory = self.codec.encode(allocation.forces_n, dt, self.memory)
        self.commanded[k] = commands.forces_n
        self.pwm[k] = commands.pwm_us
        self.thrust[k] = self.bank.thrust_n
        self.saturated[k] = allocation.saturated
        return self.bank.step(commands.pwm_us, dt)

    def record(self) -> ThrusterRecord:
        return ThrusterRecord(
            self.layout.names, self.commanded, self.pwm, self.thrust, self.saturated, self.layout.f_min, self.layout.f_max
        )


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
    dt = scenario.step_s
    chain = _ThrusterChain(scenario, n) if scenario.actuators.mode == "thrusters" else None
    t = np.empty(n + 1)
    eta = np.empty((n + 1, 6))
    nu = np.empty((n + 1, 6))
    eta_d = np.empty((n + 1, 6))
    eta_dot_d = np.empty((n + 1, 6))
    tau = np.empty((n + 1, 6))
    applied = np.empty((n + 1, 6)) if chain is not None else None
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
        wrench = out.tau_body if chain is None else chain.apply(k, out.tau_body, dt)
        if applied is not None:
            applied[k] = wrench
        if k < n:
            plant.advance(wrench)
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
        tau_applied=applied,
        actuators=scenario.actuators.mode,
        thrusters=chain.record() if chain is not None else None,
        wall_s=time.perf_counter() - started,
    )
