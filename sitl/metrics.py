"""Tracking metrics per controlled axis, from a :class:`~sitl.runner.RunResult`.

For the pose error e = eta_d - eta (heading wrapped to (-pi, pi]) of each axis:

- ``rms``: root mean square over the whole run (transient included);
- ``max_after_transient``: max |e| for t >= ``transient_s``;
- ``settling_time_s``: the first time after which |e| stays within
  max(``settling_fraction`` · max|e|, ``settling_floor``); NaN if it never does;
- ``overshoot_pct``: how far e swings past zero against the sign it had at its peak,
  after that peak, in % of the peak |e| (0 for a monotone approach);
- ``iae``: integral of |e| dt;
- ``effort``: integral of |tau_i| dt and ``peak_tau`` max |tau_i| for the body wrench
  component that drives the axis (X for x, Y for y, Z for z, K, M, N for the angles), of
  the wrench that reached the plant (the law's own with ideal actuators).

With thrusters, :func:`actuator_metrics` adds per run: the share of control steps in which
any thruster was at a limit, the worst thruster's share, and peak and mean |thrust|.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from autopilot.control import AXES
from autopilot.model.kinematics import ssa_array
from sitl.runner import RunResult
from sitl.scenario import MetricsSpec

ANGLE_INDICES = (3, 4, 5)


@dataclass(frozen=True)
class AxisMetrics:
    law: str
    axis: str
    unit: str
    rms: float
    max_after_transient: float
    settling_time_s: float
    overshoot_pct: float
    iae: float
    effort: float
    peak_tau: float

    def as_row(self) -> dict[str, float | str]:
        return asdict(self)


def pose_errors(result: RunResult) -> np.ndarray:
    """e = eta_d - eta per step (N + 1, 6), angles wrapped to (-pi, pi]."""
    e = result.eta_d_ned - result.eta_ned
    for i in ANGLE_INDICES:
        e[:, i] = ssa_array(e[:, i])
    return e


def _trapezoid(y: np.ndarray, t: np.ndarray) -> float:
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t))) if len(t) > 1 else 0.0


def settling_time(t: np.ndarray, err: np.ndarray, band: float) -> float:
    """First time after which |err| <= band to the end; NaN if |err| ends outside the band."""
    outside = np.flatnonzero(np.abs(err) > band)
    if outside.size == 0:
        return float(t[0])
    last = outside[-1]
    return float(t[last + 1]) if last + 1 < len(t) else math.nan


def overshoot_pct(err: np.ndarray) -> float:
    peak = int(np.argmax(np.abs(err)))
    magnitude = abs(err[peak])
    if magnitude == 0.0:
        return 0.0
    past_zero = -np.sign(err[peak]) * err[peak:]
    return float(max(0.0, past_zero.max()) / magnitude * 100.0)


def axis_metrics(result: RunResult, spec: MetricsSpec, axes: tuple[str, ...]) -> list[AxisMetrics]:
    errors = pose_errors(result)
    t = result.t
    after = t >= spec.transient_s
    rows = []
    for k, axis in enumerate(axes):
        i = AXES.index(axis)
        e = errors[:, i]
        angle = i in ANGLE_INDICES
        scale = math.degrees(1.0) if angle else 1.0  # reported in deg for angles
        band = max(spec.settling_fraction * float(np.max(np.abs(e))), float(spec.settling_floor[k]))
        tau_i = np.abs(result.applied[:, i])
        rows.append(
            AxisMetrics(
                law=result.law,
                axis=axis,
                unit="deg" if angle else "m",
                rms=float(np.sqrt(np.mean(e * e))) * scale,
                max_after_transient=float(np.max(np.abs(e[after]))) * scale if after.any() else math.nan,
                settling_time_s=settling_time(t, e, band),
                overshoot_pct=overshoot_pct(e),
                iae=_trapezoid(np.abs(e), t) * scale,
                effort=_trapezoid(tau_i, t),
                peak_tau=float(tau_i.max()),
            )
        )
    return rows


@dataclass(frozen=True)
class ActuatorMetrics:
    law: str
    saturation_share: float  # of control steps with any thruster at a limit
    worst_thruster: str
    worst_thruster_share: float
    peak_thrust_n: float
    mean_abs_thrust_n: float

    def as_row(self) -> dict[str, float | str]:
        return asdict(self)


def actuator_metrics(result: RunResult) -> ActuatorMetrics | None:
    rec = result.thrusters
    if rec is None:
        return None
    per_thruster = rec.saturated.mean(axis=0)
    worst = int(np.argmax(per_thruster))
    return ActuatorMetrics(
        law=result.law,
        saturation_share=float(rec.saturated.any(axis=1).mean()),
        worst_thruster=rec.names[worst],
        worst_thruster_share=float(per_thruster[worst]),
        peak_thrust_n=float(np.abs(rec.thrust_n).max()),
        mean_abs_thrust_n=float(np.abs(rec.thrust_n).mean()),
    )


STATE_NAMES = ("x", "y", "z", "phi", "theta", "psi", "u", "v", "w", "p", "q", "r")
STATE_UNITS = ("m", "m", "m", "deg", "deg", "deg", "m/s", "m/s", "m/s", "deg/s", "deg/s", "deg/s")


@dataclass(frozen=True)
class EstimationMetrics:
    """RMS error of the estimate the law flew on, per state (reported in STATE_UNITS), after
    ``skip_s``; the mean NEES at the horizon (12 for a consistent filter) and per sensor the
    mean NIS (its dimension for a consistent filter) and counters."""

    law: str
    rms: tuple[float, ...]
    mean_nees: float
    nis: dict[str, float]
    counters: dict[str, dict[str, object]]
    unhealthy_share: float


def estimation_metrics(result: RunResult, skip_s: float = 2.0) -> EstimationMetrics | None:
    rec = result.estimation
    if rec is None:
        return None
    keep = result.t >= min(skip_s, result.t[-1])
    error = np.concatenate((rec.eta_ned - result.eta_ned, rec.nu_body - result.nu_body), axis=1)[keep]
    error[:, 3:6] = ssa_array(error[:, 3:6])
    rms = np.sqrt(np.mean(error * error, axis=0))
    rms[3:] = np.degrees(rms[3:])  # angles and rates in degrees; velocities stay m/s
    rms[6:9] = np.radians(rms[6:9])
    return EstimationMetrics(
        law=result.law,
        rms=tuple(float(v) for v in rms),
        mean_nees=float(np.nanmean(rec.nees[keep])),
        nis={name: float(np.mean(v)) if len(v) else math.nan for name, v in rec.nis.items()},
        counters=rec.counters,
        unhealthy_share=float(np.mean(rec.health[keep] >= 2)),
    )
