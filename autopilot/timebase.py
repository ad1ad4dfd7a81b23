"""The loop's time base: whole microseconds.

MAVLink stamps its messages in µs (``time_usec``), so a time that crosses a link arrives
rounded to the µs. The plant and the in-process loop round their times the same way
(:func:`wire_time`), so that a sample has the same time whether it came by function call
or over UDP, and a lockstep run over MAVLink repeats the in-process one.
"""

from __future__ import annotations


def wire_time(t_s: float) -> float:
    """``t_s`` rounded to whole microseconds (as ``usec / 1e6``, correctly rounded)."""
    return round(t_s * 1e6) / 1e6


def usec(t_s: float) -> int:
    return int(round(t_s * 1e6))
