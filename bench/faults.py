"""Time to abort: a fault injected into ``cosim run`` of the two-area toy, and how long until the launch has
exited and every process of the run is gone.

Cases: SIGTERM / SIGINT to ``cosim run``; a federate (area2) SIGKILLed as soon as its process exists (while it
imports and joins); the coordinator SIGSTOPped or SIGKILLed while the run executes; a federate (area2)
SIGKILLed while the run executes (the coordinator's liveliness watch against the launcher's exit watch), or
SIGSTOPped (``fed-stop``: the transport lease against the launcher's look at its process state);
``helics-kill``: the HELICS federate on the other side of a ``kind: helics`` bridge (examples/helics, with
tests/helics_peer.py as the HELICS side) SIGKILLs itself at t = 0.3 s, timed from its death (needs helics).

    python bench/faults.py [--repeats 5] [--case NAME ...] [--federates N] [--json]

``--federates N`` injects the same faults into the lockstep benchmark's federation (1 hub + N-1 agents, 10 ms,
recorded; from 32 participants through the launch's zenoh router) instead of the two-area toy, with the agent
``agent1`` as the federate killed, and adds the case ``launch-kill`` (SIGKILL of ``cosim run`` itself: its
children must end by themselves, the router included). ``all_gone_s`` is the time until no process of the
launch's process group is left (the router is one of them); ``named_s`` the time until the failure was found
(summary.json's ``end_wall_ns``: the coordinator's abort, or the launcher's own finding).

A benchmark, not a test: it asserts nothing (tests/integration/test_faults.py checks the behaviour). Results:
bench/RESULTS_faults.md; the fault table in docs/distributed.md ("Hardening") quotes them.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

# the process helpers the fault tests use (tests/process_helpers.py), from this checkout
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.process_helpers import group_gone, pids_of

DOC = {
    "name": "faults",
    "stop_time": "600s",
    "timeout": "30s",
    "federates": {
        "area1": {"kind": "toy.area", "period": "10ms",
                  "params": {"neighbour": "area2", "load_step_pu": 0.1, "ki_agc": 0.3}},
        "area2": {"kind": "toy.area", "period": "10ms", "params": {"neighbour": "area1", "ki_agc": 0.3}},
    },
}
CASES = ["sigterm", "sigint", "join-kill", "coord-stop", "coord-kill", "fed-kill", "fed-stop", "helics-kill"]
LARGE_CASES = ["sigterm", "sigint", "fed-kill", "fed-stop", "launch-kill"]
ROOT = Path(__file__).resolve().parents[1]


def large_doc(n: int) -> dict[str, Any]:
    """The lockstep benchmark's federation of ``n`` (bench/lockstep.py), at 10 ms for 600 s, recorded."""
    agents = [f"agent{i}" for i in range(1, n)]
    return {
        "name": "faults-large",
        "stop_time": "600s",
        "federates": {
            "hub": {"kind": "bench.hub", "period": "10ms", "params": {"agents": agents}},
            **{a: {"kind": "bench.agent", "period": "10ms"} for a in agents},
        },
    }


