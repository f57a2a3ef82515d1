"""Where the start-up of a large federation goes: join timeline, CPU per process, zenoh links.

    python bench/probes/startup_timeline.py --federates 128 --steps 200 [--interval 1.0]

Runs the lockstep benchmark's federation (1 hub + N-1 agents) through ``federates.launch.runner.launch`` and
samples, every ``--interval`` seconds, from /proc (Linux only): how many federates the coordinator reported
joined, the CPU seconds used by all children, the number of sockets every child holds (zenoh links, plus
the listeners) and the number of threads. Prints one row per sample and the outcome; the stage boundaries
(all spawned, first/last join, go) are the coordinator's own reports as the launcher reads them.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

TICK = os.sysconf("SC_CLK_TCK")


def children(pid: int) -> list[int]:
    out: list[int] = []
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{tid}/children") as fh:
                out += [int(c) for c in fh.read().split()]
    except OSError:
        pass
    return out


def sample(pid: int) -> tuple[int, float, int, int]:
    """(processes, CPU s, sockets, threads) over every descendant of ``pid``."""
    procs = cpu = socks = threads = 0
    todo = children(pid)
    while todo:
        c = todo.pop()
        todo += children(c)
        try:
            with open(f"/proc/{c}/stat") as fh:
                fields = fh.read().rpartition(")")[2].split()
            cpu += (int(fields[11]) + int(fields[12])) / TICK
            threads += int(fields[17])
            fds = os.listdir(f"/proc/{c}/fd")
            socks += sum(1 for f in fds if os.readlink(f"/proc/{c}/fd/{f}").startswith("socket:"))
            procs += 1
        except OSError:
            continue
    return procs, cpu, socks, threads


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--federates", type=int, default=128)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--interval", type=float, default=1.0)
    a = ap.parse_args()
    from federates.launch import runner
    from federates.launch.runner import describe_failure, launch
    from federates.scenario import parse_scenario

    events: list[tuple[float, str]] = []
    t0 = time.monotonic()
    original = runner._Supervisor.next_line

    def next_line(self: runner._Supervisor, timeout: float) -> str | None:
        line = original(self, timeout)
        if line and '"joined"' in line:
            events.append((time.monotonic() - t0, "joined"))
        elif line and '"progress"' in line and not any(e == "go" for _, e in events):
            events.append((time.monotonic() - t0, "go"))
        return line

    runner._Supervisor.next_line = next_line  # type: ignore[method-assign]
    agents = [f"agent{i}" for i in range(1, a.federates)]
    doc = {
        "name": "bench",
        "stop_time": a.steps * 1_000_000,
        "record": False,
        "federates": {
            "hub": {"kind": "bench.hub", "period": "1ms", "params": {"agents": agents}},
            **{x: {"kind": "bench.agent", "period": "1ms"} for x in agents},
        },
    }
    sc = parse_scenario(doc)
    done = threading.Event()
    print(f"{'t_s':>6} {'procs':>5} {'joined':>6} {'cpu_s':>7} {'sockets':>7} {'threads':>7}", flush=True)

    def sampler() -> None:
        while not done.wait(a.interval):
            procs, cpu, socks, threads = sample(os.getpid())
            joined = sum(1 for _, e in events if e == "joined")
            print(f"{time.monotonic() - t0:6.1f} {procs:5d} {joined:6d} {cpu:7.1f} {socks:7d} {threads:7d}", flush=True)

    th = threading.Thread(target=sampler, daemon=True)
    th.start()
    with tempfile.TemporaryDirectory() as tmp:
        res = launch(sc, doc, Path(tmp))
    done.set()
    joins = [t for t, e in events if e == "joined"]
    go = [t for t, e in events if e == "go"]
    print(f"joined {len(joins)}/{a.federates}: first {joins[0] if joins else float('nan'):.1f} s, "
          f"last {joins[-1] if joins else float('nan'):.1f} s; go {go[0] if go else float('nan'):.1f} s; "
          f"total {time.monotonic() - t0:.1f} s")
    print("ok" if res.ok else f"failed: {describe_failure(res)[:600]}")
    if res.ok:
        print(f"{a.steps / res.exec_wall_s:.0f} steps/s")


if __name__ == "__main__":
    main()
