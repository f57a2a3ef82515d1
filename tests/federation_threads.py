"""Running an in-memory federation in one test process: each federate's body in a thread, the coordinator in
the test's own thread (its ``run`` returns when the run ends)."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any


def coordinate_threads(coord: Any, bodies: list[Callable[[], None]], join_s: float = 30.0) -> Any:
    """Start ``bodies`` in threads, run ``coord`` and return its outcome once every thread ended (a thread
    still alive after ``join_s`` is a hang: the test fails)."""
    threads = [threading.Thread(target=b) for b in bodies]
    for t in threads:
        t.start()
    outcome = coord.run()
    for t in threads:
        t.join(timeout=join_s)
        assert not t.is_alive(), f"a federate thread did not end within {join_s} s"
    return outcome
