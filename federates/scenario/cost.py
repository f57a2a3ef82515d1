"""What a run will cost before it starts: a warning for a scenario whose stop time makes it run for hours.

The estimate is a lower bound from the number of federate steps (``stop_time / period`` for every enabled
federate; an event-driven one counts as if it stepped every period, an upper bound on its steps): each step
sends at least one bus message, ~60 µs of CPU on the 2-vCPU development machine (bench/RESULTS.md, "one bus
message"), so at least `WALL_PER_STEP_S` of wall time on two cores, and writes at least its ``@time`` record,
`LOG_BYTES_PER_STEP` bytes compressed. A run past the thresholds is not refused (a user may mean it), but told
what it will take and how to stop it cleanly.
"""

from __future__ import annotations

from typing import Any

__all__ = ["LOG_BYTES_PER_STEP", "WALL_PER_STEP_S", "WARN_LOG_BYTES", "WARN_WALL_S", "cost_warning", "run_cost"]

WALL_PER_STEP_S = 30e-6
LOG_BYTES_PER_STEP = 16
WARN_WALL_S = 3600.0
WARN_LOG_BYTES = 1 << 30


def run_cost(scenario: Any) -> tuple[int, float, int]:
    """(federate steps, at least this many seconds of wall time, at least this many bytes of log)."""
    steps = sum(scenario.stop_time // f.period + 1 for f in scenario.active().values())
    return steps, steps * WALL_PER_STEP_S, steps * LOG_BYTES_PER_STEP if scenario.record else 0


def _duration(s: float) -> str:
    for unit, size in (("years", 365 * 86400.0), ("days", 86400.0), ("h", 3600.0), ("min", 60.0)):
        if s >= size:
            return f"{s / size:,.1f} {unit}"
    return f"{s:.0f} s"


def _size(n: float) -> str:
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if n >= size:
            return f"{n / size:,.1f} {unit}"
    return f"{n:.0f} bytes"


def cost_warning(scenario: Any) -> str | None:
    """One line for a run estimated past `WARN_WALL_S` of wall time or `WARN_LOG_BYTES` of log, else None."""
    steps, wall, log = run_cost(scenario)
    if wall < WARN_WALL_S and log < WARN_LOG_BYTES:
        return None
    what = f"at least ~{_duration(wall)} of wall time" + (f" and ~{_size(log)} of log" if log else "")
    return (f"warning: stop_time {scenario.stop_time / 1e9:g} s is {steps:.2g} federate steps: {what} "
            "(lower bounds); shorten stop_time, or stop the run cleanly with Ctrl-C or SIGTERM")
