"""The statistics of a campaign's results: what diverged, how well each law tracked, how often
one law beat another in paired runs, with Wilson score intervals; and the stability boundary
of a gain sweep against model error.

Everything here is a pure function of result rows as :func:`sitl.campaign.read_results`
returns them (one dict per run, numbers as floats), so ``summary.json`` can be recomputed
from ``results.csv`` alone and checked against it.

**Diverged.** A run diverged when either

- it stopped because its state left the envelope: the plant's state or the law's wrench
  became non-finite, or the vehicle reached the pitch singularity (the run's ``error`` is a
  :class:`~sitl.plant.PlantError` or a :class:`~autopilot.errors.SingularityError`); or
- it flew to the end but a controlled axis's largest error after the transient
  (``{axis}_max_after_transient``) is above that axis's divergence bound, or its RMS error
  is not finite. (A run that ends before the transient does has no error after it; only
  the first rule applies to it.)

A run that failed for any other reason (a bug, a deliberate failure in a test) is *failed*:
it is neither a success nor a divergence and is left out of every share here (counted apart).

**Estimate lost.** A run flown on the navigation filter (its row has ``nav_max_error_m``,
:func:`sitl.campaign.navigation_columns`) lost its estimate when, after the transient, the
estimate the law flew on was further from the truth than a divergence bound: horizontally
more than the smaller of the x and y bounds, or in depth more than the z bound. A law holds
the vehicle where its estimate says it is, so such a run says more about the filter than the
law; the summary counts them apart (``estimate_lost``, and ``diverged_estimate_lost`` of
those that diverged).

**Wins.** In a pair of runs of the same sample (same seed, grid point, model error, current
and sensor noise; laws A and B), A beats B when A's RMS error is the lower in every position
axis (x, y and z). A run without an RMS (it diverged and stopped) counts as an infinite RMS:
a law that flies to the end beats one whose plant blew up; two that both stopped tie.
"""

from __future__ import annotations

import math
from statistics import NormalDist
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

#: outcomes of a run
OK, DIVERGED, FAILED = "ok", "diverged", "failed"

#: the exceptions (by the name a result row records) that mean the run's state left the envelope
DIVERGENCE_ERRORS = ("PlantError", "SingularityError")

POSITION_AXES = ("x", "y", "z")