def wait_until(cond: Any, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)  # (polling a condition)
    return True


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def helics_kill(folder: Path) -> dict[str, Any]:
    """The HELICS peer of examples/helics/helics_bridge.yaml dies at t = 0.3 s: from its death to the run gone."""
    out = folder / "out"
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "federates.cli", "run",
                             str(ROOT / "examples" / "helics" / "helics_bridge.yaml"), "--out", str(out), "-q",
                             "--set", f"federates.bridge.params.broker_address=127.0.0.1:{port}"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    peer = subprocess.Popen([sys.executable, str(ROOT / "tests" / "helics_peer.py"), "--broker", f"127.0.0.1:{port}",
                             "--out", str(folder / "peer.json"), "--die-at", "0.3"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        peer.wait(timeout=120)
        t0, wall0 = time.monotonic(), time.time()
        _, err = proc.communicate(timeout=120)
        exited = time.monotonic() - t0
        wait_until(lambda: group_gone(proc.pid), 30)
        gone = time.monotonic() - t0
        first = (err.strip().splitlines() or [""])[0]
        return {"case": "helics-kill", "log_closed_s": _closed(out / "run.mcap", wall0), "exit_s": round(exited, 2),
                "all_gone_s": round(gone, 2), "code": proc.returncode, "message": first[:160]}
    finally:
        for p in (peer, proc):
            if p.poll() is None:
                p.kill()
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)


def _closed(log: Path, wall0: float) -> float | None:
    """Seconds from the fault to the log's last write (the recorder finalised it: the run has aborted; what
    follows is the launch's figure and summary)."""
    return round(log.stat().st_mtime - wall0, 2) if log.exists() else None


def one(case: str, folder: Path, n: int = 0) -> dict[str, Any]:
    if case == "helics-kill":
        return helics_kill(folder)
    scenario = folder / "s.json"
    scenario.write_text(json.dumps(large_doc(n) if n else DOC))
    victim = "agent1" if n else "area2"
    out = folder / "out"
    log = out / "run.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "federates.cli", "run", str(scenario), "--out", str(out), "-q"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        if case == "join-kill":
            wait_until(lambda: victim in pids_of(out), 60)
            target = pids_of(out)[victim]
            sig = signal.SIGKILL
        else:
            wait_until(lambda: log.exists() and log.stat().st_size > 0, 600 if n else 120)
            wait_until(lambda: len(pids_of(out)) == (n + 2 if n else 4), 30)
            pids = pids_of(out)
            target, sig = {
                "sigterm": (proc.pid, signal.SIGTERM), "sigint": (proc.pid, signal.SIGINT),
                "coord-stop": (pids["coordinator"], signal.SIGSTOP),
                "coord-kill": (pids["coordinator"], signal.SIGKILL),
                "fed-kill": (pids[victim], signal.SIGKILL),
                "fed-stop": (pids[victim], signal.SIGSTOP),
                "launch-kill": (proc.pid, signal.SIGKILL),
            }[case]
        t0, wall0 = time.monotonic(), time.time()
        os.kill(target, sig)
        _, err = proc.communicate(timeout=120)
        exited = time.monotonic() - t0
        wait_until(lambda: group_gone(proc.pid), 60)
        gone = time.monotonic() - t0
        lines = err.strip().splitlines()
        first = next((ln for ln in lines if ln.startswith("error:")), lines[0] if lines else "")  # (not a warning)
        summary = {}
        with contextlib.suppress(OSError, ValueError):
            summary = json.loads((out / "summary.json").read_text())
        named = (summary["end_wall_ns"] / 1e9 - wall0) if summary.get("end_wall_ns") else None
        return {"case": case, "named_s": named and round(named, 2), "log_closed_s": _closed(log, wall0),
                "exit_s": round(exited, 2), "all_gone_s": round(gone, 2), "code": proc.returncode,
                "summary_ok": summary.get("ok"), "summary_interrupted": summary.get("interrupted"),
                "message": first[:160]}
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--case", action="append", choices=sorted(set(CASES + LARGE_CASES)))
    ap.add_argument("--federates", type=int, default=0, help="the lockstep federation of N instead of the toy")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    rows = []
    for case in a.case or (LARGE_CASES if a.federates else CASES):
        runs = []
        for _ in range(a.repeats):
            with tempfile.TemporaryDirectory(prefix="faults-") as tmp:
                runs.append(one(case, Path(tmp), a.federates))
        times = [r["all_gone_s"] for r in runs]
        exits = [r["exit_s"] for r in runs]
        closed = [r["log_closed_s"] for r in runs if r["log_closed_s"] is not None]
        named = [r["named_s"] for r in runs if r.get("named_s") is not None]
        row = {"case": case, "median_s": statistics.median(times), "max_s": max(times),
               "exit_median_s": statistics.median(exits), "exit_max_s": max(exits),
               "named_median_s": statistics.median(named) if named else None, "named_max_s": max(named, default=None),
               "log_closed_median_s": statistics.median(closed) if closed else None,
               "log_closed_max_s": max(closed) if closed else None,
               "codes": sorted({r["code"] for r in runs}), "message": runs[-1]["message"],
               "summaries": sorted({f"ok={r.get('summary_ok')} interrupted={r.get('summary_interrupted')}"
                                    for r in runs})}
        rows.append(row)
        if not a.json:
            if named:
                print(f"{case:11s} failure found after median {row['named_median_s']:5.2f} s, max "
                      f"{row['named_max_s']:5.2f} s (summary.json end_wall_ns)", flush=True)
            print(f"{case:11s} median {row['median_s']:5.2f} s  max {row['max_s']:5.2f} s  (cosim run exited: "
                  f"{row['exit_median_s']:5.2f} s, max {row['exit_max_s']:5.2f} s; log closed: median "
                  f"{row['log_closed_median_s']} s, max {row['log_closed_max_s']} s)  exit {row['codes']}  "
                  f"summary {row['summaries']}  {row['message']}", flush=True)
    if a.json:
        print(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
