"""Force ↔ command for a thruster from its measured steady thrust curve (DESIGN.md §5).

A curve is a table of (PWM µs, thrust N), non-decreasing, zero over a dead band around
neutral and asymmetric (the T200 gives ~78 % of its forward thrust in reverse). The forward
map PWM → thrust interpolates the table linearly. The inverse thrust → PWM interpolates each
branch on its own, so that any non-zero thrust, however small, jumps the dead band to the
edge where thrust begins (a thruster asked for 0.01 N must leave the dead band, not sit at
neutral), zero thrust is the neutral pulse, and thrust beyond the table saturates at its end
pulse: the output never leaves [min_pwm_us, max_pwm_us].

Command units: PWM µs; normalised [-1, 1] = (pwm - neutral) / half-range (MAVLink
``HIL_ACTUATOR_CONTROLS``, ArduSub's convention); DroneCAN ``esc.RawCommand`` units
round(normalised × 8191).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
from numba import njit

from autopilot.config import Table
from autopilot.errors import ConfigError
from autopilot.model.constants import GRAVITY

RAW_COMMAND_MAX = 8191


@dataclass(frozen=True)
class ThrustCurve:
    """A thruster's steady thrust against PWM. Arrays (k,) increasing in PWM; thrust in N."""

    name: str
    pwm_us: np.ndarray
    thrust_n: np.ndarray
    neutral_pwm_us: float
    min_pwm_us: float
    max_pwm_us: float
    # the inverse, branch by branch: thrust (increasing) → PWM
    fwd_thrust_n: np.ndarray
    fwd_pwm_us: np.ndarray
    rev_thrust_n: np.ndarray
    rev_pwm_us: np.ndarray

    @property
    def max_forward_n(self) -> float:
        return float(self.thrust_n[-1])

    @property
    def max_reverse_n(self) -> float:
        return float(-self.thrust_n[0])

    @property
    def dead_band_us(self) -> tuple[float, float]:
        return float(self.rev_pwm_us[-1]), float(self.fwd_pwm_us[0])

    @property
    def half_range_us(self) -> float:
        return 0.5 * (self.max_pwm_us - self.min_pwm_us)

    @classmethod
    def from_points(
        cls,
        name: str,
        pwm_us: np.ndarray,
        thrust_n: np.ndarray,
        *,
        neutral_pwm_us: float = 1500.0,
        min_pwm_us: float | None = None,
        max_pwm_us: float | None = None,
        source: str | None = None,
    ) -> "ThrustCurve":
        pwm = np.asarray(pwm_us, dtype=np.float64)
        thrust = np.asarray(thrust_n, dtype=np.float64)
        where = dict(source=source, key="points")
        if pwm.ndim != 1 or pwm.shape != thrust.shape or pwm.size < 4:
            raise ConfigError("a thrust curve needs at least 4 (pwm, thrust) points", **where)
        if not (np.all(np.isfinite(pwm)) and np.all(np.isfinite(thrust))):
            raise ConfigError("thrust curve points must be finite", **where)
        if np.any(np.diff(pwm) <= 0):
            raise ConfigError("PWM must increase strictly from point to point", **where)
        if np.any(np.diff(thrust) < 0):
            i = int(np.flatnonzero(np.diff(thrust) < 0)[0])
            raise ConfigError(f"thrust must not decrease with PWM (at {pwm[i]:g} -> {pwm[i + 1]:g} µs)", **where)
        if not (thrust[0] < 0.0 < thrust[-1]):
            raise ConfigError("the curve must span reverse (< 0) and forward (> 0) thrust", **where)
        zero = np.flatnonzero(thrust == 0.0)
        if zero.size == 0:
            raise ConfigError("the curve must contain zero thrust (its dead band, or one neutral point)", **where)
        lo_edge, hi_edge = int(zero[0]), int(zero[-1])
        lo_pwm = float(pwm[0] if min_pwm_us is None else min_pwm_us)
        hi_pwm = float(pwm[-1] if max_pwm_us is None else max_pwm_us)
        if not (lo_pwm <= pwm[0] and pwm[-1] <= hi_pwm and pwm[lo_edge] <= neutral_pwm_us <= pwm[hi_edge]):
            raise ConfigError("neutral must lie in the dead band and the points within [min_pwm_us, max_pwm_us]", **where)
        if np.any(np.diff(thrust[hi_edge:]) <= 0) or np.any(np.diff(thrust[: lo_edge + 1]) <= 0):
            raise ConfigError("outside the dead band thrust must increase strictly with PWM (else it has no inverse)", **where)
        arrays = dict(
            pwm_us=pwm,
            thrust_n=thrust,
            fwd_thrust_n=thrust[hi_edge:].copy(),
            fwd_pwm_us=pwm[hi_edge:].copy(),
            rev_thrust_n=thrust[: lo_edge + 1].copy(),
            rev_pwm_us=pwm[: lo_edge + 1].copy(),
        )
        for arr in arrays.values():
            arr.flags.writeable = False
        return cls(name=name, neutral_pwm_us=float(neutral_pwm_us), min_pwm_us=lo_pwm, max_pwm_us=hi_pwm, **arrays)

    def thrust(self, pwm_us: np.ndarray | float) -> np.ndarray:
        """Steady thrust (N) at a pulse width, clamped to the table's ends."""
        # np.interp clamps to the table's ends, which lie within [min_pwm_us, max_pwm_us]
        return np.interp(pwm_us, self.pwm_us, self.thrust_n)

    def pwm(self, thrust_n: np.ndarray | float) -> np.ndarray:
        """The pulse width (µs) for a thrust (N): see the module docstring for the dead band."""
        f = np.atleast_1d(np.asarray(thrust_n, dtype=np.float64))
        return _thrust_to_pwm(f, self.fwd_thrust_n, self.fwd_pwm_us, self.rev_thrust_n, self.rev_pwm_us, self.neutral_pwm_us)

    def normalised(self, pwm_us: np.ndarray) -> np.ndarray:
        """PWM µs → [-1, 1] about neutral (NaN → 0, neutral)."""
        pwm = np.nan_to_num(np.asarray(pwm_us, dtype=np.float64), nan=self.neutral_pwm_us)
        return np.clip((pwm - self.neutral_pwm_us) / self.half_range_us, -1.0, 1.0)

    def pwm_from_normalised(self, command_norm: np.ndarray) -> np.ndarray:
        """[-1, 1] → PWM µs (NaN → neutral)."""
        norm = np.nan_to_num(np.asarray(command_norm, dtype=np.float64), nan=0.0, posinf=1.0, neginf=-1.0)
        return self.neutral_pwm_us + np.clip(norm, -1.0, 1.0) * self.half_range_us