def wilson_interval(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval (Wilson 1927; Newcombe 1998, method 3, no continuity
    correction) for a binomial proportion ``successes / trials`` at ``confidence``.

    With z the two-sided normal quantile and p = successes / trials::

        centre = (p + z²/2n) / (1 + z²/n),  half = z / (1 + z²/n) · sqrt(p(1 - p)/n + z²/4n²)

    Unlike the Wald interval it stays inside [0, 1] and is not empty at 0 or n successes.
    ``trials`` 0 gives (0, 1): nothing is known.
    """
    if not (0.0 < confidence < 1.0):
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    if trials < 0 or successes < 0 or successes > trials:
        raise ValueError(f"need 0 <= successes <= trials, got {successes} of {trials}")
    if trials == 0:
        return 0.0, 1.0
    z = NormalDist().inv_cdf(0.5 + confidence / 2.0)
    n = float(trials)
    p = successes / n
    z2 = z * z
    denominator = 1.0 + z2 / n
    centre = (p + z2 / (2.0 * n)) / denominator
    half = z / denominator * math.sqrt(p * (1.0 - p) / n + z2 / (4.0 * n * n))
    # at 0 or n successes the bound is exactly 0 or 1; round-off must not move it
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == trials else min(1.0, centre + half)
    return low, high


# ------------------------------------------------------------------------------------------
# one run


def _value(row: Mapping[str, Any], key: str) -> float:
    """A metric of a row as a float; NaN when absent or not a number."""
    v = row.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return math.nan
    return float(v)


def outcome(row: Mapping[str, Any], axes: Sequence[str], divergence_bound: Mapping[str, float]) -> str:
    """``OK``, ``DIVERGED`` or ``FAILED`` for one result row (see the module docstring).
    ``divergence_bound`` maps a controlled axis to its bound (m, or rad for angles, the
    units of the row's metrics); axes without one are not checked."""
    if row.get("status") != "ok":
        error = str(row.get("error") or "")
        return DIVERGED if error.split(":", 1)[0].strip() in DIVERGENCE_ERRORS else FAILED
    for axis in axes:
        if axis not in divergence_bound or row.get(f"{axis}_rms") in (None, ""):
            continue  # not an axis this run controls
        rms, worst = _value(row, f"{axis}_rms"), _value(row, f"{axis}_max_after_transient")
        if not math.isfinite(rms) or worst > divergence_bound[axis] or math.isinf(worst):
            return DIVERGED
        # a NaN largest error after the transient with a finite RMS: the run ended before the
        # transient did (a short test campaign), so only a blow-up can tell
    return OK


def estimate_lost(row: Mapping[str, Any], divergence_bound: Mapping[str, float]) -> bool | None:
    """Whether a run's navigation estimate was lost (see the module docstring); None for a
    run without the filter's columns (truth-fed) or without the position bounds."""
    horizontal, depth = _value(row, "nav_max_error_m"), _value(row, "nav_max_depth_error_m")
    if not (math.isfinite(horizontal) or math.isfinite(depth)) or not all(a in divergence_bound for a in POSITION_AXES):
        return None
    return horizontal > min(divergence_bound["x"], divergence_bound["y"]) or depth > divergence_bound["z"]


def beats(a: Mapping[str, Any], b: Mapping[str, Any], axes: Sequence[str] = POSITION_AXES) -> bool:
    """Whether run ``a`` has the lower RMS error than run ``b`` in every one of ``axes``
    (a missing or non-finite RMS is infinite)."""
    for axis in axes:
        ra, rb = _value(a, f"{axis}_rms"), _value(b, f"{axis}_rms")
        ra = ra if math.isfinite(ra) else math.inf
        rb = rb if math.isfinite(rb) else math.inf
        if not ra < rb:
            return False
    return True


# ------------------------------------------------------------------------------------------
# a set of runs


def pair_key(row: Mapping[str, Any]) -> tuple:
    """What makes runs of different laws a pair: the condition, the grid point and the sample."""
    return (row.get("condition", ""), row.get("grid"), row.get("sample"))


def law_summary(
    rows: Iterable[Mapping[str, Any]],
    axes: Sequence[str],
    divergence_bound: Mapping[str, float],
    rms_bound: Mapping[str, float] | None = None,
) -> dict[str, Any]:
    """One law's runs summarised: ``runs`` (those with a result: ok or diverged), ``diverged``
    (a count), ``diverged_share`` with its Wilson interval, ``failed``; per axis the share
    ``within_bound`` (of ``runs``: the run did not diverge and its largest error after the
    transient is within ``rms_bound[axis]``; omitted without a bound), and ``median_rms``,
    ``p5_rms``, ``p95_rms`` over the runs that flew to the end (None if none did). Runs on
    the navigation filter add ``estimate_lost`` and ``diverged_estimate_lost`` (counts)."""
    rows = list(rows)
    outcomes = [outcome(r, axes, divergence_bound) for r in rows]
    flown = [r for r, o in zip(rows, outcomes) if o != FAILED]
    n = len(flown)
    diverged = sum(o == DIVERGED for o in outcomes)
    low, high = wilson_interval(diverged, n)
    finished = [r for r in flown if r.get("status") == "ok"]
    out: dict[str, Any] = {
        "runs": n,
        "diverged": diverged,
        "diverged_share": diverged / n if n else None,
        "diverged_ci": [low, high],
        "failed": len(rows) - n,
        "within_bound": {},
        "median_rms": {},
        "p5_rms": {},
        "p95_rms": {},
    }
    lost = [estimate_lost(r, divergence_bound) for r in flown]
    if any(v is not None for v in lost):
        out["estimate_lost"] = sum(v is True for v in lost)
        out["diverged_estimate_lost"] = sum(v is True and o == DIVERGED for v, o in zip(lost, (o for o in outcomes if o != FAILED)))
    for axis in axes:
        values = np.array([v for r in finished if math.isfinite(v := _value(r, f"{axis}_rms"))])
        for key, q in (("median_rms", 50.0), ("p5_rms", 5.0), ("p95_rms", 95.0)):
            out[key][axis] = float(np.percentile(values, q)) if values.size else None
        if rms_bound is not None and axis in rms_bound:
            within = sum(
                1
                for r, o in zip(rows, outcomes)
                if o == OK and _value(r, f"{axis}_max_after_transient") <= rms_bound[axis]
            )
            out["within_bound"][axis] = within / n if n else None
    return out


def pair_summary(rows: Iterable[Mapping[str, Any]], laws: Sequence[str], axes: Sequence[str], divergence_bound: Mapping[str, float]) -> dict[str, dict[str, Any]]:
    """For every ordered pair of ``laws`` ``"A>B"``: ``wins`` (paired runs in which A beats B
    in every position axis among ``axes``), ``runs`` (pairs where both have a result) and the
    95 % Wilson interval ``ci_low``, ``ci_high`` of the share."""
    position = [a for a in POSITION_AXES if a in axes]
    by_law: dict[str, dict[tuple, Mapping[str, Any]]] = {law: {} for law in laws}
    for r in rows:
        if r.get("law") in by_law and outcome(r, axes, divergence_bound) != FAILED:
            by_law[r["law"]][pair_key(r)] = r
    out = {}
    for a in laws:
        for b in laws:
            if a == b:
                continue
            keys = sorted(set(by_law[a]) & set(by_law[b]), key=repr)
            wins = sum(beats(by_law[a][k], by_law[b][k], position) for k in keys)
            low, high = wilson_interval(wins, len(keys))
            out[f"{a}>{b}"] = {"wins": wins, "runs": len(keys), "ci_low": low, "ci_high": high}
    return out


def summary(
    rows: Iterable[Mapping[str, Any]],
    laws: Sequence[str],
    axes: Sequence[str],
    divergence_bound: Mapping[str, float],
    rms_bound: Mapping[str, float] | None = None,
) -> dict[str, Any]:
    """``{"laws": {LAW: law_summary}, "pairs": {"A>B": pair}}`` for ``rows``."""
    rows = list(rows)
    return {
        "laws": {law: law_summary([r for r in rows if r.get("law") == law], axes, divergence_bound, rms_bound) for law in laws},
        "pairs": pair_summary(rows, laws, axes, divergence_bound),
    }


# ------------------------------------------------------------------------------------------
# stability boundary


def diverged_share_grid(
    rows: Iterable[Mapping[str, Any]],
    law: str,
    cell: Callable[[Mapping[str, Any]], tuple[int, int] | None],
    shape: tuple[int, int],
    axes: Sequence[str],
    divergence_bound: Mapping[str, float],
) -> tuple[np.ndarray, np.ndarray]:
    """(share diverged, runs) of ``law``'s runs per cell of a (gain, model error) grid, each
    ``shape``; ``cell(row)`` gives a row's (gain index, error index) or None. The share is NaN
    where no run has a result."""
    counts = np.zeros(shape)
    diverged = np.zeros(shape)
    for r in rows:
        if r.get("law") != law or (where := cell(r)) is None:
            continue
        o = outcome(r, axes, divergence_bound)
        if o == FAILED:
            continue
        counts[where] += 1
        diverged[where] += o == DIVERGED
    share = np.full(shape, np.nan)
    np.divide(diverged, counts, out=share, where=counts > 0)
    return share, counts


def boundary(errors: Sequence[float], share: Sequence[float], nominal: float = 1.0, level: float = 0.5) -> float | None:
    """Where the diverged share crosses ``level`` along the model-error axis, walking away
    from ``nominal`` (the exact model) towards the smaller values (less of the coefficient
    than the model assumes, the side a damping shortfall lies on), by linear interpolation
    between the two grid values either side. ``errors`` ascending, ``share`` of the same
    length (NaN: no runs, skipped). None when the share never reaches ``level`` on that side;
    the grid value nearest ``nominal`` on that side when the share is already at ``level``
    there (the law diverges with the model right)."""
    pts = [(float(e), float(s)) for e, s in zip(errors, share) if math.isfinite(s)]
    below = sorted((p for p in pts if p[0] <= nominal), reverse=True)
    if not below:
        return None
    previous = below[0]
    if previous[1] >= level:
        return previous[0]
    for e, s in below[1:]:
        if s >= level:
            (e0, s0) = previous
            return e0 + (level - s0) * (e - e0) / (s - s0)
        previous = (e, s)
    return None
