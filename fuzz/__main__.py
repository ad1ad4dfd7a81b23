"""``python -m fuzz [--inputs N] [--seed S] [--budget-s T] [--only NAME]``: the long fuzz job.

Feeds every target N seeded inputs (default 10^5), each target within a time budget, and
prints one row per target: inputs, accepted, rejected and counted, pending (DroneCAN
multi-frame transfers in progress), uncounted drops, crashes (exceptions that escaped; must
be 0) and the slowest input (CPU time, the garbage collector paused: :func:`fuzz.targets.timed_feed`). The first crashes of each target are printed with their input
(repr), so they can be replayed. Exit status 1 if any target crashed or dropped uncounted.
"""

from __future__ import annotations

import argparse
import random
import sys
import time
import traceback

from fuzz.targets import all_targets, timed_feed

SHOWN_CRASHES = 3


def run_target(target, n: int, seed: int, budget_s: float) -> dict:
    rng = random.Random(f"{seed}:{target.name}")
    state = target.setup()
    row = {"target": target.name, "inputs": 0, "accepted": 0, "rejected": 0, "pending": 0, "uncounted": 0, "crashes": 0, "max_ms": 0.0}
    shown = 0
    end = time.monotonic() + budget_s
    for i in range(n):
        if i % 1000 == 0 and time.monotonic() > end:
            break
        given = target.generate(rng, state)
        t0 = time.thread_time()
        try:
            outcome, elapsed = timed_feed(target, state, given)
        except Exception as exc:  # noqa: BLE001 - the property under test is that nothing escapes: report, go on
            elapsed = time.thread_time() - t0
            row["crashes"] += 1
            if shown < SHOWN_CRASHES:
                shown += 1
                print(f"CRASH {target.name} #{i}: {type(exc).__name__}: {exc}\n  input: {given!r}"[:2000], file=sys.stderr)
                traceback.print_exc(limit=-3, file=sys.stderr)
            outcome = None
        row["max_ms"] = max(row["max_ms"], elapsed * 1e3)
        row["inputs"] += 1
        if outcome is not None:
            row[outcome] += 1
    silent = getattr(state, "silent", None)
    if silent:
        row["silent"] = dict(sorted(silent.items(), key=lambda kv: -kv[1]))
    return row


def table(rows: list[dict]) -> str:
    cols = ("target", "inputs", "accepted", "rejected", "pending", "uncounted", "crashes", "max_ms")
    head = ("target", "inputs", "accepted", "rejected+counted", "pending", "uncounted", "crashes", "max ms/input")
    cells = [head] + [tuple(f"{r[c]:.2f}" if c == "max_ms" else str(r[c]) for c in cols) for r in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(cols))]
    lines = ["  ".join(v.ljust(w) if i == 0 else v.rjust(w) for i, (v, w) in enumerate(zip(row, widths))) for row in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fuzz", description=__doc__.splitlines()[0])
    ap.add_argument("--inputs", type=int, default=100_000, help="inputs per target (default 100000)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--budget-s", type=float, default=300.0, help="time budget per target, s (default 300)")
    ap.add_argument("--only", default=None, help="run the targets whose name contains this")
    args = ap.parse_args(argv)
    rows = []
    for target in all_targets():
        if args.only and args.only not in target.name:
            continue
        t0 = time.monotonic()
        rows.append(run_target(target, args.inputs, args.seed, args.budget_s))
        print(f"  done: {target.name} in {time.monotonic() - t0:.1f} s", file=sys.stderr)
    print(f"fuzz: seed {args.seed}, up to {args.inputs} inputs per target")
    print(table(rows))
    for r in rows:
        if r.get("silent"):
            print(f"{r['target']}: no reply and no counter for {r['silent']}")
    bad = [r["target"] for r in rows if r["crashes"] or (r["uncounted"] and "silent" not in r)]
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
