"""Children of a launch that exit before the run ends, named without waiting for the join timeout.

The coordinator names a federate that dies once it has joined (its liveliness token vanishes). One that exits
before it declared anything (a ``kind: exec`` program that fails at start, a crash while importing) is
invisible on the bus: without this the run would wait out the join timeout. A thread per child waits for its
exit (``Popen.wait``, no polling); a non-zero exit that the coordinator has not answered with the end of the run
within `EARLY_EXIT_S` (longer than its own 2 s bound for a federate that joined, so it keeps naming those)
stops the coordinator, which aborts everyone, and the launch reports that child and its exit code.
"""

from __future__ import annotations

import contextlib
import signal
import subprocess
import threading
from collections.abc import Mapping
from typing import Any

__all__ = ["EARLY_EXIT_S", "EarlyExits"]

EARLY_EXIT_S = 3.0


class EarlyExits:
    """Watches ``procs`` (name → process) of a launch whose coordinator is ``coord``; `ended` is set by the
    launch when the coordinator reported the end or exited."""

    def __init__(self, procs: Mapping[str, subprocess.Popen[Any]], coord: subprocess.Popen[Any]) -> None:
        self.ended = threading.Event()
        self.first: tuple[str, int] | None = None  # the child that exited first before the end, its exit code
        self._coord = coord
        self._lock = threading.Lock()
        self._threads = [threading.Thread(target=self._watch, args=(n, p), daemon=True, name=f"watch-{n}")
                         for n, p in procs.items()]
        for th in self._threads:
            th.start()

    def _watch(self, name: str, proc: subprocess.Popen[Any]) -> None:
        code = proc.wait()
        if code == 0 or self.ended.is_set() or self.ended.wait(EARLY_EXIT_S):
            return
        with self._lock:
            if self.first is not None:
                return
            self.first = (name, code)
        with contextlib.suppress(ProcessLookupError):
            self._coord.send_signal(signal.SIGTERM)  # (it aborts the run for everyone that joined)

    def reason(self) -> str:
        assert self.first is not None
        name, code = self.first
        how = f"signal {-code}" if code < 0 else f"code {code}"
        return f"{name} exited with {how} before the run ended (before it joined, or the coordinator did not see it go)"
