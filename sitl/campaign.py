"""Campaigns: many SITL runs of one scenario, varied along configured axes, on Dask.

A campaign file (``configs/campaigns/*.toml``)::

    name = "seed-path1-model-error"
    scenario = "seed-path1"            # the base scenario
    laws = ["computed-torque", "pd"]   # each sample is flown by every law (paired)
    samples = 250                      # random draws per grid point
    seed = 1
    estimation = "truth"               # optional: override the scenario's (truth | ekf)
    actuators = "thrusters"            # optional: override the scenario's (ideal | thrusters:
                                       # the vehicle's T200s, allocation, curve, lag and limits)
    fidelity = "full"                  # optional: the plant's and the laws' model fidelity
    duration_s = 100.0                 # optional

    [model_error]                      # the plant's coefficients scaled, the laws' model kept
    mass = { uniform = [0.8, 1.2] }    # mass and inertia together
    added_mass = { uniform = [0.8, 1.2] }  # each diagonal coefficient on its own
    damping = { normal = [1.0, 0.1] }  # each axis's linear and quadratic coefficient
    buoyancy = 1.0                     # a number: fixed

    [current]                          # a current (fidelity "full" only)
    kind = "constant"                  # or "gauss-markov": the speed a first-order Gauss-Markov
    speed_m_s = { uniform = [0.0, 0.3] }   # process about this mean, the direction a random walk
    direction_deg = { uniform = [0.0, 360.0] }
    # gauss-markov only (numbers): time_constant_s, speed_sigma_m_s, direction_sigma_deg_per_sqrt_s

    [sensors]
    noise_scale = { uniform = [0.5, 2.0] }   # every sensor's noise (estimation "ekf")

    [filter]                           # the navigation filter's settings (estimation "ekf")
    accel_psd_scale = 25.0             # its process noise (white acceleration, per axis)
                                       # scaled: a filter told how far its model may be off

    [gains]
    natural_frequency_rad_s = { grid = [0.5, 1.0, 2.0] }   # all controlled axes
    damping_ratio = 1.0

    [report]
    rms_bound = [1.0, 1.0, 0.5, 2.0]   # per controlled axis (m, deg): a run met the bound when
                                       # its largest error after the transient is within it
    divergence_bound = [20, 20, 20, 90]  # per controlled axis (m, deg): a run diverged when its
                                       # largest error after the transient is above it (or its
                                       # state went non-finite); default 20 m and 90 deg

    [conditions.t200-ekf]              # optional: named conditions, each flown on every sample
    description = "T200 limits, estimator in the loop"
    actuators = "thrusters"            # a condition's key replaces the campaign's (a table whole):
    estimation = "ekf"                 # scenario, description, samples, estimation, actuators,
                                       # fidelity, duration_s, model_error, current, sensors,
                                       # filter, gains

A distribution is a number (fixed), ``{ uniform = [low, high] }``, ``{ normal = [mean,
sigma] }`` or ``{ grid = [values...] }``; grids form a Cartesian product, and each grid
point gets ``samples`` random draws. Sample ``i`` draws from ``numpy.random.default_rng([seed,
i])`` alone, so a run is the same whether it runs first or last, alone or in a cluster, and
an interrupted campaign resumes to the same results.

The runs are paired: every law flies every sample, and what a sample varies (the model
error, the current, the sensor noise and the Gauss-Markov current's own randomness) does not
depend on the law. With estimation "ekf" the sensors' noise is seeded per sample
(:func:`sample_seed`), the same for every law, grid point and condition. With conditions a
run's id is ``CONDITION-g<grid>-s<sample>-<law>`` and its row has a ``condition`` column;
without them the ids and columns are as they always were (``g<grid>-s<sample>-<law>``).

The statistics (what diverged, the shares within bound, win counts with Wilson intervals)
are :mod:`sitl.campaign_stats`'s; :func:`write_report` writes them as ``summary.json`` beside
``report.md``, with the seed's claim per condition and, for a sweep of
``gains.natural_frequency_rad_s`` against a model-error grid, each law's stability boundary.
"""

from __future__ import annotations

import csv
import itertools
import math
import os
import time
import traceback
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import numpy as np

from autopilot.config import Table
from autopilot.control.base import AXES
from autopilot.control.gains import MatchedDynamics
from autopilot.errors import AuvbridgeError, ConfigError
from autopilot.model.vehicle import FIDELITIES, VehicleParams
from sitl.scenario import Scenario

MODEL_ERROR_GROUPS = ("mass", "added_mass", "damping", "buoyancy")
ANGLE_AXES = ("phi", "theta", "psi")

#: a run diverged when an axis's largest error after the transient is above this (m, deg):
#: the seed's path 1 is a circle of radius 20 m, and a vehicle 20 m off it has lost the path
DEFAULT_DIVERGENCE_BOUND = {"position": 20.0, "angle": 90.0}

#: what a condition may set (replacing the campaign's key of the same name, a table whole)
CONDITION_KEYS = ("description", "scenario", "samples", "estimation", "actuators", "fidelity", "duration_s", "model_error", "current", "sensors",
                  "filter", "gains")


class CampaignError(AuvbridgeError, RuntimeError):
    """A campaign that cannot run (no scheduler, a results file of another campaign)."""


# ------------------------------------------------------------------------------------------
# distributions and the campaign file


@dataclass(frozen=True)
class Distribution:
    kind: str  # fixed | uniform | normal | grid
    values: tuple[float, ...]

    def draw(self, rng: np.random.Generator, size: int = 1) -> np.ndarray:
        if self.kind == "fixed":
            return np.full(size, self.values[0])
        if self.kind == "uniform":
            return rng.uniform(self.values[0], self.values[1], size)
        if self.kind == "normal":
            return rng.normal(self.values[0], self.values[1], size)
        raise AssertionError("grid values are not drawn")

    @property
    def is_grid(self) -> bool:
        return self.kind == "grid"


def distribution(t: Table, name: str, default: float | None = None, *, min: float | None = None, max: float | None = None) -> Distribution | None:
    if not t.has(name):
        return None if default is None else Distribution("fixed", (float(default),))
    raw = t._get(name, None)
    where = t.key(name)

    def check(values):
        for v in values:
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise ConfigError(f"must be finite numbers, got {values!r}", source=t.source, key=where)
            if (min is not None and v < min) or (max is not None and v > max):
                raise ConfigError(f"values must be within [{min}, {max}], got {v}", source=t.source, key=where)
        return tuple(float(v) for v in values)

    if isinstance(raw, (int, float)) and not isinstance(raw, bool):
        return Distribution("fixed", check([raw]))
    if isinstance(raw, Mapping) and len(raw) == 1:
        (kind, values), = raw.items()
        if kind in ("uniform", "normal") and isinstance(values, list) and len(values) == 2:
            if kind == "uniform":
                vals = check(values)
                if vals[0] > vals[1]:
                    raise ConfigError("uniform = [low, high] needs low <= high", source=t.source, key=where)
            else:
                vals = tuple(float(v) for v in values)
                if not (math.isfinite(vals[0]) and math.isfinite(vals[1]) and vals[1] >= 0):
                    raise ConfigError("normal = [mean, sigma] needs a finite mean and sigma >= 0", source=t.source, key=where)
            return Distribution(kind, vals)
        if kind == "grid" and isinstance(values, list) and values:
            return Distribution("grid", check(values))
    raise ConfigError(
        f"must be a number, {{ uniform = [low, high] }}, {{ normal = [mean, sigma] }} or {{ grid = [values] }}, got {raw!r}",
        source=t.source, key=where,
    )


