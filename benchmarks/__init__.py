"""auvbridge benchmarks: ``make bench`` (``python -m benchmarks``) prints one table.

Timing goals live here, never in unit tests. Every figure is a median (and p99) measured
in one run on this machine, with its ratio to the goal the issues set; the machines are
noisy, so read ratios, not single digits.
"""
