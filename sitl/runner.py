"""The in-process closed loop behind ``auvbridge compare``:
sensors → estimator → law → actuation → plant.

By default the law flies on the navigation filter's estimate, fed by the plant's simulated
sensors (noise, bias, rate, latency, dropouts); ``[estimation] mode = "truth"`` feeds it the
true state instead, for comparison. Its wrench reaches the plant either as it is (ideal
actuators) or through the whole actuator chain a vehicle has: allocation over the thrusters,
the autopilot-side command codec (slew and range limits, thrust curve, PWM), and the plant's
thrusters (curve, lag, saturation); the filter predicts with the wrench the autopilot knows it
commanded. No sockets, no wall-clock pacing: a run is deterministic (seeded) and as fast as
the CPU allows.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from autopilot.allocation import ThrusterLayout, build_allocator
from autopilot.allocation.commands import CommandCodec
from autopilot.control import VehicleState
from autopilot.estimation import NavigationFilter
from autopilot.model.kinematics import ssa_array
from autopilot.model.vehicle import VehicleModel
from sitl.plant import Plant
from sitl.scenario import Scenario
from sitl.sensors import SensorSuite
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
class EstimationRecord:
    """Per step (N + 1 rows): the estimate the law flew on (pose, velocity), its covariance
    diagonal, its NEES against the truth, the filter's health (0 ok, 1 degraded, 2 unhealthy);
    per sensor the filter's counters and the NIS of every sample that reached the gate."""

    eta_ned: np.ndarray
    nu_body: np.ndarray
    P_diag: np.ndarray
    nees: np.ndarray
    health: np.ndarray
    counters: dict[str, dict[str, object]]
    nis: dict[str, np.ndarray]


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
    estimation: EstimationRecord | None = None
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

    def apply(self, k: int, tau: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(the wrench the plant's thrusters make, the wrench the autopilot commanded)."""
        allocation = self.allocator.allocate(tau)
        commands, self.memory = self.codec.encode(allocation.forces_n, dt, self.memory)
        self.commanded[k] = commands.forces_n
        self.pwm[k] = commands.pwm_us
        self.thrust[k] = self.bank.thrust_n
        self.saturated[k] = allocation.saturated
        return self.bank.step(commands.pwm_us, dt), self.layout.B @ commands.forces_n

    def record(self) -> ThrusterRecord:
        return ThrusterRecord(
            self.layout.names, self.commanded, self.pwm, self.thrust, self.saturated, self.layout.f_min, self.layout.f_max
        )


class _Estimation:
    """The plant's sensors feeding the navigation filter, for one run."""

    def __init__(self, scenario: Scenario, steps: int):
        spec = scenario.estimation
        config = spec.filter
        self.filter_model = VehicleModel(scenario.vehicle, scenario.control.model_fidelity)
        x_true = np.concatenate((scenario.initial_eta, scenario.initial_nu))
        rng = np.random.default_rng(spec.seed + 7919)
        x0 = x_true + (config.initial_sigma * rng.standard_normal(12) if spec.initial_error else 0.0)
        self.filter = NavigationFilter(self.filter_model, config, t0=0.0, x0=x0)
        self.suite = SensorSuite(
            spec.sensors,
            seed=spec.seed,
            water_density_kg_m3=config.water_density_kg_m3,
            surface_pressure_pa=config.surface_pressure_pa,
        )
        self.eta = np.empty((steps + 1, 6))
        self.nu = np.empty((steps + 1, 6))
        self.P_diag = np.empty((steps + 1, 12))
        self.nees = np.empty(steps + 1)
        self.health = np.empty(steps + 1, dtype=np.int8)

    def estimate(self, k: int, t: float, eta: np.ndarray, nu: np.ndarray, truth: np.ndarray, dt: float) -> VehicleState:
        """The estimate for step k; ``truth`` (N + 1, 12) holds the true states so far."""
        self.suite.measure(t, eta, nu)
        for sample in self.suite.deliver(t):
            self.filter.push(sample)
        est = self.filter.advance(t)
        self.eta[k], self.nu[k] = est.eta_ned, est.nu_body
        self.P_diag[k] = np.diag(est.P)
        # NEES where the covariance belongs: at the horizon, against the truth of that step
        j = int(round(est.horizon_t / dt))
        error = est.horizon_x - truth[min(j, k)]
        error[3:6] = ssa_array(error[3:6])
        try:
            self.nees[k] = float(error @ np.linalg.solve(est.P, error))
        except np.linalg.LinAlgError:
            self.nees[k] = np.nan
        self.health[k] = int(est.health)
        return VehicleState(est.eta_ned, est.nu_body)

    def applied(self, t: float, tau: np.ndarray) -> None:
        self.filter.set_input(t, tau)

    def record(self) -> EstimationRecord:
        counters = self.filter.report()
        nis = {name: np.array(c.nis) for name, c in self.filter.counters.items()}
        return EstimationRecord(self.eta, self.nu, self.P_diag, self.nees, self.health, counters, nis)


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
    estimation = _Estimation(scenario, n) if scenario.estimation.mode == "ekf" else None
    truth = np.empty((n + 1, 12))
    disturbance = scenario.estimation.disturbance_psd
    disturbance_rng = np.random.default_rng(scenario.estimation.seed + 104729)
    M = plant.model.M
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
        truth[k, 0:6], truth[k, 6:12] = pose, velocity
        state = VehicleState(pose, velocity) if estimation is None else estimation.estimate(k, now, pose, velocity, truth, dt)
        out = law.compute(now, state, ref, memory)
        memory = out.memory
        t[k] = now
        eta[k] = pose
        nu[k] = velocity
        eta_d[k] = ref.eta
        eta_dot_d[k] = ref.eta_dot
        tau[k] = out.tau_body
        if chain is None:
            wrench = known = out.tau_body
        else:
            wrench, known = chain.apply(k, out.tau_body, dt)
            applied[k] = wrench
        if estimation is not None:
            estimation.applied(now, known)
        if k < n:
            if disturbance is not None:  # white acceleration noise: the filter's process noise, made real
                wrench = wrench + M @ (np.sqrt(disturbance / dt) * disturbance_rng.standard_normal(6))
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
        estimation=estimation.record() if estimation is not None else None,
        wall_s=time.perf_counter() - started,
    )
