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

from autopilot.allocation import ALLOCATORS, ThrusterLayout
from autopilot.allocation.commands import CommandCodec
from autopilot.config import Table
from autopilot.control import AXES, LAWS, ControlLaw, MatchedDynamics, build_law
from autopilot.errors import ConfigError, UnknownNameError
from autopilot.estimation.config import EstimatorConfig, estimator_config_from_table
from autopilot.model.vehicle import FIDELITIES, VehicleModel, VehicleParams
from autopilot.reference import Reference, reference_from_config
from drivers.configfiles import load_vehicle, read_toml, resolve
from sitl.environment import ConstantCurrent, Current, GaussMarkovCurrent
from sitl.sensors import SensorModel, default_model, sensor_model_from_table

ANGLE_AXES = {"phi", "theta", "psi"}


#: Where the local NED frame is when a scenario does not say: Trondheimsfjorden, off NTNU's
#: marine robotics lab (63.44 N, 10.40 E), at sea level.
DEFAULT_ORIGIN = (63.4400, 10.4000, 0.0)


@dataclass(frozen=True)
class MetricsSpec:
    transient_s: float
    settling_fraction: float
    settling_floor: np.ndarray  # per controlled axis, SI (m, rad)


@dataclass(frozen=True)
class ActuatorSpec:
    """``ideal``: the plant gets the law's wrench. ``thrusters``: the wrench is allocated
    (``allocator``), turned into PWM commands (with ``slew_rate_n_per_s``) and flown through
    the vehicle's thrusters (curve, lag, saturation)."""

    mode: str = "ideal"
    allocator: str = "priority"
    slew_rate_n_per_s: float | None = None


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
class ControlSpec:
    laws: tuple[str, ...]
    axes: tuple[str, ...]
    dynamics: MatchedDynamics
    model_fidelity: str
    overrides: Mapping[str, Mapping[str, np.ndarray]]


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
        return None if self.current_table is None else _current_from_table(Table(self.current_table, source=self.source, path="plant.current"), seed)


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Read and validate a scenario file (a name in ``configs/scenarios`` or a path)."""
    path = resolve("scenarios", name_or_path)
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
        _current_from_table(current_raw, 0)  # validate now, build per run
        current_table = dict(current_raw.raw)
    plant.reject_unknown()

    reference = reference_from_config(top.table("reference"))

    ctl = top.table("control", required=False)
    laws = ctl.strings("laws", ["computed-torque", "pd"])
    for law in laws:
        if law not in LAWS:
            raise UnknownNameError(f"unknown control law {law!r}; known: {', '.join(sorted(LAWS))}", source=source, key="control.laws")
    if not laws:
        raise ctl.error("laws", "must name at least one law")
    axes = tuple(ctl.strings("axes", ["x", "y", "z", "psi"], choices=AXES))
    if not axes:
        raise ctl.error("axes", "must name at least one axis")
    n = len(axes)
    omega = ctl.vector("natural_frequency_rad_s", n, 1.0, min=1e-3, max=100.0, broadcast=True)
    zeta = ctl.vector("damping_ratio", n, 1.0, min=0.05, max=10.0, broadcast=True)
    model_fidelity = ctl.string("model_fidelity", fidelity, choices=FIDELITIES)
    overrides: dict[str, dict[str, np.ndarray]] = {}
    if ctl.has("gains"):
        gains = ctl.table("gains")
        for law in list(gains.raw):
            if law not in laws:
                raise gains.error(law, f"gains for a law not in control.laws ({', '.join(laws)})")
            law_table = gains.table(law)
            overrides[law] = {key: _expand(axes, law_table.vector(key, n, min=0.0)) for key in list(law_table.raw)}
    ctl.reject_unknown()
    control = ControlSpec(
        laws=tuple(laws),
        axes=axes,
        dynamics=MatchedDynamics(_expand(axes, omega), _expand(axes, zeta)),
        model_fidelity=model_fidelity,
        overrides=overrides,
    )

    act = top.table("actuators", required=False)
    actuators = ActuatorSpec(
        mode=act.string("mode", "ideal", choices=("ideal", "thrusters")),
        allocator=act.string("allocator", "priority", choices=ALLOCATORS),
        slew_rate_n_per_s=act.number("slew_rate_n_per_s", None, min=0.0, min_exclusive=True) if act.has("slew_rate_n_per_s") else None,
    )
    act.reject_unknown()
    if actuators.mode == "thrusters":
        check_thruster_layout(vehicle, axes, source)

    estimation = _estimation_from_tables(top, fidelity)

    org = top.table("origin", required=False)
    origin = (
        org.number("lat_deg", DEFAULT_ORIGIN[0], min=-89.0, max=89.0),
        org.number("lon_deg", DEFAULT_ORIGIN[1], min=-180.0, max=180.0),
        org.number("alt_m", DEFAULT_ORIGIN[2], min=-500.0, max=9000.0),
    )
    org.reject_unknown()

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
    )
    for law in laws:  # build each law once now, so that bad gains fail at load time
        scenario.law(law)
    return scenario


def check_thruster_layout(vehicle: VehicleParams, axes: tuple[str, ...], source: str) -> None:
    """A vehicle flown through its thrusters needs some, each with a curve, able to act on ``axes``."""
    if not vehicle.thrusters:
        raise ConfigError(f"vehicle {vehicle.name!r} has no thrusters to fly with", source=source, key="actuators.mode")
    try:
        layout = ThrusterLayout.from_specs(vehicle.thrusters)
        layout.wrench_dofs(axes)
        CommandCodec(layout)
    except ConfigError as exc:
        raise ConfigError(f"vehicle {vehicle.name!r}: {exc}", source=source, key="actuators.mode") from exc


def _estimation_from_tables(top: Table, fidelity: str) -> EstimationSpec:
    est = top.table("estimation", required=False)
    mode = est.string("mode", "ekf", choices=("ekf", "truth"))
    seed = est.integer("seed", 0, min=0)
    initial_error = est.boolean("initial_error", True)
    filter_raw = {k: v for k, v in est.raw.items() if k not in ("mode", "seed", "initial_error")}
    for key in ("mode", "seed", "initial_error"):
        est._used.add(key)
    for key in filter_raw:
        est._used.add(key)
    est.reject_unknown()
    config = estimator_config_from_table(Table(filter_raw, source=top.source, path="estimation"))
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


def _expand(axes: tuple[str, ...], values: np.ndarray) -> np.ndarray:
    """Per-controlled-axis values → (6,) over eta, zero on uncontrolled axes."""
    out = np.zeros(6)
    for axis, value in zip(axes, values):
        out[AXES.index(axis)] = value
    return out


def _current_from_table(t: Table, seed: int) -> Current:
    kind = t.string("kind", "constant", choices=("constant", "gauss-markov"))
    speed = t.number("speed_m_s", min=0.0, max=5.0)
    direction = math.radians(t.number("direction_deg", 0.0, min=-360.0, max=360.0))
    if kind == "constant":
        current: Current = ConstantCurrent(speed, direction, t.number("vertical_m_s", 0.0, min=-1.0, max=1.0))
    else:
        current = GaussMarkovCurrent(
            mean_speed_m_s=speed,
            direction_rad=direction,
            time_constant_s=t.number("time_constant_s", 60.0, min=0.1),
            speed_sigma_m_s=t.number("speed_sigma_m_s", 0.05, min=0.0, max=2.0),
            direction_sigma_rad_per_sqrt_s=math.radians(t.number("direction_sigma_deg_per_sqrt_s", 0.5, min=0.0, max=90.0)),
            seed=t.integer("seed", seed, min=0),
        )
    t.reject_unknown()
    return current