@dataclass(frozen=True)
class CampaignSpec:
    name: str
    source: str
    scenario: str
    laws: tuple[str, ...]
    samples: int
    seed: int
    estimation: str | None
    duration_s: float | None
    model_error: dict[str, Distribution]
    current_speed: Distribution | None
    current_direction_deg: Distribution | None
    noise_scale: Distribution | None
    natural_frequency: Distribution | None
    damping_ratio: Distribution | None
    rms_bound: tuple[float, ...] | None
    base: Scenario = field(repr=False, compare=False)
    actuators: str | None = None  # None: the scenario's
    fidelity: str | None = None  # None: the scenario's
    current_kind: str = "constant"
    #: a Gauss-Markov current's fixed keys (time_constant_s, speed_sigma_m_s, direction_sigma_deg_per_sqrt_s)
    current_options: Mapping[str, float] = field(default_factory=dict)
    #: per controlled axis of ``base`` (m, deg); None: :data:`DEFAULT_DIVERGENCE_BOUND`
    divergence_bound: tuple[float, ...] | None = None
    description: str = ""
    #: named conditions, each a campaign of its own (the same laws, seed and report; the same
    #: samples unless the condition sets its own: sample i is the same draw in every condition)
    conditions: tuple[tuple[str, "CampaignSpec"], ...] = ()
    #: the factor on the navigation filter's process noise (``[filter] accel_psd_scale``)
    filter_psd_scale: Distribution | None = None

    def condition(self, name: str) -> "CampaignSpec":
        """The condition ``name`` (``""``: this campaign itself when it has no conditions)."""
        if not name and not self.conditions:
            return self
        for key, spec in self.conditions:
            if key == name:
                return spec
        raise KeyError(f"campaign {self.name!r} has no condition {name!r}")

    def grid(self) -> list[dict[str, float]]:
        """The grid points: every combination of the grid-valued axes ({} if none)."""
        axes = {name: d for name, d in self._axes().items() if d is not None and d.is_grid}
        if not axes:
            return [{}]
        names = sorted(axes)
        return [dict(zip(names, combo)) for combo in itertools.product(*(axes[n].values for n in names))]

    def _axes(self) -> dict[str, Distribution | None]:
        out: dict[str, Distribution | None] = {f"model_error.{k}": v for k, v in self.model_error.items()}
        out |= {"current.speed_m_s": self.current_speed, "current.direction_deg": self.current_direction_deg,
                "sensors.noise_scale": self.noise_scale, "filter.accel_psd_scale": self.filter_psd_scale,
                "gains.natural_frequency_rad_s": self.natural_frequency,
                "gains.damping_ratio": self.damping_ratio}
        return out

    def runs(self) -> list["RunSpec"]:
        if self.conditions:
            return [replace(run, run_id=f"{name}-{run.run_id}", condition=name) for name, spec in self.conditions for run in spec.runs()]
        out = []
        for g, point in enumerate(self.grid()):
            for i in range(self.samples):
                for law in self.laws:
                    out.append(RunSpec(f"g{g}-s{i}-{law}", law, g, i, point))
        return out

    def axes(self) -> tuple[str, ...]:
        """Every controlled axis of any condition, in the order they first appear."""
        bases = [spec.base for _, spec in self.conditions] or [self.base]
        return tuple(dict.fromkeys(a for b in bases for a in b.control.axes))

    def bounds(self) -> tuple[dict[str, float], dict[str, float] | None]:
        """(divergence bound, rms bound) per axis name, in the result rows' units (m, deg)."""
        axes = self.base.control.axes
        divergence = {a: DEFAULT_DIVERGENCE_BOUND["angle" if a in ANGLE_AXES else "position"] for a in self.axes()}
        if self.divergence_bound is not None:
            divergence |= {a: float(v) for a, v in zip(axes, self.divergence_bound)}
        rms = None if self.rms_bound is None else {a: float(v) for a, v in zip(axes, self.rms_bound)}
        return divergence, rms


@dataclass(frozen=True)
class RunSpec:
    run_id: str
    law: str
    grid_index: int
    sample: int
    grid_point: dict[str, float]
    condition: str = ""  # "" when the campaign has no conditions


def campaign_from_config(raw: Mapping[str, Any], *, source: str, path: str = "") -> CampaignSpec:
    """A validated campaign; ``path`` prefixes the keys its errors name (a condition's table)."""
    from autopilot.configuration import check_thruster_layout
    from autopilot.control import LAWS
    from sitl.environment import current_from_table
    from sitl.scenario import load_scenario

    top = Table(raw, source=source, path=path)
    name = top.string("name")
    description = top.string("description", "")
    scenario_name = top.string("scenario")
    base = load_scenario(_relative(scenario_name, source))
    laws = tuple(top.strings("laws", list(base.control.laws)))
    if not laws:
        raise top.error("laws", "must name at least one law")
    for law in laws:
        if law not in LAWS:
            raise top.error("laws", f"unknown control law {law!r}; known: {', '.join(LAWS)}")
    samples = top.integer("samples", 1, min=1, max=1_000_000)
    seed = top.integer("seed", 0, min=0)
    estimation = top.string("estimation", None, choices=("truth", "ekf")) if top.has("estimation") else None
    actuators = top.string("actuators", None, choices=("ideal", "thrusters")) if top.has("actuators") else None
    fidelity = top.string("fidelity", None, choices=FIDELITIES) if top.has("fidelity") else None
    duration = top.number("duration_s", None, min=0.0, min_exclusive=True, max=1e5) if top.has("duration_s") else None
    if actuators == "thrusters":
        check_thruster_layout(base.vehicle, base.control.axes, source)
    me = top.table("model_error", required=False)
    model_error = {g: d for g in MODEL_ERROR_GROUPS if (d := distribution(me, g, min=0.0 if g != "damping" else None)) is not None}
    me.reject_unknown()
    cur = top.table("current", required=False)
    current_kind = cur.string("kind", "constant", choices=("constant", "gauss-markov"))
    current_speed = distribution(cur, "speed_m_s", min=0.0, max=5.0)
    current_direction = distribution(cur, "direction_deg", 0.0 if current_speed is not None else None, min=-360.0, max=360.0)
    current_options: dict[str, float] = {}
    if current_kind == "gauss-markov":
        if current_speed is None:
            raise cur.error("speed_m_s", "a gauss-markov current needs its mean speed")
        for key, lo, hi in (("time_constant_s", 0.1, 1e6), ("speed_sigma_m_s", 0.0, 2.0), ("direction_sigma_deg_per_sqrt_s", 0.0, 90.0)):
            if cur.has(key):
                current_options[key] = cur.number(key, min=lo, max=hi)
        current_from_table({"kind": current_kind, "speed_m_s": 0.0, **current_options}, 0, source=source)  # what the plant will build
    cur.reject_unknown()
    if current_speed is not None and (fidelity or base.fidelity) != "full":
        raise top.error("current", f"scenario {base.name!r} has fidelity {base.fidelity!r}; a current needs \"full\" (set fidelity = \"full\")")
    sen = top.table("sensors", required=False)
    noise = distribution(sen, "noise_scale", min=0.0, max=100.0)
    sen.reject_unknown()
    flt = top.table("filter", required=False)
    filter_psd_scale = distribution(flt, "accel_psd_scale", min=1e-6, max=1e6)
    flt.reject_unknown()
    if filter_psd_scale is not None and ((estimation or base.estimation.mode) != "ekf" or base.estimation.filter is None):
        raise top.error("filter", f"scenario {base.name!r} flies no navigation filter here (set estimation = \"ekf\")")
    gains = top.table("gains", required=False)
    wn = distribution(gains, "natural_frequency_rad_s", min=1e-3, max=100.0)
    zeta = distribution(gains, "damping_ratio", min=0.05, max=10.0)
    gains.reject_unknown()
    rep = top.table("report", required=False)
    n_axes = len(base.control.axes)
    bound = tuple(rep.vector("rms_bound", n_axes, min=0.0)) if rep.has("rms_bound") else None
    divergence = tuple(rep.vector("divergence_bound", n_axes, min=1e-9)) if rep.has("divergence_bound") else None
    rep.reject_unknown()
    conditions = _conditions(top, raw, source) if top.has("conditions") else ()
    top.reject_unknown()
    for law in laws:  # every law must build on the scenario (gains, axes), before anything flies
        try:
            base.law(law)
        except AuvbridgeError as exc:
            raise top.error("laws", f"{law!r} cannot fly scenario {base.name!r}: {exc}") from exc
    return CampaignSpec(name, source, scenario_name, laws, samples, seed, estimation, duration, model_error, current_speed,
                        current_direction, noise, wn, zeta, bound, base, actuators=actuators, fidelity=fidelity,
                        current_kind=current_kind, current_options=current_options, divergence_bound=divergence,
                        description=description, conditions=conditions, filter_psd_scale=filter_psd_scale)


