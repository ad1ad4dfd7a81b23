"""The report of a swarm flight: formation error per follower, the closest approach of any two
vehicles against the bound, what the acoustic channel lost, each vehicle's flight verdict,
a top view and a depth plot with every vehicle, and the swarm's verdict line.

Everything is measured on the plant's truth (never on what the vehicles estimated):

- a follower's **formation error** at t is the distance (3-D, m) from its true position to
  its slot placed on the leader's true pose at t, ``p_L + R_z(psi_L) s``; its RMS over the
  flight and over t >= ``transient_s``, and its largest value after the transient;
- the **separation** of two vehicles is the distance between their true positions (centre
  to centre); the minimum over every pair and every step, with the pair and the time;
- the **loss share** is, of every packet a receiver could have heard, the share it did not
  (lost, out of range, or sent in an outage), from the channel's own counts.

The swarm's flight is OK when every vehicle's own verdict is (:func:`sitl.verdict.judge`),
no two vehicles came closer than ``separation_min_m``, and every follower's RMS formation
error after the transient is within ``error_max_m``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from sitl.runner import RunResult
from sitl.swarm import Swarm
from sitl.verdict import Verdict, judge


@dataclass(frozen=True)
class FollowerError:
    system_id: int
    rms_m: float
    rms_after_transient_m: float
    max_after_transient_m: float


@dataclass(frozen=True)
class Separation:
    min_m: float
    pair: tuple[int, int]
    t: float


@dataclass(frozen=True)
class ChannelSummary:
    offered: int
    delivered: int
    lost: int
    out_of_range: int
    cut: int

    @property
    def lost_share(self) -> float:
        done = self.delivered + self.lost + self.out_of_range + self.cut
        return (self.lost + self.out_of_range + self.cut) / done if done else 0.0


@dataclass(frozen=True)
class SwarmVerdict:
    ok: bool
    line: str
    vehicles: dict[int, Verdict]


def slot_positions(swarm: Swarm, leader_eta: np.ndarray, slot_m: np.ndarray) -> np.ndarray:
    """Where a slot ``slot_m`` (3,) is for the leader's poses ``leader_eta`` (K, 6): (K, 3)."""
    psi = leader_eta[:, 5]
    c, s = np.cos(psi), np.sin(psi)
    out = leader_eta[:, 0:3].copy()
    out[:, 0] += c * slot_m[0] - s * slot_m[1]
    out[:, 1] += s * slot_m[0] + c * slot_m[1]
    out[:, 2] += slot_m[2]
    return out


def formation_errors(swarm: Swarm, results: dict[int, RunResult]) -> list[FollowerError]:
    leader = results[swarm.leader.system_id]
    rows = []
    for v in swarm.vehicles:
        if v.slot_m is None:
            continue
        r = results[v.system_id]
        error = np.linalg.norm(r.eta_ned[:, 0:3] - slot_positions(swarm, leader.eta_ned, np.asarray(v.slot_m)), axis=1)
        late = error[r.t >= swarm.transient_s - 1e-9]
        rows.append(FollowerError(v.system_id, float(np.sqrt(np.mean(error**2))),
                                  float(np.sqrt(np.mean(late**2))) if late.size else math.nan, float(late.max()) if late.size else math.nan))
    return rows


def formation_error_series(swarm: Swarm, results: dict[int, RunResult], system_id: int) -> np.ndarray:
    """A follower's formation error per step (m)."""
    leader = results[swarm.leader.system_id]
    r = results[system_id]
    return np.linalg.norm(r.eta_ned[:, 0:3] - slot_positions(swarm, leader.eta_ned, np.asarray(swarm.vehicle(system_id).slot_m)), axis=1)


def min_separation(swarm: Swarm, results: dict[int, RunResult]) -> Separation:
    ids = sorted(results)
    best = Separation(math.inf, (0, 0), math.nan)
    for a_i, a in enumerate(ids):
        for b in ids[a_i + 1:]:
            ra, rb = results[a], results[b]
            gap = np.linalg.norm(ra.eta_ned[:, 0:3] - rb.eta_ned[:, 0:3], axis=1)
            k = int(np.argmin(gap))
            if gap[k] < best.min_m:
                best = Separation(float(gap[k]), (a, b), float(ra.t[k]))
    return best


def channel_summary(acoustic_npz: Path) -> ChannelSummary:
    with np.load(acoustic_npz) as data:
        values = dict(zip((str(n) for n in data["counter_names"]), (int(v) for v in data["counters"])))
    return ChannelSummary(values["offered"], values["delivered"], values["lost"], values["out_of_range"], values["cut"])


