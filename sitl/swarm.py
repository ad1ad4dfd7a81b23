"""Swarm scenarios: several vehicles in one simulation, each its own MAVLink system, one the
leader flying a mission and the others following in formation over an acoustic channel.

A swarm file (``configs/scenarios/swarm-*.toml``)::

    name = "swarm-triangle"
    base = "bluerov2-heavy-survey"     # the scenario each vehicle's autopilot, sensors and plant come from
    duration_s = 130.0
    count = 3                          # fly the first COUNT vehicles listed (1..8)
    separation_min_m = 1.5             # no two vehicles closer than this (centre to centre)

    [formation]
    timeout_s = 3.0                    # the leader silent this long: a follower holds
    rejoin_s = 10.0                    # a (re)join takes at least this long ...
    rejoin_speed_m_s = 0.1             # ... and closes on the slot at most this much faster than the slot moves
    transient_s = 30.0                 # "after the transient" starts here
    error_max_m = 1.0                  # a follower's RMS formation error after the transient, at most

    [leader]                           # what the leader's ground station uploads (NED m)
    waypoints = [[0, 0, 3], [15, 0, 3]]
    hold_s = 0.0

    [acoustic]                         # see sitl.acoustic
    rate_hz = 1.0
    delay_s = 0.2
    loss = 0.1
    range_m = 300.0
    [[acoustic.outage]]
    system_id = 1
    start_s = 60.0
    end_s = 70.0

    [[vehicle]]                        # system id 1, 2, ... in the order listed
    role = "leader"
    vehicle = "bluerov2-heavy"         # optional: checked against the base scenario's
    initial_eta = [0, 0, 1, 0, 0, 0]   # NED m and deg
    seed = 0                           # its sensors' noise and its filter's start (default: system id - 1)
    [[vehicle]]
    role = "follower"
    slot_m = [-4.0, -3.0, 0.0]         # formation frame: ahead, right, down of the leader
    initial_eta = [-4, -3, 1, 0, 0, 0]

``extends = "swarm-triangle"`` (a name or a path) starts from another swarm file: its
top-level keys are replaced, its tables (``formation``, ``leader``, ``acoustic``) merged key by
key, and ``vehicle`` replaced whole when given (then ``count`` is the file's own, or all of them). Campaigns and tests vary a swarm that way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from autopilot.config import Table
from autopilot.configfiles import load_vehicle, read_toml, resolve
from autopilot.errors import ConfigError
from autopilot.formation import FormationSpec
from sitl.acoustic import ChannelSpec, channel_from_table
from sitl.scenario import Scenario, load_scenario

MAX_VEHICLES = 8
ROLES = ("leader", "follower")
MERGED_TABLES = ("formation", "leader", "acoustic")


@dataclass(frozen=True)
class SwarmVehicle:
    system_id: int
    role: str
    #: the vehicle's own scenario: the base's autopilot, plant and sensors, its start pose,
    #: seed and (the leader's) mission
    scenario: Scenario
    slot_m: np.ndarray | None  # (3,), followers only


@dataclass(frozen=True)
class Swarm:
    name: str
    description: str
    source: str
    duration_s: float
    step_s: float
    vehicles: tuple[SwarmVehicle, ...]
    channel: ChannelSpec
    separation_min_m: float
    timeout_s: float
    rejoin_s: float
    transient_s: float
    error_max_m: float
    rejoin_speed_m_s: float = 0.1

    @property
    def system_ids(self) -> tuple[int, ...]:
        return tuple(v.system_id for v in self.vehicles)

    @property
    def leader(self) -> SwarmVehicle:
        return next(v for v in self.vehicles if v.role == "leader")

    @property
    def steps(self) -> int:
        return int(round(self.duration_s / self.step_s))

    def vehicle(self, system_id: int) -> SwarmVehicle:
        for v in self.vehicles:
            if v.system_id == system_id:
                return v
        raise KeyError(f"no vehicle {system_id} in swarm {self.name} (its system ids: {', '.join(map(str, self.system_ids))})")

    def formation(self, system_id: int) -> FormationSpec | None:
        """A follower's formation spec; None for the leader."""
        v = self.vehicle(system_id)
        if v.slot_m is None:
            return None
        return FormationSpec(np.array(v.slot_m), timeout_s=self.timeout_s, rejoin_s=self.rejoin_s, rejoin_speed_m_s=self.rejoin_speed_m_s)


def is_swarm_file(name_or_path: str | Path) -> bool:
    """Whether a scenario name or path is a swarm file (it has ``[[vehicle]]`` tables or
    extends a swarm); False for anything unreadable (the scenario loader then says why)."""
    try:
        raw = read_toml(resolve("scenarios", name_or_path))
    except ConfigError:
        return False
    return isinstance(raw.get("vehicle"), list) or "extends" in raw


def _merged(raw: Mapping[str, Any], source: str, seen: tuple[str, ...] = ()) -> dict[str, Any]:
    if "extends" not in raw:
        return dict(raw)
    top = Table(raw, source=source)
    path = resolve("scenarios", top.string("extends"), relative_to=source)
    if str(path.resolve()) in seen:
        raise top.error("extends", f"extends itself through {' -> '.join(seen)}")
    base = _merged(read_toml(path), str(path), seen + (str(path.resolve()),))
    out = dict(base)
    for key, value in raw.items():
        if key == "extends":
            continue
        if key in MERGED_TABLES and isinstance(value, dict) and isinstance(base.get(key), dict):
            out[key] = {**base[key], **value}
        else:
            out[key] = value
    if "vehicle" in raw and "count" not in raw:
        out.pop("count", None)  # new vehicles: all of them, unless the file says how many
    return out