def raw_command(command_norm: np.ndarray) -> np.ndarray:
    """Normalised [-1, 1] → DroneCAN ``uavcan.equipment.esc.RawCommand`` units (int, ±8191).

    A NaN command becomes 0 (neutral): an ESC must never be sent what a NaN casts to.
    """
    norm = np.nan_to_num(np.asarray(command_norm, dtype=np.float64), nan=0.0, posinf=1.0, neginf=-1.0)
    return np.rint(np.clip(norm, -1.0, 1.0) * RAW_COMMAND_MAX).astype(np.int64)


def normalised_from_raw(raw: np.ndarray) -> np.ndarray:
    return np.clip(np.asarray(raw, dtype=np.float64) / RAW_COMMAND_MAX, -1.0, 1.0)


@njit(cache=True)
def _interp_increasing(x, xs, ys):
    """Linear interpolation on increasing xs, clamped to the ends (scalar)."""
    n = xs.shape[0]
    if x <= xs[0]:
        return ys[0]
    if x >= xs[n - 1]:
        return ys[n - 1]
    lo, hi = 0, n - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if xs[mid] <= x:
            lo = mid
        else:
            hi = mid
    t = (x - xs[lo]) / (xs[hi] - xs[lo])
    return ys[lo] + t * (ys[hi] - ys[lo])


@njit(cache=True)
def _thrust_to_pwm(f, fwd_f, fwd_pwm, rev_f, rev_pwm, neutral):
    out = np.empty(f.shape[0])
    for i in range(f.shape[0]):
        v = f[i]
        if v > 0.0:
            out[i] = _interp_increasing(v, fwd_f, fwd_pwm)
        elif v < 0.0:
            out[i] = _interp_increasing(v, rev_f, rev_pwm)
        else:
            out[i] = neutral
    return out


def curve_from_config(raw: Mapping[str, Any], *, source: str | None = None) -> ThrustCurve:
    """Validate a thrust-curve file (``configs/thrusters/*.toml``)."""
    t = Table(raw, source=source)
    name = t.string("name")
    t.string("description", "")
    neutral = t.number("neutral_pwm_us", 1500.0, min=500.0, max=2500.0)
    lo = t.number("min_pwm_us", min=500.0, max=2500.0)
    hi = t.number("max_pwm_us", min=500.0, max=2500.0)
    points = t._get("points", None)
    if not isinstance(points, list) or not points or not all(
        isinstance(p, list) and len(p) == 2 and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in p)
        for p in points
    ):
        raise t.error("points", "must be a list of [pwm_us, thrust_kgf] pairs of numbers")
    arr = np.array(points, dtype=np.float64)
    t.reject_unknown()
    thrust = arr[:, 1] * GRAVITY  # the published tables give kgf
    return ThrustCurve.from_points(name, arr[:, 0], thrust, neutral_pwm_us=neutral, min_pwm_us=lo, max_pwm_us=hi, source=source)
