"""The ``compare`` report: plots like the seed's Figs. 2-9, a top-down trajectory, and
metrics tables (CSV and Markdown) with a check of the seed's claims in numbers.

Plots use matplotlib's non-interactive Agg canvas directly (no pyplot, no global backend
switch), so writing a report changes nothing for the rest of the process.
"""

from __future__ import annotations

import csv
import math

import numpy as np
from dataclasses import dataclass
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from autopilot.control import AXES
from autopilot.model.kinematics import ssa_array
from sitl.metrics import STATE_NAMES, STATE_UNITS, ActuatorMetrics, AxisMetrics, EstimationMetrics, actuator_metrics, axis_metrics, estimation_metrics
from sitl.runner import RunResult
from sitl.scenario import Scenario
from sitl.verdict import Verdict, judge

LAW_STYLE = {"computed-torque": ("tab:blue", "-"), "pd": ("tab:red", "--")}
AXIS_LABEL = {"x": "x (north) [m]", "y": "y (east) [m]", "z": "z (depth) [m]", "phi": "roll [deg]", "theta": "pitch [deg]", "psi": "heading psi [deg]"}
COLUMNS = [
    ("law", "law", "{}"),
    ("axis", "axis", "{}"),
    ("unit", "unit", "{}"),
    ("rms", "RMS error", "{:.4g}"),
    ("max_after_transient", "max error after transient", "{:.4g}"),
    ("settling_time_s", "settling time [s]", "{:.3g}"),
    ("overshoot_pct", "overshoot [%]", "{:.3g}"),
    ("iae", "IAE", "{:.4g}"),
    ("effort", "∫|τ|dt", "{:.4g}"),
    ("peak_tau", "peak |τ|", "{:.4g}"),
]


@dataclass(frozen=True)
class Claim:
    """One of the seed's claims, checked against the metrics."""

    text: str
    holds: bool
    evidence: str


def seed_claims(rows: list[AxisMetrics]) -> list[Claim]:
    """The seed's claims as checks: computed torque has lower RMS error than PD in x, y, z,
    and (reported either way) in psi; PD overshoots more than computed torque in y and z."""
    by = {(r.law, r.axis): r for r in rows}
    claims = []
    for axis in ("x", "y", "z", "psi"):
        ct, pd = by.get(("computed-torque", axis)), by.get(("pd", axis))
        if ct is None or pd is None:
            continue
        claims.append(
            Claim(
                f"computed torque has lower RMS error than PD in {axis}",
                ct.rms < pd.rms,
                f"RMS {ct.rms:.4g} vs {pd.rms:.4g} {ct.unit}",
            )
        )
    for axis in ("y", "z"):
        ct, pd = by.get(("computed-torque", axis)), by.get(("pd", axis))
        if ct is None or pd is None:
            continue
        claims.append(
            Claim(
                f"PD overshoots more than computed torque in {axis}",
                pd.overshoot_pct > ct.overshoot_pct,
                f"overshoot {pd.overshoot_pct:.3g} % (PD) vs {ct.overshoot_pct:.3g} % (computed torque)",
            )
        )
    return claims


def write_report(scenario: Scenario, results: list[RunResult], out_dir: Path) -> dict[str, Path]:
    """Write plots and tables for ``results`` (one per law) into ``out_dir``; returns the files."""
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = all_rows(scenario, results)
    files: dict[str, Path] = {}
    for axis in scenario.control.axes:
        files[f"plot_{axis}"] = _axis_plot(scenario, results, axis, out_dir / f"{axis}.png")
    files["plot_xy"] = _trajectory_plot(scenario, results, out_dir / "trajectory_xy.png")
    files["plot_tau"] = _wrench_plot(scenario, results, out_dir / "wrench.png")
    if any(r.thrusters is not None for r in results):
        files["plot_thrusters"] = _thruster_plot(scenario, results, out_dir / "thrusters.png")
    if any(r.estimation is not None for r in results):
        files["plot_estimation"] = _estimation_plot(scenario, results, out_dir / "estimation_error.png")
    files["metrics_csv"] = _write_csv(rows, out_dir / "metrics.csv")
    files["metrics_md"] = _write_markdown(scenario, results, rows, out_dir / "report.md")
    return files


