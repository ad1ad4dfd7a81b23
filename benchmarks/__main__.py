"""``python -m benchmarks``: run every benchmark stage and print the table."""

from __future__ import annotations

import platform
import sys

from benchmarks.harness import table
from benchmarks.stages import STAGES


def main() -> int:
    print(f"auvbridge benchmarks on {platform.machine()} / Python {platform.python_version()}; medians and p99 of one run")
    rows = []
    for stage in STAGES:
        rows.extend(stage())
        print(f"  done: {stage.__name__}", file=sys.stderr)
    print(table(rows))
    print("ratio = median / goal (below 1 meets the goal).")
    return 0


if __name__ == "__main__":
    sys.exit(main())