def _conditions(top: Table, raw: Mapping[str, Any], source: str) -> tuple[tuple[str, CampaignSpec], ...]:
    """``[conditions.NAME]``: each a campaign of the top-level keys with the condition's in
    place; ``[report]`` stays the campaign's (its bounds go by axis name)."""
    table = top.table("conditions")
    if not table.raw:
        raise top.error("conditions", "must name at least one condition")
    out = []
    for cname in list(table.raw):
        cond = table.table(cname)
        for key in cond.raw:
            if key not in CONDITION_KEYS:
                raise cond.error(key, f"a condition may set only {', '.join(CONDITION_KEYS)}")
        if not cname.replace("-", "").replace("_", "").isalnum():
            raise table.error(cname, "a condition's name is letters, digits, '-' and '_'")
        # the report's bounds are the campaign's, per axis name (a condition may control other axes)
        merged = {k: v for k, v in raw.items() if k not in ("conditions", "description", "report")} | dict(cond.raw)
        out.append((cname, campaign_from_config(merged, source=source, path=f"conditions.{cname}")))
    return tuple(out)


def _flown_by(scenario: Scenario, laws: Iterable[str]) -> Scenario:
    """``scenario`` with ``laws`` among its control laws (the autopilot flies only those)."""
    missing = [law for law in laws if law not in scenario.control.laws]
    if not missing:
        return scenario
    return replace(scenario, control=replace(scenario.control, laws=tuple(scenario.control.laws) + tuple(missing)))


def _relative(name: str, source: str) -> str:
    candidate = Path(source).parent / name
    return str(candidate) if ("/" in name or name.endswith(".toml")) and candidate.is_file() else name


def load_campaign(name_or_path: str | Path) -> CampaignSpec:
    from autopilot.configfiles import read_toml, resolve

    path = resolve("campaigns", name_or_path)
    return campaign_from_config(read_toml(path), source=str(path))


# ------------------------------------------------------------------------------------------
# one run


@dataclass(frozen=True)
class Draw:
    """What a sample varies: the factors applied and their magnitude."""

    factors: dict[str, float]
    magnitude: float  # the largest |model-error factor - 1|


def perturbed_vehicle(vehicle: VehicleParams, factors: dict[str, np.ndarray | float]) -> VehicleParams:
    """``vehicle`` with its mass (and inertia), added mass (per diagonal coefficient, the
    off-diagonal terms by the geometric mean of theirs, which keeps M_A symmetric and
    positive semi-definite), damping (per axis) and buoyancy scaled."""
    mass = float(factors.get("mass", 1.0))
    am = np.broadcast_to(np.asarray(factors.get("added_mass", 1.0), dtype=np.float64), (6,))
    damping = np.broadcast_to(np.asarray(factors.get("damping", 1.0), dtype=np.float64), (6,))
    buoyancy = float(factors.get("buoyancy", 1.0))
    root = np.sqrt(am)
    return replace(
        vehicle,
        mass_kg=vehicle.mass_kg * mass,
        inertia_cg_kg_m2=vehicle.inertia_cg_kg_m2 * mass,
        weight_n=vehicle.weight_n * mass,
        added_mass=vehicle.added_mass * np.outer(root, root),
        damping_linear=vehicle.damping_linear * damping,
        damping_quadratic=vehicle.damping_quadratic * damping,
        buoyancy_n=vehicle.buoyancy_n * buoyancy,
    )


#: the random streams a sample seeds apart from its draws (:func:`sample_seed`)
SENSOR_STREAM, CURRENT_STREAM = 1, 2


def sample_seed(spec: CampaignSpec, run: RunSpec, stream: int) -> int:
    """A seed for one random stream of sample ``run.sample`` (the sensors' noise, a varying
    current): the same for every law, grid point and condition, so that paired runs meet the
    same noise and the same current, and a sweep compares like with like."""
    return int(np.random.SeedSequence([spec.seed, run.sample, stream]).generate_state(1, dtype=np.uint32)[0])