def _figure(width: float = 8.0, height: float = 4.0) -> Figure:
    fig = Figure(figsize=(width, height), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _axis_plot(scenario: Scenario, results: list[RunResult], axis: str, path: Path) -> Path:
    i = AXES.index(axis)
    scale = math.degrees(1.0) if i >= 3 else 1.0
    fig = _figure()
    ax = fig.add_subplot()
    ref = results[0]
    ax.plot(ref.t, ref.eta_d_ned[:, i] * scale, color="black", lw=1.2, ls=":", label="reference")
    for result in results:
        color, style = LAW_STYLE.get(result.law, (None, "-"))
        ax.plot(result.t, result.eta_ned[:, i] * scale, color=color, ls=style, lw=1.4, label=result.law)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(AXIS_LABEL[axis])
    if axis == "z":
        ax.invert_yaxis()  # depth grows downwards
    ax.set_title(f"{scenario.name}: {axis}")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    fig.savefig(path)
    return path


def _trajectory_plot(scenario: Scenario, results: list[RunResult], path: Path) -> Path:
    fig = _figure(6.0, 6.0)
    ax = fig.add_subplot()
    ref = results[0]
    # north up, east right: plot east on the horizontal axis
    ax.plot(ref.eta_d_ned[:, 1], ref.eta_d_ned[:, 0], color="black", ls=":", lw=1.2, label="reference")
    for result in results:
        color, style = LAW_STYLE.get(result.law, (None, "-"))
        ax.plot(result.eta_ned[:, 1], result.eta_ned[:, 0], color=color, ls=style, lw=1.4, label=result.law)
    ax.plot([ref.eta_ned[0, 1]], [ref.eta_ned[0, 0]], "ko", ms=4, label="start")
    ax.set_xlabel("y (east) [m]")
    ax.set_ylabel("x (north) [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"{scenario.name}: top view")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    fig.savefig(path)
    return path


def _wrench_plot(scenario: Scenario, results: list[RunResult], path: Path) -> Path:
    names = ["X [N]", "Y [N]", "Z [N]", "K [N m]", "M [N m]", "N [N m]"]
    shown = [AXES.index(a) for a in scenario.control.axes]
    fig = _figure(8.0, 2.0 * len(shown))
    axes = fig.subplots(len(shown), 1, sharex=True, squeeze=False)[:, 0]
    for ax, i in zip(axes, shown):
        for result in results:
            color, style = LAW_STYLE.get(result.law, (None, "-"))
            ax.plot(result.t, result.applied[:, i], color=color, ls=style, lw=1.0, label=result.law)
        ax.set_ylabel(names[i])
        ax.grid(True, alpha=0.3)
    axes[0].set_title(f"{scenario.name}: body wrench applied")
    axes[0].legend(loc="best")
    axes[-1].set_xlabel("time [s]")
    fig.savefig(path)
    return path


def _thruster_plot(scenario: Scenario, results: list[RunResult], path: Path) -> Path:
    with_thrusters = [r for r in results if r.thrusters is not None]
    fig = _figure(8.0, 2.6 * len(with_thrusters))
    axes = fig.subplots(len(with_thrusters), 1, sharex=True, squeeze=False)[:, 0]
    for ax, result in zip(axes, with_thrusters):
        rec = result.thrusters
        for j, name in enumerate(rec.names):
            ax.plot(result.t, rec.thrust_n[:, j], lw=0.9, label=name)
        ax.axhline(float(rec.f_max.max()), color="grey", lw=0.8, ls=":")
        ax.axhline(float(rec.f_min.min()), color="grey", lw=0.8, ls=":")
        ax.set_ylabel("thrust [N]")
        ax.set_title(f"{scenario.name}: {result.law}, thrust per thruster (limits dotted)")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=7, ncol=2)
    axes[-1].set_xlabel("time [s]")
    fig.savefig(path)
    return path


def _estimation_plot(scenario: Scenario, results: list[RunResult], path: Path) -> Path:
    shown = [0, 1, 2, 5]  # x, y, z, psi
    fig = _figure(8.0, 2.0 * len(shown))
    axes = fig.subplots(len(shown), 1, sharex=True, squeeze=False)[:, 0]
    for ax, i in zip(axes, shown):
        scale = math.degrees(1.0) if i >= 3 else 1.0
        for result in results:
            rec = result.estimation
            if rec is None:
                continue
            color, style = LAW_STYLE.get(result.law, (None, "-"))
            error = rec.eta_ned[:, i] - result.eta_ned[:, i]
            if i >= 3:
                error = ssa_array(error)
            ax.plot(result.t, error * scale, color=color, ls=style, lw=0.8, label=f"{result.law} error")
            sigma = 2.0 * np.sqrt(rec.P_diag[:, i]) * scale
            ax.fill_between(result.t, -sigma, sigma, color=color, alpha=0.12, lw=0, label=f"{result.law} ±2σ (horizon)")
        ax.set_ylabel(f"{STATE_NAMES[i]} [{STATE_UNITS[i]}]")
        ax.grid(True, alpha=0.3)
    axes[0].set_title(f"{scenario.name}: estimate minus truth")
    axes[0].legend(loc="upper right", fontsize=7, ncol=2)
    axes[-1].set_xlabel("time [s]")
    fig.savefig(path)
    return path


def estimation_markdown(rows: list[EstimationMetrics]) -> str:
    head = ["law"] + [f"{n} [{u}]" for n, u in zip(STATE_NAMES, STATE_UNITS)] + ["mean NEES (12)", "unhealthy"]
    lines = ["RMS estimation error per state (after the first 2 s):", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lines.append("| " + " | ".join([r.law] + [f"{v:.3g}" for v in r.rms] + [f"{r.mean_nees:.3g}", f"{r.unhealthy_share:.1%}"]) + " |")
    if rows:
        sensors = list(rows[0].counters)
        lines += ["", "Per sensor (first law): mean NIS (its dimension if consistent) and counters:", ""]
        lines.append("| sensor | mean NIS | fused | gated | reset | invalid | late | stale at end |")
        lines.append("|---|---|---|---|---|---|---|---|")
        for name in sensors:
            c = rows[0].counters[name]
            lines.append(
                f"| {name} | {rows[0].nis.get(name, math.nan):.3g} | {c['fused']} | {c['gated']} | {c.get('reset', 0)} | {c['invalid']} | {c['late']} | {c['stale']} |"
            )
    return "\n".join(lines)


ACTUATOR_COLUMNS = [
    ("law", "law", "{}"),
    ("saturation_share", "time with a thruster at a limit", "{:.1%}"),
    ("worst_thruster", "most saturated thruster", "{}"),
    ("worst_thruster_share", "its share", "{:.1%}"),
    ("peak_thrust_n", "peak |thrust| [N]", "{:.4g}"),
    ("mean_abs_thrust_n", "mean |thrust| [N]", "{:.4g}"),
]


def actuator_markdown(rows: list[ActuatorMetrics]) -> str:
    lines = ["| " + " | ".join(c[1] for c in ACTUATOR_COLUMNS) + " |", "|" + "---|" * len(ACTUATOR_COLUMNS)]
    for row in rows:
        values = row.as_row()
        lines.append("| " + " | ".join(fmt.format(values[key]) for key, _, fmt in ACTUATOR_COLUMNS) + " |")
    return "\n".join(lines)


def _write_csv(rows: list[AxisMetrics], path: Path) -> Path:
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=[c[0] for c in COLUMNS])
        writer.writeheader()
        for row in rows:
            writer.writerow(row.as_row())
    return path


def _fmt(fmt: str, value: object) -> str:
    if isinstance(value, float) and math.isnan(value):
        return "not settled" if fmt == "{:.3g}" else "n/a"
    return fmt.format(value)


def metrics_markdown(rows: list[AxisMetrics]) -> str:
    lines = ["| " + " | ".join(c[1] for c in COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for row in rows:
        values = row.as_row()
        lines.append("| " + " | ".join(_fmt(fmt, values[key]) for key, _, fmt in COLUMNS) + " |")
    return "\n".join(lines)


def verdicts(scenario: Scenario, results: list[RunResult]) -> dict[str, Verdict]:
    """Each flown law's verdict (laws whose flight was not recorded have none)."""
    return {r.law: judge(r.t, r.flight, expected_failsafes=scenario.expected_failsafes) for r in results if r.flight is not None}


def _flight_section(scenario: Scenario, results: list[RunResult]) -> list[str]:
    out = ["## Flight events", ""]
    for result in results:
        if result.flight is None:
            continue
        out.append(f"### `{result.law}`")
        out.append("")
        if not result.flight.events:
            out.append("- (none)")
        for event in result.flight.events:
            out.append(f"- {event.t:8.2f} s  {event.severity:<8} {event.text}")
        out.append("")
    return out


def _write_markdown(scenario: Scenario, results: list[RunResult], rows: list[AxisMetrics], path: Path) -> Path:
    judged = verdicts(scenario, results)
    out = [f"# {scenario.name}", ""]
    for law, verdict in judged.items():
        out.append(f"**{law}: {verdict.line}**  ")
    out += [
        "",
        scenario.description,
        "",
        f"- vehicle `{scenario.vehicle.name}` at fidelity `{scenario.fidelity}`; "
        f"law model fidelity `{scenario.control.model_fidelity}`",
        f"- {scenario.duration_s:g} s at a {scenario.step_s:g} s step (RK4, wrench held over each step); "
        + (
            "ideal actuators"
            if scenario.actuators.mode == "ideal"
            else f"through the vehicle's {len(scenario.vehicle.thrusters)} thrusters (allocator `{scenario.actuators.allocator}`, "
            f"slew limit {scenario.actuators.slew_rate_n_per_s or 'none'} N/s, thrust curve, lag, saturation)"
        )
        + (
            "; the laws see the true state"
            if scenario.estimation.mode == "truth"
            else f"; the laws fly on the EKF's estimate from simulated sensors ({', '.join(m.name for m in scenario.estimation.sensors)}; "
            f"seed {scenario.estimation.seed})"
        ),
        f"- controlled axes: {', '.join(scenario.control.axes)}; metrics: transient {scenario.metrics.transient_s:g} s, "
        f"settling band max({scenario.metrics.settling_fraction:g} x peak error, floor)",
        "",
        "## Gains",
        "",
    ]
    for result in results:
        gains = "; ".join(f"{k} = [{', '.join(f'{v:.6g}' for v in vals)}]" for k, vals in result.gains.items())
        out.append(f"- `{result.law}`: {gains} (per axis {', '.join(scenario.control.axes)})")
    out += ["", "## Metrics", "", "Angles in degrees; ∫|τ|dt and peak |τ| are of the body wrench component of the axis (X, Y, Z, N).", ""]
    out.append(metrics_markdown(rows))
    actuator_rows = [a for a in (actuator_metrics(r) for r in results) if a is not None]
    if actuator_rows:
        out += ["", "## Thrusters", "", actuator_markdown(actuator_rows)]
    estimation_rows = [e for e in (estimation_metrics(r) for r in results) if e is not None]
    if estimation_rows:
        out += ["", "## Estimation", "", estimation_markdown(estimation_rows)]
    claims = seed_claims(rows)
    if claims:
        out += ["", "## The seed's claims, in numbers", ""]
        for claim in claims:
            out.append(f"- {'holds' if claim.holds else 'does NOT hold'}: {claim.text} ({claim.evidence})")
    out += [""] + _flight_section(scenario, results)
    out += ["## Plots", ""]
    for axis in scenario.control.axes:
        out.append(f"- ![{axis}]({axis}.png)")
    out += ["- ![top view](trajectory_xy.png)", "- ![wrench](wrench.png)"]
    if actuator_rows:
        out.append("- ![thrusters](thrusters.png)")
    if estimation_rows:
        out.append("- ![estimation error](estimation_error.png)")
    out.append("")
    path.write_text("\n".join(out))
    return path


def summary_lines(rows: list[AxisMetrics]) -> list[str]:
    """A compact text table for the terminal."""
    header = f"{'law':<16}{'axis':<6}{'RMS':>10}{'max>tr':>10}{'settle s':>10}{'overshoot%':>11}{'IAE':>10}"
    lines = [header]
    for r in rows:
        settle = "-" if math.isnan(r.settling_time_s) else f"{r.settling_time_s:.2f}"
        lines.append(f"{r.law:<16}{r.axis:<6}{r.rms:>10.4g}{r.max_after_transient:>10.4g}{settle:>10}{r.overshoot_pct:>11.3g}{r.iae:>10.4g}")
    return lines


def all_rows(scenario: Scenario, results: list[RunResult]) -> list[AxisMetrics]:
    return [row for result in results for row in axis_metrics(result, scenario.metrics, scenario.control.axes)]

