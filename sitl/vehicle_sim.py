"""The two halves a scenario describes: the simulated vehicle (plant, thrusters, sensors,
disturbance) and the autopilot that flies it.

The in-process loop (:func:`sitl.runner.run_closed_loop`) joins them with function calls;
the MAVLink SITL puts each in its own process (``auvbridge sim`` and ``auvbridge pilot``)
and joins them with HIL messages. Both build them here, so both fly the same thing, and a
lockstep run over MAVLink reproduces the in-process one.

Per control period k at time t_k the order is fixed: :meth:`SimulatedVehicle.sense` (the
samples that arrive by t_k) → the autopilot's cycle → :meth:`SimulatedVehicle.actuate`
(thrusters over [t_k, t_k+1]) → :meth:`SimulatedVehicle.advance`.
"""

from __future__ import annotations

import numpy as np


from autopilot.allocation import ThrusterLayout
from autopilot.build import build_autopilot as build_from_config
from autopilot.build import start
from autopilot.estimation.samples import Sample
from autopilot.loop import AUTO_MISSION, Autopilot, Mode
from autopilot.mission import Waypoint
from autopilot.model.dynamics import state_derivative
from autopilot.timebase import wire_time
from sitl.plant import Plant
from sitl.scenario import Scenario
from sitl.sensors import SensorSuite
from sitl.thrusters import ThrusterBank

#: seeds derived from the scenario's estimation seed, one per random stream
FILTER_SEED_OFFSET = 7919
DISTURBANCE_SEED_OFFSET = 104729


class SimulatedVehicle:
    """Plant, thrusters (when the scenario flies through them), sensors (when the autopilot
    estimates) and the white disturbance of ``[plant] disturbance_accel_psd``."""

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        self.step_s = scenario.step_s
        self.plant = Plant(
            scenario.plant_model(), scenario.step_s, eta0=scenario.initial_eta, nu0=scenario.initial_nu, current=scenario.current()
        )
        self.layout = ThrusterLayout.from_specs(scenario.vehicle.thrusters) if scenario.actuators.mode == "thrusters" else None
        self.bank = ThrusterBank(self.layout) if self.layout is not None else None
        spec = scenario.estimation
        self.suite = None
        if spec.mode == "ekf":
            self.suite = SensorSuite(
                spec.sensors,
                seed=spec.seed,
                water_density_kg_m3=spec.filter.water_density_kg_m3,
                surface_pressure_pa=spec.filter.surface_pressure_pa,
                gps_max_depth_m=spec.filter.gps_max_depth_m,
            )
        self._disturbance = spec.disturbance_psd
        self._disturbance_rng = np.random.default_rng(spec.seed + DISTURBANCE_SEED_OFFSET)
        self._M = self.plant.model.M
        # the white noise's standard deviation per step, the same expression every step
        self._disturbance_sigma = None if self._disturbance is None else np.sqrt(self._disturbance / self.step_s)
        #: the wrench the plant flew the last step under (disturbance included): what makes
        #: the accelerations an IMU measures now, at the end of that step
        self.last_wrench_body = np.zeros(6)
        self._nu_dot: np.ndarray | None = None  # ν̇ now, once asked for (until the next step)
        self._nu_dot_now = lambda: self.nu_dot_body

    @property
    def t(self) -> float:
        """The plant's time in whole µs, as the HIL link carries it."""
        return wire_time(self.plant.t)

    @property
    def eta_ned(self) -> np.ndarray:
        return self.plant.eta_ned

    @property
    def nu_body(self) -> np.ndarray:
        return self.plant.nu_body

    @property
    def nu_dot_body(self) -> np.ndarray:
        """ν̇ now (6,), m/s² and rad/s² in body: the model's derivative at the present state
        under the wrench of the step that ended here (the thrusters' and the disturbance's).
        Computed once per step, when first asked for (read-only)."""
        if self._nu_dot is None:
            plant = self.plant
            x = np.concatenate((plant.eta_ned, plant.nu_body))
            nu_dot = state_derivative(x, self.last_wrench_body, np.asarray(plant.current_ned(), dtype=np.float64), plant.model.packed)[6:12]
            nu_dot.flags.writeable = False
            self._nu_dot = nu_dot
        return self._nu_dot

    def sense(self) -> list[Sample]:
        """Measure the true state now; the samples whose delivery time has come."""
        self.measure()
        return self.deliver()

    def measure(self) -> None:
        """:meth:`sense`'s first half: every sample due now taken from the true state."""
        if self.suite is not None:
            self.suite.measure(self.t, self.plant.eta_ned, self.plant.nu_body, self._nu_dot_now)  # ν̇ only when an IMU is due

    def deliver(self) -> list[Sample]:
        """:meth:`sense`'s second half: the samples whose delivery time has come."""
        return [] if self.suite is None else self.suite.deliver(self.t)

    def deliver_next(self) -> list[Sample]:
        """What :meth:`deliver` will give after the next step, taken now: with
        :attr:`measures_late`, everything delivered then was measured by now."""
        return [] if self.suite is None else self.suite.deliver(wire_time(self.plant.next_t))

    @property
    def measures_late(self) -> bool:
        """Whether every sensor's latency is at least half a step: then nothing measured at
        a step is delivered at that step, so :meth:`measure` may follow :meth:`deliver`
        (after the frame is out, while the autopilot works) with the same samples."""
        return self.suite is not None and all(m.latency_s >= 0.5 * self.step_s for m in self.suite.models)

    def actuate(self, *, tau_body: np.ndarray | None = None, pwm_wire_us: np.ndarray | None = None) -> np.ndarray:
        """The wrench on the plant over the coming step: the thrusters' mean wrench for the
        wire commands, or ``tau_body`` as it is with ideal actuators."""
        if self.bank is None:
            if tau_body is None:
                raise ValueError("ideal actuators take a wrench")
            return np.asarray(tau_body, dtype=np.float64)
        if pwm_wire_us is None:
            raise ValueError("thrusters take wire commands (PWM µs)")
        return self.bank.step(pwm_wire_us, self.step_s)

    def advance(self, wrench_body: np.ndarray) -> None:
        """One plant step under ``wrench_body`` plus the disturbance."""
        if self._disturbance_sigma is not None:  # white acceleration noise: the filter's process noise, made real
            wrench_body = wrench_body + self._M @ (self._disturbance_sigma * self._disturbance_rng.standard_normal(6))
        self.plant.advance(wrench_body)
        self.last_wrench_body = np.asarray(wrench_body, dtype=np.float64).copy()
        self._nu_dot = None


