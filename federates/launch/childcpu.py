"""The CPU seconds of a child process, for federates that do not report their own (``kind: exec``).

A built-in federate reports the CPU it used while executing in its "done" message; a program launched as
``kind: exec`` speaks the wire protocol and may leave that out. The launcher measures it instead: the kernel
adds a child's CPU time (user + system, its own reaped children's included) to the parent's
``RUSAGE_CHILDREN`` when the parent reaps it, so the growth of that total across the one call that reaped it
is its CPU. `ChildCpu.reaping` brackets each reaping call (``poll``, ``wait``) of the launcher, which reaps
from one thread; a call that reaped two children at once is not split between them. The figure covers the
process's whole life: for an exec federate, the ``cosim federate`` start-up before the program replaced it
(a Python interpreter starting, ~0.1-0.3 s) as well as the program.
"""

from __future__ import annotations

import contextlib
import subprocess
from collections.abc import Iterator, Mapping
from typing import Any

__all__ = ["ChildCpu", "children_cpu_s"]


def children_cpu_s() -> float | None:
    """User + system CPU seconds of this process's reaped children so far; None where the OS does not say."""
    try:
        import resource
    except ImportError:  # (not on Windows)
        return None
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return float(ru.ru_utime + ru.ru_stime)


class ChildCpu:
    """CPU seconds of the watched children, each measured when the launcher reaps it."""

    def __init__(self, names: set[str]) -> None:
        self.names = names  # the children to measure
        self.cpu_s: dict[str, float] = {}

    @contextlib.contextmanager
    def reaping(self, procs: Mapping[str, subprocess.Popen[Any]]) -> Iterator[None]:
        """Around a call that may reap children of ``procs``: the CPU of the one watched child it reaped."""
        alive = [n for n, p in procs.items() if p.returncode is None]
        before = children_cpu_s() if any(n in self.names for n in alive) else None
        try:
            yield
        finally:
            if before is not None:
                reaped = [n for n in alive if procs[n].returncode is not None]
                after = children_cpu_s()
                if len(reaped) == 1 and reaped[0] in self.names and after is not None:
                    self.cpu_s[reaped[0]] = round(max(0.0, after - before), 3)

    def report(self, reported: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
        """``reported`` (the federates' own figures, by name) with a ``process`` figure added for each
        measured child that reported none."""
        out = dict(reported)
        for name, cpu in self.cpu_s.items():
            if "process" not in out.get(name, {}):
                out[name] = {**out.get(name, {}), "process": cpu}
        return out
