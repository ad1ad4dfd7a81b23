"""Scenarios: a vehicle, a reference, the laws to compare and how to score them, as data.

A scenario file (``configs/scenarios/*.toml``)::

    name = "seed-path1"
    duration_s = 100.0
    step_s = 0.01                      # plant step and control period

    [plant]
    vehicle = "seed-auv"               # a name in configs/vehicles/ or a path
    fidelity = "seed"                  # "seed" or "full"
    initial_eta = [0, 0, 0, 0, 0, 0]   # NED m and deg
    initial_nu = [0, 0, 0, 0, 0, 0]    # body m/s and deg/s
    [plant.current]                    # optional; needs fidelity "full"
    kind = "constant"                  # or "gauss-markov"
    speed_m_s = 0.3
    direction_deg = 90

    [reference]
    kind = "seed-path1"                # see autopilot.reference.REFERENCES

    [control]
    laws = ["computed-torque", "pd"]
    axes = ["x", "y", "z", "psi"]
    natural_frequency_rad_s = 1.0      # one, or one per controlled axis
    damping_ratio = 1.0
    model_fidelity = "seed"            # the model the computed-torque law uses; default: the plant's
    [control.gains.pd]                 # optional explicit gains per controlled axis
    gamma1 = [...]

    [actuators]
    mode = "ideal"                     # or "thrusters": allocate, command, fly the vehicle's thrusters
    allocator = "priority"             # or "pseudo-inverse"
    slew_rate_n_per_s = 400.0          # optional autopilot-side rate limit per thruster

    [estimation]                       # optional; see autopilot.estimation.config
    mode = "ekf"                       # or "truth": feed the laws the true state
    seed = 0                           # the sensors' noise
    fusion_delay_s = 0.3
    [sensors.dvl]                      # optional: one sensor's model (the others keep the defaults;
    dropouts = [[40.0, 50.0]]          # enabled = false removes one): no bottom lock 40-50 s

    [metrics]
    transient_s = 30.0                 # "max error after the transient" starts here
    settling_fraction = 0.02
    settling_floor = [0.05, 0.05, 0.05, 1.0]   # per axis, m or deg
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from autopilot.config import Table
from autopilot.configfiles import load_vehicle, read_toml, resolve
from autopilot.configuration import (
    DEFAULT_ORIGIN,
    ActuatorSpec,
    AutopilotConfig,
    ControlSpec,
    actuators_from_table,
    control_from_table,
    load_autopilot,
    origin_from_table,
    with_sensor_delays,
)
from autopilot.control import ControlLaw, build_law
from autopilot.errors import ConfigError
from autopilot.estimation.config import EstimatorConfig, estimator_config_from_table
from autopilot.model.vehicle import FIDELITIES, VehicleModel, VehicleParams
from autopilot.reference import Reference, reference_from_config
from sitl.environment import Current, current_from_table
from sitl.sensors import SensorModel, default_model, sensor_model_from_table

#: the failsafes a scenario may expect (``expect_failsafes``)
FAILSAFE_NAMES = ("gcs", "ekf", "sensors", "watchdog")

ANGLE_AXES = {"phi", "theta", "psi"}


@dataclass(frozen=True)
class MetricsSpec:
    transient_s: float
    settling_fraction: float
    settling_floor: np.ndarray  # per controlled axis, SI (m, rad)


@dataclass(frozen=True)
class EstimationSpec:
    """``ekf``: the laws fly on the navigation filter's estimate from simulated sensors
    (the default); ``truth``: they are fed the plant's true state (for comparison)."""

    mode: str = "ekf"
    filter: EstimatorConfig | None = None
    sensors: tuple[SensorModel, ...] = ()
    seed: int = 0
    initial_error: bool = True  # start the filter off by a draw from its initial covariance
    disturbance_psd: np.ndarray | None = None  # white acceleration noise on the plant (6,)


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. :meth:`plant_model`, :meth:`law` and :meth:`current` build fresh objects."""

    name: str
    description: str
    source: str
    duration_s: float
    step_s: float
    vehicle: VehicleParams
    fidelity: str
    initial_eta: np.ndarray
    initial_nu: np.ndarray
    reference: Reference
    control: ControlSpec
    metrics: MetricsSpec
    current_table: Mapping[str, Any] | None = None
    actuators: ActuatorSpec = ActuatorSpec()
    estimation: EstimationSpec = EstimationSpec()
    origin: tuple[float, float, float] = DEFAULT_ORIGIN  # NED origin: latitude, longitude (deg), altitude (m)
    mission: tuple[tuple[float, float, float], ...] = ()  # waypoints (NED, m) a ground station uploads
    mission_hold_s: float = 0.0
    #: the vehicle the plant simulates when it is not the one the autopilot's model knows
    #: (model error, in campaigns); None: the same vehicle
    plant_vehicle: VehicleParams | None = None
    #: the autopilot file the scenario names (``autopilot = "..."``); None: its own tables
    autopilot_source: str | None = None
    #: parameter defaults of the named autopilot file
    param_defaults: Mapping[str, float] | None = None
    #: failsafes the scenario means to trigger (a flight they cut short is still as planned)
    expected_failsafes: tuple[str, ...] = ()

    @property
    def autopilot(self) -> AutopilotConfig:
        """What the vehicle's autopilot runs: the scenario less what only a simulation has.
        The filter is told the sensors' latencies: the named autopilot file's, or (inline)
        the simulated sensors' own, as a vehicle's would be measured."""
        estimation = None
        if self.estimation.mode == "ekf":
            estimation = self.estimation.filter
            if self.autopilot_source is None:
                estimation = with_sensor_delays(estimation, {m.name: m.latency_s for m in self.estimation.sensors})
        return AutopilotConfig(
            name=self.name, source=self.autopilot_source or self.source, vehicle=self.vehicle, step_s=self.step_s,
            control=self.control, actuators=self.actuators, estimation=estimation, origin=self.origin,
            initial_eta=np.array(self.initial_eta), trajectory=self.reference, param_defaults=dict(self.param_defaults or {}),
            description=self.description,
        )

    @property
    def steps(self) -> int:
        return int(round(self.duration_s / self.step_s))

    def plant_model(self) -> VehicleModel:
        return VehicleModel(self.plant_vehicle or self.vehicle, self.fidelity)

    def law(self, name: str) -> ControlLaw:
        model = VehicleModel(self.vehicle, self.control.model_fidelity)
        return build_law(
            name,
            model=model,
            axes=self.control.axes,
            dynamics=self.control.dynamics,
            overrides=dict(self.control.overrides.get(name, {})),
        )

    def current(self, seed: int = 0) -> Current | None:
        return None if self.current_table is None else current_from_table(Table(self.current_table, source=self.source, path="plant.current"), seed)


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Read and validate a scenario file (a name in ``configs/scenarios`` or a path)."""
    from sitl.swarm import is_swarm_file  # (sitl.swarm builds on this module)

    path = resolve("scenarios", name_or_path)
    if is_swarm_file(path):
        raise ConfigError(f"{path}: a swarm, not one vehicle: `auvbridge run {Path(path).stem}` flies it")
    return scenario_from_config(read_toml(path), source=str(path))