def draw(spec: CampaignSpec, run: RunSpec) -> tuple[Scenario, Draw]:
    """The run's scenario: the base (of the run's condition) with the sample's draws and the
    grid point applied; nothing in it depends on the law."""
    spec = spec.condition(run.condition)
    rng = np.random.default_rng([spec.seed, run.grid_index, run.sample])
    base = spec.base
    factors: dict[str, Any] = {}
    flat: dict[str, float] = {}
    for group in MODEL_ERROR_GROUPS:
        d = spec.model_error.get(group)
        key = f"model_error.{group}"
        per_coefficient = group in ("added_mass", "damping")
        if d is None:
            continue
        if d.is_grid:
            value = np.full(6 if per_coefficient else 1, run.grid_point[key])
        else:
            value = d.draw(rng, 6 if per_coefficient else 1)
        value = np.maximum(value, 0.0)  # a negative coefficient is not a model error, it is another vehicle
        factors[group] = value if per_coefficient else float(value[0])
        for i, v in enumerate(np.atleast_1d(value)):
            flat[f"{group}{'_' + AXES[i] if per_coefficient else ''}"] = float(v)
    magnitude = max((abs(v - 1.0) for v in flat.values()), default=0.0)
    scenario = base
    if factors:
        scenario = replace(scenario, plant_vehicle=perturbed_vehicle(base.vehicle, factors))
    if spec.duration_s is not None:
        scenario = replace(scenario, duration_s=spec.duration_s)
    if spec.estimation is not None:
        scenario = replace(scenario, estimation=replace(scenario.estimation, mode=spec.estimation))
    if scenario.estimation.mode == "ekf":
        scenario = replace(scenario, estimation=replace(scenario.estimation, seed=sample_seed(spec, run, SENSOR_STREAM)))
    if spec.actuators is not None:
        scenario = replace(scenario, actuators=replace(scenario.actuators, mode=spec.actuators))
    if spec.fidelity is not None:
        scenario = replace(scenario, fidelity=spec.fidelity, control=replace(scenario.control, model_fidelity=spec.fidelity))
    scenario = _flown_by(scenario, spec.laws)

    def value_of(d: Distribution | None, key: str) -> float | None:
        if d is None:
            return None
        return run.grid_point[key] if d.is_grid else float(d.draw(rng)[0])

    speed = value_of(spec.current_speed, "current.speed_m_s")
    direction = value_of(spec.current_direction_deg, "current.direction_deg")
    if speed is not None:
        table: dict[str, Any] = {"kind": spec.current_kind, "speed_m_s": speed, "direction_deg": direction or 0.0}
        if spec.current_kind == "gauss-markov":
            table |= dict(spec.current_options) | {"seed": sample_seed(spec, run, CURRENT_STREAM)}
        scenario = replace(scenario, current_table=table)
        flat["current_speed_m_s"], flat["current_direction_deg"] = speed, direction or 0.0
    noise = value_of(spec.noise_scale, "sensors.noise_scale")
    if noise is not None:
        models = tuple(replace(m, sigma=m.sigma * noise) for m in scenario.estimation.sensors)
        scenario = replace(scenario, estimation=replace(scenario.estimation, sensors=models))
        flat["noise_scale"] = noise
    wn = value_of(spec.natural_frequency, "gains.natural_frequency_rad_s")
    zeta = value_of(spec.damping_ratio, "gains.damping_ratio")
    if wn is not None or zeta is not None:
        dyn = scenario.control.dynamics
        mask = dyn.natural_frequency_rad_s > 0
        omega = np.where(mask, wn, 0.0) if wn is not None else dyn.natural_frequency_rad_s
        ratio = np.where(mask, zeta, 0.0) if zeta is not None else dyn.damping_ratio
        scenario = replace(scenario, control=replace(scenario.control, dynamics=MatchedDynamics(omega, ratio)))
        if wn is not None:
            flat["natural_frequency_rad_s"] = wn
        if zeta is not None:
            flat["damping_ratio"] = zeta
    # drawn last, so that a condition that adds it meets the same draws as one without
    psd_scale = value_of(spec.filter_psd_scale, "filter.accel_psd_scale")
    if psd_scale is not None:
        flt = scenario.estimation.filter
        scenario = replace(scenario, estimation=replace(scenario.estimation, filter=replace(flt, accel_psd=flt.accel_psd * psd_scale)))
        flat["filter_accel_psd_scale"] = psd_scale
    return scenario, Draw(flat, magnitude)


#: the per-axis metrics a result row keeps
METRICS = ("rms", "iae", "max_after_transient")


def execute_run(spec: CampaignSpec, run: RunSpec, hook: Callable[[CampaignSpec, RunSpec], None] | None = None) -> dict[str, Any]:
    """Fly one run; its result row (failed runs too, with the error). ``hook`` runs first,
    inside the run (a test's way to make one fail)."""
    from sitl.metrics import axis_metrics
    from sitl.runner import run_closed_loop

    row = _row(spec, run)
    started = time.perf_counter()
    try:
        if hook is not None:
            hook(spec, run)
        scenario, d = draw(spec, run)
        row.update({f"x_{k}": v for k, v in d.factors.items()})
        row["model_error"] = d.magnitude
        result = run_closed_loop(scenario, run.law)
        for m in axis_metrics(result, scenario.metrics, scenario.control.axes):
            for name in METRICS:
                row[f"{m.axis}_{name}"] = float(getattr(m, name))
        row |= navigation_columns(result, scenario.metrics.transient_s)
        row["status"] = "ok"
        row["error"] = ""
    except Exception as exc:  # noqa: BLE001 - a failed run is a result: recorded, never fatal
        row["status"] = "failed"
        row["error"] = f"{type(exc).__name__}: {exc}".replace("\n", " ")[:300]
        row["traceback"] = traceback.format_exc(limit=3).replace("\n", " | ")[-500:]
    row["wall_s"] = time.perf_counter() - started
    return row


#: what a run on the navigation filter adds to its row (:func:`navigation_columns`)
NAVIGATION_COLUMNS = ("nav_max_error_m", "nav_max_depth_error_m", "nav_gated_share", "nav_pressure_gated_share", "nav_resets")


def navigation_columns(result, transient_s: float) -> dict[str, float]:
    """For a run flown on the navigation filter's estimate: the largest horizontal and depth
    error of the estimate the law flew on after ``transient_s`` (m), the share of the
    samples that reached the filter's gate and were rejected there (all sensors, and the
    pressure sensor alone; NaN when none reached it; a sample that timed the gate out and
    reset the states it measures was rejected too), and the number of those resets. A law can
    only hold the vehicle where its estimate says it is: a run whose estimate is lost diverges
    whatever the law. {} for a truth-fed run."""
    rec = result.estimation
    if rec is None:
        return {}
    after = result.t >= transient_s
    if not after.any():
        after = np.ones_like(result.t, dtype=bool)
    error = rec.eta_ned[after, 0:3] - result.eta_ned[after, 0:3]
    counts = {name: (int(c.get("fused", 0)), int(c.get("gated", 0)) + int(c.get("reset", 0))) for name, c in rec.counters.items()}

    def share(pairs) -> float:
        fused = sum(f for f, _ in pairs)
        gated = sum(g for _, g in pairs)
        return gated / (fused + gated) if fused + gated else math.nan

    return {
        "nav_max_error_m": float(np.max(np.hypot(error[:, 0], error[:, 1]))),
        "nav_max_depth_error_m": float(np.max(np.abs(error[:, 2]))),
        "nav_gated_share": share(counts.values()),
        "nav_pressure_gated_share": share([counts[k] for k in counts if k == "pressure"]),
        "nav_resets": float(sum(int(c.get("reset", 0)) for c in rec.counters.values())),
    }


def _row(spec: CampaignSpec, run: RunSpec) -> dict[str, Any]:
    row = {"run_id": run.run_id, "law": run.law, "grid": run.grid_index, "sample": run.sample, "seed": spec.seed}
    if spec.conditions:
        row["condition"] = run.condition
    return row


def batchable(scenario: Scenario) -> bool:
    """Runs the batch plant flies: truth-fed, ideal actuators, no disturbance."""
    return (
        scenario.estimation.mode == "truth"
        and scenario.actuators.mode == "ideal"
        and scenario.estimation.disturbance_psd is None
        and (scenario.current_table is None or scenario.current_table.get("kind", "constant") == "constant")
    )