def swarm_verdict(swarm: Swarm, results: dict[int, RunResult]) -> SwarmVerdict:
    vehicles = {sid: judge(r.t, r.flight) for sid, r in results.items() if r.flight is not None}
    reasons = [f"vehicle {sid}: {v.line}" for sid, v in vehicles.items() if not v.ok]
    sep = min_separation(swarm, results)
    if sep.min_m < swarm.separation_min_m:
        reasons.append(f"vehicles {sep.pair[0]} and {sep.pair[1]} came {sep.min_m:.2f} m apart at {sep.t:.1f} s (bound {swarm.separation_min_m:g} m)")
    errors = formation_errors(swarm, results)
    for e in errors:
        if not e.rms_after_transient_m <= swarm.error_max_m:
            reasons.append(f"follower {e.system_id}: formation error RMS {e.rms_after_transient_m:.2f} m after {swarm.transient_s:g} s "
                           f"(bound {swarm.error_max_m:g} m)")
    worst = max((e.rms_after_transient_m for e in errors), default=0.0)
    if reasons:
        return SwarmVerdict(False, "swarm FAILED: " + "; ".join(reasons), vehicles)
    return SwarmVerdict(True, f"swarm OK: {len(results)} vehicles flown, closest approach {sep.min_m:.2f} m (bound {swarm.separation_min_m:g} m), "
                              f"worst formation RMS {worst:.2f} m after {swarm.transient_s:g} s (bound {swarm.error_max_m:g} m)", vehicles)


def _figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _top_view(swarm: Swarm, results: dict[int, RunResult], path: Path) -> Path:
    fig = _figure(6.5, 6.5)
    ax = fig.add_subplot()
    mission = np.array(swarm.leader.scenario.mission)
    ax.plot(mission[:, 1], mission[:, 0], "k:", lw=1.0, marker="x", label="leader's mission")
    for sid, r in sorted(results.items()):
        role = swarm.vehicle(sid).role
        line, = ax.plot(r.eta_ned[:, 1], r.eta_ned[:, 0], lw=1.6 if role == "leader" else 1.2, label=f"{sid} ({role})")
        ax.plot(r.eta_ned[0, 1], r.eta_ned[0, 0], "o", color=line.get_color(), ms=4)
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(f"{swarm.name}: top view (truth)")
    fig.savefig(path)
    return path


def _depth_plot(swarm: Swarm, results: dict[int, RunResult], path: Path) -> Path:
    fig = _figure(8.0, 3.5)
    ax = fig.add_subplot()
    for sid, r in sorted(results.items()):
        ax.plot(r.t, r.eta_ned[:, 2], lw=1.2, label=f"{sid} ({swarm.vehicle(sid).role})")
    ax.invert_yaxis()
    ax.set_xlabel("time [s]")
    ax.set_ylabel("depth [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(f"{swarm.name}: depth (truth)")
    fig.savefig(path)
    return path


def _error_plot(swarm: Swarm, results: dict[int, RunResult], path: Path) -> Path:
    fig = _figure(8.0, 3.5)
    ax = fig.add_subplot()
    for v in swarm.vehicles:
        if v.slot_m is not None:
            ax.plot(results[v.system_id].t, formation_error_series(swarm, results, v.system_id), lw=1.2, label=f"follower {v.system_id}")
    ax.axvline(swarm.transient_s, color="grey", ls=":", lw=1.0)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("formation error [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(f"{swarm.name}: distance from the slot (truth)")
    fig.savefig(path)
    return path


def formation_table(errors: list[FollowerError]) -> list[str]:
    out = ["| follower | RMS [m] | RMS after transient [m] | max after transient [m] |", "|---|---|---|---|"]
    for e in errors:
        out.append(f"| {e.system_id} | {e.rms_m:.3f} | {e.rms_after_transient_m:.3f} | {e.max_after_transient_m:.3f} |")
    return out


def write_swarm_report(swarm: Swarm, law: str, results: dict[int, RunResult], acoustic_npz: Path, out_dir: Path,
                       texts: dict[int, list[str]] | None = None) -> dict[str, Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    files = {"plot_top": _top_view(swarm, results, out_dir / "top_view.png"), "plot_depth": _depth_plot(swarm, results, out_dir / "depth.png"),
             "plot_error": _error_plot(swarm, results, out_dir / "formation_error.png")}
    verdict = swarm_verdict(swarm, results)
    errors = formation_errors(swarm, results)
    sep = min_separation(swarm, results)
    channel = channel_summary(acoustic_npz)
    lines = [f"# {swarm.name} ({law})", "", f"**{verdict.line}**", "", swarm.description, "", "## Formation error (truth)", ""]
    lines += formation_table(errors)
    lines += ["", "## Separation", "",
              f"Closest approach {sep.min_m:.3f} m, vehicles {sep.pair[0]} and {sep.pair[1]} at {sep.t:.2f} s; bound {swarm.separation_min_m:g} m.", "",
              "## Acoustic channel", "",
              f"{channel.offered} packets offered to receivers, {channel.delivered} delivered, {channel.lost} lost, "
              f"{channel.out_of_range} out of range, {channel.cut} cut: {channel.lost_share:.1%} not heard.", "",
              "## Vehicles", ""]
    for sid, v in verdict.vehicles.items():
        lines.append(f"- {sid} ({swarm.vehicle(sid).role}): {v.line}")
    lines += ["", "## Flight events", ""]
    for sid, r in sorted(results.items()):
        for e in r.flight.events if r.flight is not None else ():
            lines.append(f"- {sid}: {e.t:8.2f} s  {e.severity:<8} {e.text}")
    lines += ["", "![top view](top_view.png)", "", "![depth](depth.png)", "", "![formation error](formation_error.png)", ""]
    files["report_md"] = out_dir / "report.md"
    files["report_md"].write_text("\n".join(lines))
    return files