def scenario_from_config(raw: Mapping[str, Any], *, source: str) -> Scenario:
    top = Table(raw, source=source)
    name = top.string("name")
    description = top.string("description", "")
    duration = top.number("duration_s", min=0.0, min_exclusive=True, max=1e6)
    step = top.number("step_s", 0.01, min=1e-5, max=1.0)
    if duration / step > 1e8:
        raise top.error("duration_s", f"{duration / step:.3g} steps is more than 1e8")

    plant = top.table("plant")
    vehicle = load_vehicle(plant.string("vehicle"), relative_to=source)
    fidelity = plant.string("fidelity", "full", choices=FIDELITIES)
    eta0 = plant.vector("initial_eta", 6, [0.0] * 6, min=-1e6, max=1e6)
    eta0[3:6] = np.radians(eta0[3:6])
    if abs(eta0[4]) >= math.radians(89.0):
        raise plant.error("initial_eta", "initial pitch must be within ±89 deg")
    nu0 = plant.vector("initial_nu", 6, [0.0] * 6, min=-1e3, max=1e3)
    nu0[3:6] = np.radians(nu0[3:6])
    if plant.has("disturbance_accel_psd"):
        plant.vector("disturbance_accel_psd", 6, min=0.0, broadcast=True)  # read again with the estimation
    current_table = None
    if plant.has("current"):
        if fidelity != "full":
            raise plant.error("current", "a current needs fidelity = \"full\" (the seed's model has no disturbance)")
        current_raw = plant.table("current")
        current_from_table(current_raw, 0)  # validate now, build per run
        current_table = dict(current_raw.raw)
    plant.reject_unknown()

    reference = reference_from_config(top.table("reference"))

    autopilot_file = None
    if top.has("autopilot"):
        autopilot_file = load_autopilot(_relative(top.string("autopilot"), source))
        for key in ("control", "actuators", "origin"):
            if top.has(key):
                raise top.error(key, f"comes from the autopilot file {autopilot_file.source}; set it there")
        if autopilot_file.vehicle.name != vehicle.name:
            raise top.error("autopilot", f"the autopilot knows vehicle {autopilot_file.vehicle.name!r}, the plant flies {vehicle.name!r}")
        control, actuators, origin = autopilot_file.control, autopilot_file.actuators, autopilot_file.origin
    else:
        control = control_from_table(top.table("control", required=False), fidelity)
        actuators = actuators_from_table(top.table("actuators", required=False), vehicle, control.axes, source)
        origin = origin_from_table(top.table("origin", required=False))
    axes = control.axes
    n = len(axes)
    laws = control.laws

    estimation = _estimation_from_tables(top, fidelity, autopilot_file.estimation if autopilot_file is not None else None)

    mis = top.table("mission", required=False)
    mission = []
    for i, wp in enumerate(mis._get("waypoints", [])):
        if not (isinstance(wp, list) and len(wp) == 3 and all(isinstance(v, (int, float)) and math.isfinite(v) for v in wp)):
            raise mis.error(f"waypoints[{i}]", "must be [north_m, east_m, down_m]")
        if wp[2] < 0:
            raise mis.error(f"waypoints[{i}]", "down_m must be >= 0 (at or below the surface)")
        mission.append((float(wp[0]), float(wp[1]), float(wp[2])))
    mission_hold = mis.number("hold_s", 0.0, min=0.0, max=3600.0)
    mis.reject_unknown()

    met = top.table("metrics", required=False)
    floor = met.vector("settling_floor", n, [0.05 if a not in ANGLE_AXES else 1.0 for a in axes], min=0.0)
    floor = np.array([math.radians(f) if a in ANGLE_AXES else f for a, f in zip(axes, floor)])
    metrics = MetricsSpec(
        transient_s=met.number("transient_s", min(30.0, 0.5 * duration), min=0.0, max=duration),
        settling_fraction=met.number("settling_fraction", 0.02, min=0.0, max=1.0),
        settling_floor=floor,
    )
    met.reject_unknown()
    expected = tuple(top.strings("expect_failsafes", [], choices=FAILSAFE_NAMES))
    top.reject_unknown()

    scenario = Scenario(
        name=name,
        description=description,
        source=source,
        duration_s=duration,
        step_s=step,
        vehicle=vehicle,
        fidelity=fidelity,
        initial_eta=eta0,
        initial_nu=nu0,
        reference=reference,
        control=control,
        metrics=metrics,
        current_table=current_table,
        actuators=actuators,
        estimation=estimation,
        origin=origin,
        mission=tuple(mission),
        mission_hold_s=mission_hold,
        autopilot_source=autopilot_file.source if autopilot_file is not None else None,
        param_defaults=dict(autopilot_file.param_defaults) if autopilot_file is not None else None,
        expected_failsafes=expected,
    )
    for law in laws:  # build each law once now, so that bad gains fail at load time
        scenario.law(law)
    return scenario