def execute_chunk(spec: CampaignSpec, runs: list[RunSpec], hook: Callable[[CampaignSpec, RunSpec], None] | None = None) -> list[dict[str, Any]]:
    """Several runs in one task (one Dask task costs milliseconds; a truth-fed run less).
    Truth-fed runs on ideal actuators go through the batch plant (:mod:`sitl.batch`), each
    law's runs of the chunk in one compiled loop; the rest (and laws the batch does not fly)
    one by one. Either way a run's row is the same."""
    from sitl.batch import BatchRunError, BatchUnsupportedError, run_batch_truth
    from sitl.metrics import axis_metrics

    if hook is not None or not runs:
        return [execute_run(spec, run, hook) for run in runs]
    drawn = []
    for run in runs:
        try:
            drawn.append(draw(spec, run))
        except Exception:  # noqa: BLE001 - let the one-by-one path record it
            return [execute_run(spec, r) for r in runs]
    if not all(batchable(scenario) for scenario, _ in drawn):
        return [execute_run(spec, run) for run in runs]
    by_law: dict[str, list[int]] = {}
    for i, run in enumerate(runs):
        by_law.setdefault(run.law, []).append(i)
    if len(by_law) > 1:  # a law the batch does not fly must not take the others off it
        rows_at: dict[int, dict[str, Any]] = {}
        for indices in by_law.values():
            rows_at |= dict(zip(indices, execute_chunk(spec, [runs[i] for i in indices])))
        return [rows_at[i] for i in range(len(runs))]
    started = time.perf_counter()
    try:
        results = run_batch_truth([(scenario, run.law) for (scenario, _), run in zip(drawn, runs)], parallel=False)
    except BatchUnsupportedError:
        return [execute_run(spec, run) for run in runs]
    each = (time.perf_counter() - started) / len(runs)
    rows = []
    for run, (scenario, d), result in zip(runs, drawn, results):
        row = _row(spec, run)
        row.update({f"x_{k}": v for k, v in d.factors.items()})
        row["model_error"] = d.magnitude
        if isinstance(result, BatchRunError):
            cause = result.cause
            row["status"], row["error"] = "failed", f"{type(cause).__name__}: {cause}".replace("\n", " ")[:300]
        else:
            for m in axis_metrics(result, scenario.metrics, scenario.control.axes):
                for name in METRICS:
                    row[f"{m.axis}_{name}"] = float(getattr(m, name))
            row["status"], row["error"] = "ok", ""
        row["wall_s"] = each
        rows.append(row)
    return rows


# ------------------------------------------------------------------------------------------
# the campaign: on Dask, results streamed to CSV


def read_results(path: str | Path) -> list[dict[str, Any]]:
    """The rows of a results file (numbers as floats where they parse); [] when absent. A
    last line cut off by an interruption is dropped."""
    path = Path(path)
    if not path.is_file():
        return []
    rows = []
    with path.open(newline="") as fh:
        text = fh.read()
    complete = text if text.endswith("\n") else text[: text.rfind("\n") + 1]
    for row in csv.DictReader(complete.splitlines()):
        rows.append({k: _number(v) for k, v in row.items()})
    return rows


def _number(text: str | None):
    if text is None or text == "":
        return text
    try:
        return float(text) if any(c in text for c in ".eEn") or not text.lstrip("-").isdigit() else int(text)
    except ValueError:
        return text


class ResultsWriter:
    """Appends rows to a CSV as they come, flushing each (a kill keeps every finished row).
    The columns are fixed by the first row written; later rows fill what they have."""

    def __init__(self, path: str | Path, columns: list[str] | None = None):
        self.path = Path(path)
        self._columns = columns
        self._fh = None

    def write(self, row: dict[str, Any]) -> None:
        if self._fh is None:
            existing = self.path.is_file() and self.path.stat().st_size > 0
            if existing:
                with self.path.open() as fh:
                    header = fh.readline().strip()
                self._columns = header.split(",") if header else None
                # a last line cut off by an interruption: cut it off properly
                data = self.path.read_bytes()
                if data and not data.endswith(b"\n"):
                    self.path.write_bytes(data[: data.rfind(b"\n") + 1])
            self._fh = self.path.open("a", newline="")
            if not existing:
                self._columns = self._columns or list(row)
                csv.writer(self._fh).writerow(self._columns)
        csv.writer(self._fh).writerow(["" if row.get(c) is None else row.get(c, "") for c in self._columns])
        self._fh.flush()

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()


def columns_for(spec: CampaignSpec) -> list[str]:
    """The CSV columns: identity, the draws, the metrics, status."""
    runs = spec.runs()
    firsts = [next(r for r in runs if r.condition == name) for name, _ in spec.conditions] or runs[:1]
    factors = dict.fromkeys(k for run in firsts for k in draw(spec, run)[1].factors)
    cols = ["run_id", "law", "grid", "sample", "seed", *(["condition"] if spec.conditions else []), *(f"x_{k}" for k in factors), "model_error"]
    cols += [f"{axis}_{m}" for axis in spec.axes() for m in METRICS]
    if any(draw(spec, run)[0].estimation.mode == "ekf" for run in firsts):
        cols += list(NAVIGATION_COLUMNS)
    return cols + ["status", "error", "wall_s", "traceback"]


@dataclass
class CampaignResult:
    rows: list[dict[str, Any]]
    ran: int
    skipped: int
    wall_s: float

    @property
    def runs_per_s(self) -> float:
        return self.ran / self.wall_s if self.wall_s > 0 else math.inf


def run_campaign(
    spec: CampaignSpec,
    results_path: str | Path,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    resume: bool = False,
    chunk: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    limit: int | None = None,
    hook: Callable[[CampaignSpec, RunSpec], None] | None = None,
) -> CampaignResult:
    """Every run of ``spec`` on Dask (a local cluster sized to this machine, or the cluster at
    ``scheduler``), each finished row appended to ``results_path`` at once. ``resume`` skips
    the runs already there (failed ones too: they are results); without it an existing file
    is an error. ``limit`` stops after that many runs (for tests of interruption).

    The local cluster is one worker process per core, or, when every run flies in the batch
    kernel (:func:`batch_only`), one process with a thread per core: that kernel releases the
    GIL, and worker processes would each have to start, import and load the compiled code
    before the first run, which takes as long as a few hundred such runs."""
    from dask.distributed import Client, LocalCluster, as_completed

    results_path = Path(results_path)
    done = {r["run_id"] for r in read_results(results_path)} if resume else set()
    if results_path.exists() and not resume and results_path.stat().st_size > 0:
        raise CampaignError(f"{results_path} exists: pass --resume to continue it, or remove it")
    runs = [r for r in spec.runs() if r.run_id not in done]
    if limit is not None:
        runs = runs[:limit]
    total = len(runs)
    writer = ResultsWriter(results_path, columns_for(spec))
    started = time.perf_counter()
    n_workers = workers or max(1, os.cpu_count() or 1)
    size = chunk or max(1, min(50, math.ceil(total / (4 * n_workers)) if total else 1))
    chunks = [runs[i : i + size] for i in range(0, total, size)]
    finished = 0
    cluster = None
    try:
        if scheduler:
            client = Client(scheduler)
        else:
            threads = hook is None and batch_only(spec, runs)
            cluster = LocalCluster(n_workers=1 if threads else n_workers, threads_per_worker=n_workers if threads else 1, processes=not threads,
                                   dashboard_address=None, silence_logs=40)
            client = Client(cluster)
        with client:
            futures = [client.submit(execute_chunk, spec, c, hook, pure=False) for c in chunks]
            for future in as_completed(futures):
                for row in future.result():
                    writer.write(row)
                    finished += 1
                if progress is not None:
                    progress(finished, total)
    finally:
        writer.close()
        if cluster is not None:
            cluster.close()
    return CampaignResult(read_results(results_path), finished, len(done), time.perf_counter() - started)