def load_swarm(name_or_path: str | Path, *, count: int | None = None) -> Swarm:
    """Read and validate a swarm file (a name in ``configs/scenarios`` or a path); ``count``
    overrides the file's."""
    path = resolve("scenarios", name_or_path)
    return swarm_from_config(read_toml(path), source=str(path), count=count)


def swarm_from_config(raw: Mapping[str, Any], *, source: str, count: int | None = None) -> Swarm:
    top = Table(_merged(raw, source), source=source)
    name = top.string("name")
    description = top.string("description", "")
    base = load_scenario(_relative(top.string("base"), source))
    duration = top.number("duration_s", base.duration_s, min=0.0, min_exclusive=True, max=1e5)
    entries = top.tables("vehicle")
    if not entries:
        raise top.error("vehicle", "a swarm needs [[vehicle]] tables (the first is system 1)")
    n = top.integer("count", len(entries), min=1, max=MAX_VEHICLES)
    if count is not None:
        n = count
    if not 1 <= n <= min(len(entries), MAX_VEHICLES):
        raise top.error("count", f"must be in 1..{min(len(entries), MAX_VEHICLES)} (the vehicles listed, at most {MAX_VEHICLES}); got {n}")
    separation = top.number("separation_min_m", 1.0, min=0.0)

    form = top.table("formation", required=False)
    timeout = form.number("timeout_s", 3.0, min=0.0, min_exclusive=True, max=600.0)
    rejoin = form.number("rejoin_s", 10.0, min=0.0, min_exclusive=True, max=600.0)
    rejoin_speed = form.number("rejoin_speed_m_s", 0.1, min=0.0, min_exclusive=True, max=5.0)
    transient = form.number("transient_s", min(30.0, 0.5 * duration), min=0.0, max=duration)
    error_max = form.number("error_max_m", 1.0, min=0.0, min_exclusive=True)
    form.reject_unknown()

    lead = top.table("leader", required=False)
    mission = []
    for i, wp in enumerate(lead._get("waypoints", [])):
        if not (isinstance(wp, list) and len(wp) == 3 and all(isinstance(v, (int, float)) and math.isfinite(v) for v in wp)):
            raise lead.error(f"waypoints[{i}]", "must be [north_m, east_m, down_m]")
        if wp[2] < 0:
            raise lead.error(f"waypoints[{i}]", "down_m must be >= 0 (at or below the surface)")
        mission.append(tuple(float(v) for v in wp))
    hold_s = lead.number("hold_s", 0.0, min=0.0, max=3600.0)
    lead.reject_unknown()

    from autopilot.control import LAWS

    # every registered law can fly a swarm: the base's first stays the default
    control = replace(base.control, laws=tuple(base.control.laws) + tuple(law for law in LAWS if law not in base.control.laws))
    vehicles = []
    for index, entry in enumerate(entries[:n]):
        system_id = index + 1
        role = entry.string("role", choices=ROLES)
        scenario = base
        if entry.has("vehicle"):
            params = load_vehicle(entry.string("vehicle"), relative_to=source)
            if params.name != base.vehicle.name:
                raise entry.error("vehicle", f"the base scenario {base.name} flies {base.vehicle.name!r} (its autopilot knows that "
                                  f"vehicle); {params.name!r} needs a base scenario of its own")
        eta0 = entry.vector("initial_eta", 6, list(base.initial_eta[:3]) + list(np.degrees(base.initial_eta[3:6])), min=-1e5, max=1e5)
        eta0[3:6] = np.radians(eta0[3:6])
        if abs(eta0[4]) >= math.radians(89.0):
            raise entry.error("initial_eta", "initial pitch must be within ±89 deg")
        seed = entry.integer("seed", base.estimation.seed + index, min=0)
        slot = None
        if role == "follower":
            slot = entry.vector("slot_m", 3, min=-1e3, max=1e3)
        elif entry.has("slot_m"):
            raise entry.error("slot_m", "only a follower has a slot")
        entry.reject_unknown()
        scenario = replace(
            base,
            name=f"{name}-{system_id}",
            source=source,
            duration_s=duration,
            control=control,
            initial_eta=eta0,
            estimation=replace(base.estimation, seed=seed),
            mission=tuple(mission) if role == "leader" else (),
            mission_hold_s=hold_s,
        )
        vehicles.append(SwarmVehicle(system_id, role, scenario, slot))
    leaders = [v.system_id for v in vehicles if v.role == "leader"]
    if len(leaders) != 1:
        raise top.error("vehicle", f"a swarm needs exactly one leader among its first {n} vehicles, has {len(leaders)}")
    if not mission:
        raise lead.error("waypoints", "the leader needs a mission")
    ids = tuple(v.system_id for v in vehicles)
    channel = channel_from_table(top.table("acoustic", required=False), ids)
    for a in range(len(vehicles)):
        for b in range(a + 1, len(vehicles)):
            gap = float(np.linalg.norm(vehicles[a].scenario.initial_eta[:3] - vehicles[b].scenario.initial_eta[:3]))
            if gap < separation:
                raise top.error("vehicle", f"vehicles {a + 1} and {b + 1} start {gap:.2f} m apart, closer than separation_min_m {separation:g}")
    top.reject_unknown()
    return Swarm(name, description, source, duration, base.step_s, tuple(vehicles), channel, separation, timeout, rejoin, transient, error_max,
                 rejoin_speed)


def _relative(name: str, source: str) -> str:
    if "/" in name or name.endswith(".toml"):
        candidate = Path(name)
        if not candidate.is_absolute() and not candidate.exists():
            return str(Path(source).parent / candidate)
    return name