def _relative(name: str, source: str) -> str:
    """A path in a scenario is relative to the scenario's file; a bare name is a config name."""
    if "/" in name or name.endswith(".toml"):
        candidate = Path(name)
        if not candidate.is_absolute() and not candidate.exists():
            return str(Path(source).parent / candidate)
    return name


def _estimation_from_tables(top: Table, fidelity: str, given: EstimatorConfig | None = None) -> EstimationSpec:
    """``[estimation]`` and ``[sensors]``. With ``given`` (the filter of a named autopilot
    file) the scenario's ``[estimation]`` holds only what a simulation decides: ``mode``,
    ``seed`` and ``initial_error``."""
    est = top.table("estimation", required=False)
    mode = est.string("mode", "ekf", choices=("ekf", "truth"))
    seed = est.integer("seed", 0, min=0)
    initial_error = est.boolean("initial_error", True)
    filter_raw = {k: v for k, v in est.raw.items() if k not in ("mode", "seed", "initial_error")}
    if given is not None and filter_raw:
        raise est.error(sorted(filter_raw)[0], "the filter's settings come from the autopilot file; set them there")
    for key in ("mode", "seed", "initial_error"):
        est._used.add(key)
    for key in filter_raw:
        est._used.add(key)
    est.reject_unknown()
    config = given if given is not None else estimator_config_from_table(Table(filter_raw, source=top.source, path="estimation"))
    # the plant carries the filter's sensors with the default models; a [sensors.NAME] table
    # replaces that sensor's model (or adds a sensor), and `enabled = false` removes it
    models = {s.name: default_model(s.kind, s.name) for s in config.sensors}
    sensors_table = top.table("sensors", required=False)
    for name in list(sensors_table.raw):
        table = sensors_table.table(name)
        if not table.boolean("enabled", True):
            models.pop(name, None)
            continue
        if not table.has("kind") and name in models:
            table.raw = dict(table.raw, kind=models[name].kind)
        models[name] = sensor_model_from_table(name, table)
    sensors_table.reject_unknown()
    models = tuple(models.values())
    disturbance = None
    plant = top.table("plant")
    if plant.has("disturbance_accel_psd"):
        disturbance = plant.vector("disturbance_accel_psd", 6, min=0.0, broadcast=True)
    return EstimationSpec(mode, config, models, seed, initial_error, disturbance)
