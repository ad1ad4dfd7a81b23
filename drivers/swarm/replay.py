"""A swarm vehicle's flight record fed back through its pilot, as :mod:`drivers.replay` does
for a single vehicle: the same :class:`~drivers.swarm.pilot.SwarmPilot` (swarm file,
vehicle, law and parameters from ``record.toml``) on links without sockets, every recorded
input handed to its handler at its recorded time. Inputs include what the acoustic channel
delivered (the other vehicles' reports in the HIL frames), so a follower's formation, holds
and rejoins come out as they did live, and its per-cycle outputs identical, bit for bit.

What the vehicle sent itself is skipped by its source: its own system id and the autopilot
component (a single vehicle's replay takes system 1 for that).
"""

from __future__ import annotations

import time
from pathlib import Path

from drivers.mavlink.parser import DatagramParser
from drivers.mavlink.protocol import dialect
from drivers.pilot import recorded_clock
from drivers.pilot.links import OfflineLink
from drivers.replay import ReplayError, ReplayResult, _config_path, outputs_of, read_record


def replay_swarm_vehicle(path: str | Path) -> ReplayResult:
    """Replay the record at ``path`` (a swarm vehicle's ``record`` folder)."""
    from drivers.swarm.pilot import SwarmPilot
    from sitl.swarm import load_swarm
    from sitl.vehicle_sim import initial_estimate

    record = read_record(path)
    meta = record.meta
    try:
        swarm = load_swarm(_config_path(meta["swarm"], record.folder), count=int(meta["count"]))
        system_id = int(meta["system_id"])
        law = meta["law"]
    except KeyError as exc:
        raise ReplayError(f"{record.folder}: record.toml lacks {exc} (not a swarm vehicle's record?)") from exc
    vehicle = swarm.vehicle(system_id)
    now = [record.items[0][0] if record.items else 0.0]
    hil, gcs = OfflineLink(system_id=system_id), OfflineLink(system_id=system_id)
    events: list[str] = []
    pilot = SwarmPilot(
        vehicle.scenario.autopilot, law, hil_link=hil, gcs_link=gcs, x0=initial_estimate(vehicle.scenario), lockstep=bool(meta.get("lockstep", False)),
        params_text=meta.get("params", ""), clock=recorded_clock(lambda: now[0]), log=events.append,
        gcs_system_ids=tuple(meta.get("gcs_system_ids", [255])), system_id=system_id, formation=swarm.formation(system_id),
        leader_id=swarm.leader.system_id,
    )
    parsers = {"hil": DatagramParser(), "gcs": DatagramParser()}
    inputs = {"hil": 0, "gcs": 0, "can": 0}
    skipped = 0
    started = time.perf_counter()
    for t, link, payload in record.items:
        now[0] = t
        if link == "can":
            continue
        msg = parsers[link].decode_packet(payload)
        if msg is None:
            continue
        if msg.get_srcSystem() == system_id and msg.get_srcComponent() == dialect.MAV_COMP_ID_AUTOPILOT1:
            skipped += 1
            continue
        inputs[link] += 1
        if link == "hil":
            pilot.on_hil_message(msg, t)
        else:
            pilot.on_gcs_message(msg, t)
    if not any(inputs.values()):
        raise ReplayError(f"{record.folder}: no valid input to replay")
    return ReplayResult(
        outputs=outputs_of(pilot), inputs=inputs, skipped_outputs=skipped, parser={k: p.counters.as_dict() for k, p in parsers.items()},
        truncated=record.truncated, recorded_s=record.duration_s, wall_s=time.perf_counter() - started, events=events,
        sent={"hil": len(hil.sent), "gcs": len(gcs.sent), "can": 0},
    )