def build_autopilot(scenario: Scenario, law_name: str, *, mode: Mode | None = Mode.AUTO, armed: bool = True) -> Autopilot:
    """The autopilot ``scenario`` describes, flying ``law_name``; by default armed in AUTO on
    the scenario's mission if it has one (as `run` uploads it), else on its reference, from
    its first cycle (what ``compare`` flies). The filter
    starts from the scenario's initial state, off by a seeded draw from its initial
    covariance when ``[estimation] initial_error`` (the default)."""
    autopilot = build_from_config(scenario.autopilot, law_name, x0=initial_estimate(scenario), mode=None, armed=False)
    if scenario.mission:  # as a ground station's upload leaves it: AUTO flies the mission
        autopilot.set_mission(mission_waypoints(scenario))
        autopilot.params.set("AUTO_TRAJ", AUTO_MISSION)
    return start(autopilot, mode, armed)


def mission_waypoints(scenario: Scenario) -> tuple[Waypoint, ...]:
    """The scenario's ``[mission]`` as the vehicle holds it after an upload (item 0 is home,
    so the waypoints are items 1..N)."""
    return tuple(Waypoint(np.asarray(p, dtype=np.float64), scenario.mission_hold_s, seq=i + 1) for i, p in enumerate(scenario.mission))


def initial_estimate(scenario: Scenario) -> np.ndarray | None:
    """Where the scenario's filter starts ([eta, nu], (12,)): the true initial state, off by
    a seeded draw from the filter's initial covariance when ``initial_error``."""
    spec = scenario.estimation
    if spec.mode != "ekf":
        return None
    x_true = np.concatenate((scenario.initial_eta, scenario.initial_nu))
    rng = np.random.default_rng(spec.seed + FILTER_SEED_OFFSET)
    return x_true + (spec.filter.initial_sigma * rng.standard_normal(12) if spec.initial_error else 0.0)


def warm_up(scenario: Scenario, steps: int = 3) -> None:
    """Step a throwaway copy of the simulated vehicle, so that the plant's compiled kernels
    (seconds on a fresh machine) are ready before the first real step."""
    vehicle = SimulatedVehicle(scenario)
    for _ in range(steps):
        vehicle.sense()
        if vehicle.layout is None:
            wrench = vehicle.actuate(tau_body=np.zeros(6))
        else:
            neutral = np.array([t.curve.neutral_pwm_us for t in vehicle.layout.thrusters])
            wrench = vehicle.actuate(pwm_wire_us=neutral)
        vehicle.advance(wrench)