def batch_only(spec: CampaignSpec, runs: Iterable[RunSpec]) -> bool:
    """Whether every one of ``runs`` flies in the batch kernel (:func:`sitl.batch.flies`):
    what decides that is the condition and the law, so one run of each pair is looked at."""
    from sitl.batch import flies

    firsts: dict[tuple[str, str], RunSpec] = {}
    for run in runs:
        firsts.setdefault((run.condition, run.law), run)
    try:
        return bool(firsts) and all(flies(draw(spec, run)[0], run.law) for run in firsts.values())
    except AuvbridgeError:  # a run that cannot be drawn or built: the one-by-one path records why
        return False


def run_alone(spec: CampaignSpec, run_id: str) -> dict[str, Any]:
    """One run of the campaign, by itself in this process (what a cluster must reproduce)."""
    run = next(r for r in spec.runs() if r.run_id == run_id)
    return execute_run(spec, run)


# ------------------------------------------------------------------------------------------
# the summary


def _finite(values: Iterable) -> np.ndarray:
    a = np.array([v for v in values if isinstance(v, (int, float)) and math.isfinite(v)], dtype=np.float64)
    return a


def summarise(spec: CampaignSpec, rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per law and axis: median and 5th/95th percentiles of the RMS error, the share of runs
    within the bound; the paired comparison of the first two laws; failures."""
    axes = spec.base.control.axes
    ok = [r for r in rows if r.get("status") == "ok"]
    out: dict[str, Any] = {"runs": len(rows), "ok": len(ok), "failed": len(rows) - len(ok), "laws": {}}
    for law in spec.laws:
        per_axis = {}
        mine = [r for r in ok if r["law"] == law]
        for i, axis in enumerate(axes):
            values = _finite(r.get(f"{axis}_rms") for r in mine)
            entry = {"n": int(values.size)}
            if values.size:
                entry |= {"median": float(np.median(values)), "p5": float(np.percentile(values, 5)), "p95": float(np.percentile(values, 95))}
                if spec.rms_bound is not None:
                    # the bound is on tracking: the largest error once the transient is over
                    after = np.array([r.get(f"{axis}_max_after_transient") for r in mine], dtype=np.float64)
                    entry["within_bound"] = float(np.mean(np.nan_to_num(after, nan=np.inf) <= spec.rms_bound[i]))
            per_axis[axis] = entry
        out["laws"][law] = per_axis
    if len(spec.laws) >= 2:
        a, b = spec.laws[0], spec.laws[1]
        by_key = {(r.get("condition") or "", r["grid"], r["sample"], r["law"]): r for r in ok}
        pairs = [(by_key[(c, g, s, a)], by_key[(c, g, s, b)]) for (c, g, s, law) in by_key if law == a and (c, g, s, b) in by_key]
        position_axes = [x for x in ("x", "y", "z") if x in axes]
        wins = sum(1 for ra, rb in pairs if all(ra[f"{x}_rms"] < rb[f"{x}_rms"] for x in position_axes))
        magnitude = max((r.get("model_error", 0.0) or 0.0 for r in ok), default=0.0)
        out["paired"] = {"first": a, "second": b, "pairs": len(pairs), "first_better_all_position_axes": wins, "model_error_max": magnitude,
                         "axes": position_axes}
    return out


def claim(spec: CampaignSpec, summary: dict[str, Any]) -> str:
    p = summary.get("paired")
    if not p:
        return "one law: no comparison"
    axes = ", ".join(p["axes"])
    return (
        f"{p['first']} beats {p['second']} in {axes} on {spec.base.name} in {p['first_better_all_position_axes']} of {p['pairs']} "
        f"paired runs under model error up to ±{100 * p['model_error_max']:.0f} %"
    )


def write_report(spec: CampaignSpec, rows: list[dict[str, Any]], out_dir: str | Path) -> dict[str, Path]:
    """report.md (the distribution table, the claim, failures), box plots per law and axis,
    and each axis's RMS against the model-error magnitude; then ``summary.json`` beside it
    (:func:`summary_document`), the seed's claim per condition with its Wilson interval, the
    per-condition tables and, for a gain sweep, the stability-boundary plot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = summarise(spec, rows)
    axes = spec.base.control.axes
    ok = [r for r in rows if r.get("status") == "ok"]
    files: dict[str, Path] = {}
    fig, panels = plt.subplots(1, len(axes), figsize=(3.2 * len(axes), 3.8))
    for panel, axis in zip(np.atleast_1d(panels), axes):
        data = [_finite(r.get(f"{axis}_rms") for r in ok if r["law"] == law) for law in spec.laws]
        panel.boxplot(data, tick_labels=list(spec.laws), showfliers=True)
        panel.set_title(f"{axis} RMS error ({'deg' if axis in ANGLE_AXES else 'm'})")
        panel.tick_params(axis="x", labelrotation=20)
    fig.suptitle(f"{spec.name}: {summary['ok']} runs")
    fig.tight_layout()
    files["boxplot"] = out / "rms_boxplot.png"
    fig.savefig(files["boxplot"], dpi=100)
    plt.close(fig)
    fig, panels = plt.subplots(1, len(axes), figsize=(3.2 * len(axes), 3.6))
    for panel, axis in zip(np.atleast_1d(panels), axes):
        for law in spec.laws:
            mine = [r for r in ok if r["law"] == law]
            panel.scatter([r.get("model_error", 0.0) for r in mine], [r.get(f"{axis}_rms") for r in mine], s=6, alpha=0.5, label=law)
        panel.set_xlabel("model error (max |factor - 1|)")
        panel.set_yscale("log")  # diverged runs sit decades above the others
        panel.set_title(f"{axis} RMS")
    np.atleast_1d(panels)[0].legend(fontsize=7)
    fig.tight_layout()
    files["scatter"] = out / "rms_vs_model_error.png"
    fig.savefig(files["scatter"], dpi=100)
    plt.close(fig)
    lines = [f"# Campaign {spec.name}", "", f"Scenario `{spec.base.name}`, laws {', '.join(spec.laws)}; {summary['runs']} runs, "
             f"{summary['ok']} ok, {summary['failed']} failed.", "", f"**{claim(spec, summary)}.**", "",
             "| law | axis | median RMS | 5th pct | 95th pct | max error after the transient within bound |", "| --- | --- | --- | --- | --- | --- |"]
    for law, per_axis in summary["laws"].items():
        for axis, e in per_axis.items():
            if e["n"]:
                bound = f"{100 * e['within_bound']:.0f} %" if "within_bound" in e else "-"
                lines.append(f"| {law} | {axis} | {e['median']:.4g} | {e['p5']:.4g} | {e['p95']:.4g} | {bound} |")
    failed = [r for r in rows if r.get("status") != "ok"]
    if failed:
        lines += ["", "Failed runs (seed, sample, error):", ""] + [f"- {r['run_id']} (seed {r['seed']}, sample {r['sample']}): {r['error']}" for r in failed[:20]]
    lines += ["", f"![RMS per law]({files['boxplot'].name})", "", f"![RMS against model error]({files['scatter'].name})"]
    files["summary"] = out / "summary.json"
    lines += comparison_lines(spec, write_summary(spec, rows, files["summary"]), files, out)
    files["report"] = out / "report.md"
    files["report"].write_text("\n".join(lines) + "\n")
    return files


# ------------------------------------------------------------------------------------------
# the honest comparison: summary.json, the claim per condition, stability boundaries

#: how the report names a law in a sentence
LAW_NAMES = {"computed-torque": "computed torque", "pd": "PD", "pid": "PID", "computed-torque-integral": "computed torque with integral action",
             "sliding-mode": "integral sliding mode", "adaptive": "the adaptive law"}

#: the grid axis a stability sweep varies the gains along
GAIN_AXIS = "gains.natural_frequency_rad_s"


def _law_name(law: str) -> str:
    return LAW_NAMES.get(law, law.replace("-", " "))


def _conditions_of(spec: CampaignSpec) -> list[tuple[str, CampaignSpec]]:
    return list(spec.conditions) or [("", spec)]


def _distribution_text(d: Distribution, unit: str = "", percent: bool = False) -> str:
    def fmt(v: float) -> str:
        return f"{v:g}{unit}"

    if d.kind == "fixed":
        return f"×{d.values[0]:g}" if percent else fmt(d.values[0])
    if d.kind == "uniform":
        lo, hi = d.values
        if percent and math.isclose(1.0 - lo, hi - 1.0):
            return f"±{100 * (hi - 1.0):.0f} %"
        return f"{lo:g}–{hi:g}{unit}"
    if d.kind == "normal":
        return f"N({d.values[0]:g}, {d.values[1]:g}{unit})"
    return "swept over " + ", ".join(fmt(v) for v in d.values)


def describe(spec: CampaignSpec) -> str:
    """The condition ``spec`` flies, in words (its ``description`` if it has one)."""
    if spec.description:
        return spec.description
    parts = []
    if spec.model_error:
        parts.append("model error " + ", ".join(f"{g.replace('_', ' ')} {_distribution_text(d, percent=True)}" for g, d in spec.model_error.items()))
    else:
        parts.append("no model error")
    if spec.current_speed is None:
        parts.append("no current")
    else:
        kind = "Gauss–Markov current, mean" if spec.current_kind == "gauss-markov" else "constant current"
        parts.append(f"{kind} {_distribution_text(spec.current_speed, ' m/s')}")
    scenario = spec.base
    estimation = spec.estimation or scenario.estimation.mode
    parts.append("the estimator in the loop" if estimation == "ekf" else "truth-fed")
    if estimation == "ekf" and spec.noise_scale is not None:
        parts.append(f"sensor noise ×{_distribution_text(spec.noise_scale)}")
    if estimation == "ekf" and spec.filter_psd_scale is not None:
        parts.append(f"the filter's process noise ×{_distribution_text(spec.filter_psd_scale)}")
    actuators = spec.actuators or scenario.actuators.mode
    parts.append("T200 thruster limits" if actuators == "thrusters" else "ideal actuators")
    if spec.natural_frequency is not None:
        parts.append(f"ω {_distribution_text(spec.natural_frequency, ' rad/s')}")
    return f"{scenario.name}: " + ", ".join(parts)


def _json_safe(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        return _json_safe(value.item())
    return value


def summary_document(spec: CampaignSpec, rows: list[dict[str, Any]]) -> dict[str, Any]:
    """What ``summary.json`` holds: ``{"laws": {LAW: {"runs", "diverged", "within_bound":
    {axis: share}, "median_rms": {axis: value}, ...}}, "pairs": {"A>B": {"wins", "runs",
    "ci_low", "ci_high"}}}`` over every run of the campaign (pooled over its grid points and
    conditions), the same per condition under ``"conditions"``, and ``"stability"`` for a gain
    sweep. Definitions are :mod:`sitl.campaign_stats`'s; RMS and bounds are in m and deg."""
    from sitl import campaign_stats as stats

    divergence, rms = spec.bounds()
    doc: dict[str, Any] = {"campaign": spec.name, "scenario": spec.base.name}
    doc |= stats.summary(rows, spec.laws, spec.axes(), divergence, rms)
    doc["divergence_bound"] = divergence
    doc["rms_bound"] = rms
    doc["conditions"] = {}
    for name, sub in _conditions_of(spec):
        mine = [r for r in rows if (r.get("condition") or "") == name]
        entry = {"description": describe(sub), "claim": None}
        entry |= stats.summary(mine, spec.laws, sub.base.control.axes, divergence, rms)
        entry["claim"] = claim_for(spec, entry)
        doc["conditions"][name or spec.name] = entry
    stability = stability_boundaries(spec, rows)
    if stability:
        doc["stability"] = stability
    return _json_safe(doc)


def _seed_pair(laws: tuple[str, ...]) -> tuple[str, str] | None:
    """The pair the seed's claim is about: computed torque against PD, else the first two laws."""
    if "computed-torque" in laws and "pd" in laws:
        return "computed-torque", "pd"
    return (laws[0], laws[1]) if len(laws) >= 2 else None


def claim_for(spec: CampaignSpec, condition: Mapping[str, Any]) -> str | None:
    """"computed torque beats PD in x, y and z in N of M paired runs (95 % CI a–b %) under
    …" for one condition's summary; None with one law."""
    pair = _seed_pair(spec.laws)
    if pair is None:
        return None
    a, b = pair
    p = condition["pairs"][f"{a}>{b}"]
    return (f"{_law_name(a)} beats {_law_name(b)} in x, y and z in {p['wins']} of {p['runs']} paired runs "
            f"(95 % CI {100 * p['ci_low']:.1f}–{100 * p['ci_high']:.1f} %) under {condition['description']}")


def _sweep_axes(spec: CampaignSpec) -> tuple[str, str] | None:
    """(gain axis, model-error axis) when ``spec`` sweeps the natural frequency against a
    model-error grid (damping preferred), else None."""
    grid_axes = {name for name, d in spec._axes().items() if d is not None and d.is_grid}
    if GAIN_AXIS not in grid_axes:
        return None
    errors = [f"model_error.{g}" for g in ("damping", "mass", "added_mass", "buoyancy") if f"model_error.{g}" in grid_axes]
    return (GAIN_AXIS, errors[0]) if errors else None


def stability_boundaries(spec: CampaignSpec, rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per condition that sweeps the natural frequency against a model-error grid, per law:
    the share diverged at each (ω, error factor) cell and the boundary, per ω, where that share
    crosses 50 % going from the exact model towards less of the coefficient
    (:func:`sitl.campaign_stats.boundary`). {} when nothing is swept so."""
    from sitl import campaign_stats as stats

    divergence, _ = spec.bounds()
    out: dict[str, Any] = {}
    for name, sub in _conditions_of(spec):
        axes = _sweep_axes(sub)
        if axes is None:
            continue
        gain_axis, error_axis = axes
        points = sub.grid()
        gains = sorted({p[gain_axis] for p in points})
        errors = sorted({p[error_axis] for p in points})
        cells = {g: (gains.index(p[gain_axis]), errors.index(p[error_axis])) for g, p in enumerate(points)}
        mine = [r for r in rows if (r.get("condition") or "") == name]
        entry: dict[str, Any] = {"gain": gain_axis, "model_error": error_axis, "gains": gains, "errors": errors, "laws": {}}
        for law in spec.laws:
            share, counts = stats.diverged_share_grid(mine, law, lambda r: cells.get(r.get("grid")), (len(gains), len(errors)),
                                                      sub.base.control.axes, divergence)
            entry["laws"][law] = {
                "diverged_share": share.tolist(),
                "runs": counts.astype(int).tolist(),
                "boundary": [stats.boundary(errors, share[i]) for i in range(len(gains))],
            }
        out[name or spec.name] = entry
    return out


def _boundary_plot(name: str, entry: Mapping[str, Any], path: Path) -> Path:
    """Per law the share diverged over (model-error factor, ω) with its 50 % boundary, and
    every law's boundary on one panel."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    laws = list(entry["laws"])
    gains = np.array(entry["gains"], dtype=float)
    errors = np.array(entry["errors"], dtype=float)

    def edges(v: np.ndarray) -> np.ndarray:
        if v.size == 1:
            return np.array([v[0] - 0.5, v[0] + 0.5]) if v[0] == 0 else np.array([0.9 * v[0], 1.1 * v[0]])
        mid = 0.5 * (v[1:] + v[:-1])
        return np.concatenate(([v[0] - (mid[0] - v[0])], mid, [v[-1] + (v[-1] - mid[-1])]))

    cols = min(3, len(laws) + 1)
    rows = math.ceil((len(laws) + 1) / cols)
    fig = Figure(figsize=(3.6 * cols + 0.8, 3.2 * rows), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    panels = fig.subplots(rows, cols, squeeze=False).ravel()
    for unused in panels[len(laws) + 1 :]:
        unused.set_visible(False)
    error_label = entry["model_error"].split(".", 1)[1].replace("_", " ") + " factor (plant / model)"
    mesh = None
    for panel, law in zip(panels, laws):
        share = np.array(entry["laws"][law]["diverged_share"], dtype=float)
        mesh = panel.pcolormesh(edges(errors), edges(gains), np.ma.masked_invalid(share), vmin=0.0, vmax=1.0, cmap="Reds", shading="flat")
        b = np.array([np.nan if v is None else v for v in entry["laws"][law]["boundary"]], dtype=float)
        panel.plot(b, gains, "k-o", ms=3, lw=1.2, label="50 % diverged")
        panel.set_title(f"{law}: share diverged")
        panel.set_xlabel(error_label)
        panel.set_ylabel("natural frequency ω [rad/s]")
    if mesh is not None:
        fig.colorbar(mesh, ax=list(panels), shrink=0.6, label="share diverged")
    last = panels[len(laws)]
    for law in laws:
        b = np.array([np.nan if v is None else v for v in entry["laws"][law]["boundary"]], dtype=float)
        last.plot(b, gains, "-o", ms=3, label=law)
    last.set_xlim(errors.min(), errors.max())
    last.set_xlabel(error_label)
    last.set_title("boundaries (50 % diverged)")
    last.set_ylabel("natural frequency ω [rad/s]")
    last.legend(fontsize=7)
    fig.suptitle(f"{name}: share of runs diverged; line: where it crosses 50 % below the exact model")
    fig.savefig(path)
    return path


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f} %"


def _num(x: float | None) -> str:
    return "-" if x is None else f"{x:.4g}"


def comparison_lines(spec: CampaignSpec, doc: Mapping[str, Any], files: dict[str, Path], out: Path) -> list[str]:
    """The report's sections for the honest comparison (``doc``: :func:`summary_document`)."""
    from sitl.campaign_stats import wilson_interval

    lines = ["", "## The seed's claim per condition", ""]
    for name, c in doc["conditions"].items():
        lines.append(f"- **{name}**: {c['claim'] or 'one law: no comparison'}.")
    lines += ["", "A run *diverged* when its state or wrench became non-finite or reached the pitch singularity, or when an "
              "axis's largest error after the transient exceeded the divergence bound "
              f"({', '.join(f'{a} {v:g}' for a, v in doc['divergence_bound'].items())}; m, deg). "
              "*Within bound*: not diverged and the largest error after the transient within the report's bound. "
              "*A>B*: in the same sample (same seed, model error, current, sensor noise) A's RMS error is lower in x, y and z. "
              "Intervals are 95 % Wilson score intervals. Machine-readable: `summary.json`."]
    for name, c in doc["conditions"].items():
        lines += ["", f"### {name}", "", c["description"], "",
                  "| law | runs | diverged (95 % CI) | axis | median RMS | 5th–95th pct RMS | within bound |",
                  "| --- | --- | --- | --- | --- | --- | --- |"]
        for law, e in c["laws"].items():
            lo, hi = wilson_interval(e["diverged"], e["runs"])
            head = f"| {law} | {e['runs']} | {e['diverged']} = {_pct(e['diverged_share'])} ({100 * lo:.1f}–{100 * hi:.1f} %)"
            for i, axis in enumerate(e["median_rms"]):
                lead = head if i == 0 else "| | |"
                lines.append(f"{lead} | {axis} | {_num(e['median_rms'][axis])} | {_num(e['p5_rms'][axis])}–{_num(e['p95_rms'][axis])} | "
                             f"{_pct(e['within_bound'].get(axis))} |")
        lost = {law: e for law, e in c["laws"].items() if "estimate_lost" in e}
        if lost:
            lines += ["", "Estimate lost (the navigation estimate further from the truth than a divergence bound after the transient): "
                      + "; ".join(f"{law} {e['estimate_lost']} of {e['runs']} runs, {e['diverged_estimate_lost']} of its {e['diverged']} diverged"
                                  for law, e in lost.items()) + "."]
        if c["pairs"]:
            laws = list(c["laws"])
            lines += ["", "Paired wins: the row's law beats the column's in x, y and z in *wins* of *pairs* (95 % CI).", "",
                      "| beats → | " + " | ".join(laws) + " |", "| --- |" + " --- |" * len(laws)]
            for a in laws:
                cells = []
                for b in laws:
                    p = c["pairs"].get(f"{a}>{b}")
                    cells.append("" if p is None else f"{p['wins']}/{p['runs']} ({100 * p['ci_low']:.0f}–{100 * p['ci_high']:.0f} %)")
                lines.append(f"| {a} | " + " | ".join(cells) + " |")
    for name, entry in doc.get("stability", {}).items():
        key = "stability" if len(doc["stability"]) == 1 else f"stability_{name}"
        files[key] = _boundary_plot(name, entry, out / (f"{key.replace('_', '-')}_boundary.png" if key != "stability" else "stability_boundary.png"))
        error = entry["model_error"].split(".", 1)[1].replace("_", " ")
        lines += ["", f"## Stability boundary: {name}", "",
                  f"Per natural frequency ω, the {error} factor (plant / model) below which more than half of the runs diverged "
                  "(linear between grid points; '-': not reached in the sweep, ≤ the smallest factor flown).", "",
                  "| ω [rad/s] | " + " | ".join(entry["laws"]) + " |", "| --- |" + " --- |" * len(entry["laws"])]
        for i, g in enumerate(entry["gains"]):
            lines.append(f"| {g:g} | " + " | ".join(_num(entry["laws"][law]["boundary"][i]) for law in entry["laws"]) + " |")
        lines += ["", f"![stability boundary]({files[key].name})"]
    return lines


def write_summary(spec: CampaignSpec, rows: list[dict[str, Any]], path: str | Path) -> dict[str, Any]:
    """:func:`summary_document` as JSON at ``path``; returns it."""
    import json

    doc = summary_document(spec, rows)
    Path(path).write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
    return doc
