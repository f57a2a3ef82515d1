"""Reading what real processes of a run left: a log's content by topic, a line a process prints, the run's
processes by role (from /proc), whether a process group is gone."""

from __future__ import annotations

import json
import os
import subprocess
import threading
from pathlib import Path

from federates.recording.mcaplog import iter_messages


def content(path: Path) -> dict[str, list[tuple[int, str]]]:
    out: dict[str, list[tuple[int, str]]] = {}
    for m in iter_messages(path):
        out.setdefault(m.topic, []).append((m.log_time_ns, json.dumps(m.data, sort_keys=True)))
    return out


def wait_for_line(proc: subprocess.Popen[str], needle: str, timeout: float) -> str:
    """Read the process's stdout until a line contains ``needle`` (bounded by ``timeout``)."""
    found = threading.Event()
    lines: list[str] = []

    def reader() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            if needle in line:
                found.set()
                return

    threading.Thread(target=reader, daemon=True).start()
    if not found.wait(timeout):
        raise AssertionError(f"no {needle!r} within {timeout} s; output: {''.join(lines)!r}")
    return lines[-1]


def group_gone(pgid: int) -> bool:
    """True once no process of group ``pgid`` is left."""
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return True
    return False


def pids_of(out: Path) -> dict[str, int]:
    """The processes of the run writing into ``out`` by role: ``coordinator`` and federate names (from /proc's
    command lines)."""
    found: dict[str, int] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            argv = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        args = [a.decode(errors="replace") for a in argv]
        if not any(str(out) in a for a in args):
            continue
        if "coordinator" in args:
            found["coordinator"] = int(entry.name)
        elif "federate" in args:
            found[args[args.index("federate") + 1]] = int(entry.name)
    return found
