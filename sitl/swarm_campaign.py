"""Campaigns over a swarm's parameters: acoustic delay and loss, the formation's spacing, the
law, and seeds, each run a whole swarm flown in one process (:func:`sitl.swarm_runner.fly_swarm`),
the runs spread over Dask (a local cluster by default, a scheduler address to go wide) as
:mod:`sitl.campaign` spreads its own; rows stream to ``results.csv`` through its
:class:`~sitl.campaign.ResultsWriter` as they finish.

A campaign file (``configs/campaigns/swarm-*.toml``)::

    name = "swarm-triangle-comms"
    swarm = "swarm-triangle"           # a swarm scenario
    duration_s = 60.0                  # optional: shorter than the swarm's
    laws = ["computed-torque", "pd"]
    seeds = 2                          # per grid point: the channel's and the sensors' seeds move together
    [grid]                             # every combination is flown by every law
    delay_s = [0.2, 2.0]
    loss = [0.0, 0.5]
    spacing = [1.0, 0.5]               # scale of every slot (and of each follower's start offset from the leader)

Per run: the worst and the mean follower's RMS formation error after the transient, the
closest approach against the bound, the share of packets not heard, how many holds the
followers announced, and whether it kept the swarm's bounds (separation, formation error)
with every vehicle armed and free of failsafes (a leader's mission cut short by a shorter
campaign duration is not held against it).

``python -m sitl.swarm_campaign NAME`` runs one and writes ``results.csv`` and ``report.md``.
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import sys
import time
import traceback
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from autopilot.config import Table
from autopilot.configfiles import read_toml, resolve
from sitl.campaign import CampaignError, ResultsWriter, read_results
from sitl.swarm import Swarm, load_swarm

COLUMNS = ["run_id", "law", "delay_s", "loss", "spacing", "seed", "formation_rms_max_m", "formation_rms_mean_m", "min_separation_m",
           "separation_bound_m", "lost_share", "holds", "ok", "status", "error", "wall_s"]


@dataclass(frozen=True)
class SwarmRunSpec:
    run_id: str
    law: str
    delay_s: float
    loss: float
    spacing: float
    seed: int


@dataclass(frozen=True)
class SwarmCampaign:
    name: str
    source: str
    swarm: Swarm
    laws: tuple[str, ...]
    seeds: int
    delays_s: tuple[float, ...]
    losses: tuple[float, ...]
    spacings: tuple[float, ...]

    def runs(self) -> list[SwarmRunSpec]:
        out = []
        for law, delay, loss, spacing, seed in itertools.product(self.laws, self.delays_s, self.losses, self.spacings, range(self.seeds)):
            out.append(SwarmRunSpec(f"{law}-d{delay:g}-l{loss:g}-s{spacing:g}-{seed}", law, delay, loss, spacing, seed))
        return out


def load_swarm_campaign(name_or_path: str | Path) -> SwarmCampaign:
    path = resolve("campaigns", name_or_path)
    return swarm_campaign_from_config(read_toml(path), source=str(path))


def swarm_campaign_from_config(raw: Mapping[str, Any], *, source: str) -> SwarmCampaign:
    from autopilot.control import LAWS

    top = Table(raw, source=source)
    name = top.string("name")
    swarm_name = top.string("swarm")
    if "/" in swarm_name or swarm_name.endswith(".toml"):
        candidate = Path(swarm_name)
        if not candidate.is_absolute() and not candidate.exists():
            swarm_name = str(Path(source).parent / candidate)
    swarm = load_swarm(swarm_name)
    if top.has("duration_s"):
        duration = top.number("duration_s", min=0.0, min_exclusive=True, max=swarm.duration_s)
        swarm = replace(swarm, duration_s=duration, transient_s=min(swarm.transient_s, duration),
                        vehicles=tuple(replace(v, scenario=replace(v.scenario, duration_s=duration)) for v in swarm.vehicles))
    laws = tuple(top.strings("laws", [swarm.leader.scenario.control.laws[0]], choices=tuple(LAWS)))
    seeds = top.integer("seeds", 1, min=1, max=10_000)
    grid = top.table("grid", required=False)

    def values(key: str, default: float, lo: float, hi: float) -> tuple[float, ...]:
        raw_values = grid._get(key, [default])
        if not isinstance(raw_values, list) or not raw_values:
            raise grid.error(key, "must be a non-empty list of numbers")
        out = []
        for i, v in enumerate(raw_values):
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or not lo <= v <= hi:
                raise grid.error(f"{key}[{i}]", f"must be a number in [{lo:g}, {hi:g}], got {v!r}")
            out.append(float(v))
        return tuple(out)

    delays = values("delay_s", swarm.channel.delay_s, 0.0, 60.0)
    losses = values("loss", swarm.channel.loss, 0.0, 1.0)
    spacings = values("spacing", 1.0, 0.05, 20.0)
    grid.reject_unknown()
    top.reject_unknown()
    return SwarmCampaign(name, source, swarm, laws, seeds, delays, losses, spacings)


def swarm_of(campaign: SwarmCampaign, run: SwarmRunSpec) -> Swarm:
    """The swarm a run flies: the channel's delay, loss and seed, the slots and followers'
    start offsets scaled by the spacing, the sensors' seeds moved by the run's seed."""
    swarm = campaign.swarm
    leader0 = swarm.leader.scenario.initial_eta
    vehicles = []
    for v in swarm.vehicles:
        scenario = v.scenario
        eta0 = np.array(scenario.initial_eta)
        slot = None if v.slot_m is None else np.asarray(v.slot_m) * run.spacing
        if slot is not None:
            eta0[0:2] = leader0[0:2] + (eta0[0:2] - leader0[0:2]) * run.spacing
        estimation = replace(scenario.estimation, seed=scenario.estimation.seed + 1000 * run.seed)
        vehicles.append(replace(v, slot_m=slot, scenario=replace(scenario, initial_eta=eta0, estimation=estimation)))
    channel = replace(swarm.channel, delay_s=run.delay_s, loss=run.loss, seed=swarm.channel.seed + run.seed)
    return replace(swarm, vehicles=tuple(vehicles), channel=channel)


def execute_swarm_run(campaign: SwarmCampaign, run: SwarmRunSpec) -> dict[str, Any]:
    """One run's row (a failure is a row too, with its error)."""
    from sitl.swarm_report import formation_errors, min_separation, swarm_verdict
    from sitl.swarm_runner import fly_swarm

    row: dict[str, Any] = {"run_id": run.run_id, "law": run.law, "delay_s": run.delay_s, "loss": run.loss, "spacing": run.spacing, "seed": run.seed}
    started = time.perf_counter()
    try:
        swarm = swarm_of(campaign, run)
        flight = fly_swarm(swarm, run.law)
        errors = [e.rms_after_transient_m for e in formation_errors(swarm, flight.results)]
        verdict = swarm_verdict(swarm, flight.results)
        holds = sum(1 for r in flight.results.values() for e in r.flight.events if e.text.startswith("Formation: leader silent"))
        separation = min_separation(swarm, flight.results).min_m
        # a campaign may fly less than the leader's mission: an unfinished mission is not a failure here
        flown = all(all(r.startswith("mission unfinished") for r in v.reasons) for v in verdict.vehicles.values())
        ok = flown and separation >= swarm.separation_min_m and all(e <= swarm.error_max_m for e in errors)
        row |= {"formation_rms_max_m": max(errors, default=math.nan), "formation_rms_mean_m": float(np.mean(errors)) if errors else math.nan,
                "min_separation_m": separation, "separation_bound_m": swarm.separation_min_m,
                "lost_share": flight.lost_share, "holds": holds, "ok": int(ok), "status": "ok", "error": ""}
    except Exception as exc:  # a run that fails is a result: the campaign goes on  # noqa: BLE001
        row |= {"status": "failed", "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc(limit=3)}
    row["wall_s"] = time.perf_counter() - started
    return row


def run_swarm_campaign(campaign: SwarmCampaign, results_path: str | Path, *, scheduler: str | None = None, workers: int | None = None,
                       progress: Callable[[int, int], None] | None = None) -> list[dict[str, Any]]:
    """Every run on Dask; each row appended to ``results_path`` as it finishes (an existing
    file is an error: a campaign is not silently mixed with an older one)."""
    from dask.distributed import Client, LocalCluster, as_completed

    results_path = Path(results_path)
    if results_path.exists() and results_path.stat().st_size > 0:
        raise CampaignError(f"{results_path} exists: remove it to run the campaign again")
    runs = campaign.runs()
    writer = ResultsWriter(results_path, COLUMNS)
    cluster = None
    try:
        if scheduler:
            client = Client(scheduler)
        else:
            cluster = LocalCluster(n_workers=workers or max(1, os.cpu_count() or 1), threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=40)
            client = Client(cluster)
        with client:
            futures = [client.submit(execute_swarm_run, campaign, run, pure=False) for run in runs]
            for done, future in enumerate(as_completed(futures), 1):
                writer.write(future.result())
                if progress is not None:
                    progress(done, len(runs))
    finally:
        writer.close()
        if cluster is not None:
            cluster.close()
    return read_results(results_path)


def write_swarm_campaign_report(campaign: SwarmCampaign, rows: list[dict[str, Any]], out_dir: Path) -> Path:
    lines = [f"# {campaign.name}", "", f"{len(rows)} runs of {campaign.swarm.name} ({len(campaign.swarm.vehicles)} vehicles, "
             f"{campaign.swarm.duration_s:g} s); formation error after {campaign.swarm.transient_s:g} s, truth.", "",
             "| law | delay [s] | loss | spacing | seed | worst RMS [m] | mean RMS [m] | closest [m] | not heard | holds | verdict |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: (str(r["law"]), r["delay_s"], r["loss"], r["spacing"], r["seed"])):
        if r.get("status") != "ok":
            lines.append(f"| {r['law']} | {r['delay_s']:g} | {r['loss']:g} | {r['spacing']:g} | {r['seed']} | failed: {r.get('error', '')} ||||||")
            continue
        lines.append(f"| {r['law']} | {r['delay_s']:g} | {r['loss']:g} | {r['spacing']:g} | {r['seed']} | {r['formation_rms_max_m']:.3f} | "
                     f"{r['formation_rms_mean_m']:.3f} | {r['min_separation_m']:.2f} | {r['lost_share']:.1%} | {r['holds']} | "
                     f"{'OK' if r['ok'] else 'FAILED'} |")
    path = out_dir / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl.swarm_campaign", description="A campaign over a swarm's parameters, on Dask.")
    p.add_argument("campaign", help="campaign name (configs/campaigns/NAME.toml) or path")
    p.add_argument("--out", help="output folder (default out/campaign-NAME)")
    p.add_argument("--scheduler", help="an existing Dask scheduler (tcp://host:8786); default: a local cluster")
    p.add_argument("--workers", type=int, help="local cluster size (default: one worker per CPU)")
    args = p.parse_args(argv)
    campaign = load_swarm_campaign(args.campaign)
    out = Path(args.out) if args.out else Path("out") / f"campaign-{campaign.name}"
    out.mkdir(parents=True, exist_ok=True)
    print(f"swarm campaign: {campaign.name}: {len(campaign.runs())} runs of {campaign.swarm.name}; results stream to {out / 'results.csv'}", flush=True)
    started = time.perf_counter()
    rows = run_swarm_campaign(campaign, out / "results.csv", scheduler=args.scheduler, workers=args.workers)
    report = write_swarm_campaign_report(campaign, rows, out)
    failed = sum(1 for r in rows if r.get("status") != "ok")
    print(f"swarm campaign: {len(rows)} runs in {time.perf_counter() - started:.1f} s, {failed} failed; report: {report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
