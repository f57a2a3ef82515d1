"""What ``cosim run --live`` costs the run: the same scenario without recorder, with it, and with it plus the live
view and a Foxglove WebSocket client subscribed to every channel; alternating, paired, medians.

    python bench/live_overhead.py [--repeats 5] [--scenario scenarios/black_start.yaml] [--set path=value ...]
        [--out FILE]

Each repeat runs the three back to back in a shuffled (seeded) order, so drifting machine load hits all alike.
Reported: median execution wall time (coordinator's start signal to the end of the run) of each, the overhead
of the recorder over no recorder and of the live view over the recorder alone (ratio of medians, and median of
per-repeat ratios), and how many messages the client received. The client is a separate process (as
Foxglove would be), reading with the ``websockets`` package.

Also the CPU time each adds, which a loaded machine distorts far less than wall time: the recorder's is the
run's processes' CPU (user + system of the coordinator, federates and recorder) with it minus without; the
live view's is the run's processes' CPU with it minus the recorder alone, plus the view's own thread (its
``cpu_s`` in summary.json) and the client process. Medians of the per-repeat differences.
"""

from __future__ import annotations

import argparse
import copy
import os
import platform
import random
import resource
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CLIENT = textwrap.dedent('''
    import asyncio, json, sys, time
    import websockets

    async def main(url):
        n = 0
        deadline = time.monotonic() + 60
        while True:
            try:
                ws = await websockets.connect(url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"],
                                              max_size=None)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                await asyncio.sleep(0.05)
        try:
            async for frame in ws:
                if isinstance(frame, str):
                    op = json.loads(frame)
                    if op["op"] == "advertise":
                        subs = [{"id": c["id"], "channelId": c["id"]} for c in op["channels"]]
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                else:
                    n += 1
        except websockets.ConnectionClosed:
            pass
        import resource
        r = resource.getrusage(resource.RUSAGE_SELF)
        print(n, r.ru_utime + r.ru_stime)

    asyncio.run(main(sys.argv[1]))
''')


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_once(doc: dict[str, Any], mode: str, out: Path, port: int) -> tuple[float, int, float, float, float]:
    """Execution wall (s), messages to the client, CPU of the run's processes (s), CPU of the view's thread (s),
    CPU of the client (s)."""
    from federates.scenario import parse_scenario
    from federates.study.session import run_prepared

    d = copy.deepcopy(doc)
    d["record"] = mode != "none"
    client = None

    def announce(line: str) -> None:
        nonlocal client
        client = subprocess.Popen([sys.executable, "-c", CLIENT, line.split()[1]], stdout=subprocess.PIPE, text=True)

    cpu0 = _children_cpu_s()
    res, summary = run_prepared(parse_scenario(copy.deepcopy(d)), d, out, progress=False,
                                live=port if mode == "live" else None, announce=announce)
    if not res.ok:
        raise SystemExit(f"{mode} run failed: {res.reason}")
    received, thread_cpu, client_cpu = 0, 0.0, 0.0
    if client is not None:
        stdout, _ = client.communicate(timeout=60)
        n, cpu = stdout.split()
        received, thread_cpu, client_cpu = int(n), summary["live"]["cpu_s"], float(cpu)
    return res.exec_wall_s, received, _children_cpu_s() - cpu0 - client_cpu, thread_cpu, client_cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--scenario", type=Path, default=ROOT / "scenarios" / "black_start.yaml")
    ap.add_argument("--set", action="append", default=[], help="scenario override, as cosim run --set")
    ap.add_argument("--port", type=int, default=8797)
    ap.add_argument("--out", type=Path, default=None, help="append the markdown table to this file")
    args = ap.parse_args()
    from federates.scenario import apply_overrides, read_document

    doc = apply_overrides(read_document(args.scenario), args.set)
    rng = random.Random(0)
    walls: dict[str, list[float]] = {"none": [], "record": [], "live": []}
    cpus: dict[str, list[float]] = {"none": [], "record": [], "live": []}
    view_cpus: list[float] = []
    thread_cpus: list[float] = []
    client_cpus: list[float] = []
    received: list[int] = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.repeats):
            modes = list(walls)
            rng.shuffle(modes)
            for mode in modes:
                wall, got, cpu, thread_cpu, client_cpu = run_once(doc, mode, Path(tmp) / f"{mode}{k}", args.port)
                view_cpu = thread_cpu + client_cpu
                walls[mode].append(wall)
                cpus[mode].append(cpu)
                if mode == "live":
                    received.append(got)
                    view_cpus.append(view_cpu)
                    thread_cpus.append(thread_cpu)
                    client_cpus.append(client_cpu)
                print(f"repeat {k + 1} {mode}: {wall:.3f} s, run CPU {cpu:.2f} s"
                      + (f", view thread CPU {thread_cpu:.2f} s, client CPU {client_cpu:.2f} s ({got} messages to "
                         "the client)" if got else ""),
                      flush=True)
    med = {m: statistics.median(v) for m, v in walls.items()}
    rec_pct = 100 * (med["record"] / med["none"] - 1)
    live_pct = 100 * (med["live"] / med["record"] - 1)
    pair_rec = 100 * (statistics.median(r / n for r, n in zip(walls["record"], walls["none"], strict=True)) - 1)
    pair_live = 100 * (statistics.median(v / r for v, r in zip(walls["live"], walls["record"], strict=True)) - 1)
    rec_cpu = statistics.median(r - n for r, n in zip(cpus["record"], cpus["none"], strict=True))
    live_run_cpu = statistics.median(v - r for v, r in zip(cpus["live"], cpus["record"], strict=True))
    live_cpu = statistics.median(v - r + c for v, r, c in zip(cpus["live"], cpus["record"], view_cpus, strict=True))
    load = os.getloadavg()
    shown = args.scenario.relative_to(ROOT) if args.scenario.is_relative_to(ROOT) else args.scenario
    lines = [
        f"### Live view, {args.scenario.name}, {args.repeats} repeats, {time.strftime('%Y-%m-%d')} "
        f"({platform.machine()}, {os.cpu_count()} CPUs)",
        "",
        f"`python bench/live_overhead.py --repeats {args.repeats} --scenario {shown}"
        + "".join(f" --set {o}" for o in args.set) + "`",
        "",
        "| run | median execution wall (s) | overhead, ratio of medians | overhead, median of pairs |",
        "|---|---|---|---|",
        f"| no recorder | {med['none']:.3f} | | |",
        f"| recorder | {med['record']:.3f} | {rec_pct:+.1f} % vs no recorder | {pair_rec:+.1f} % |",
        f"| recorder + `--live` + a client on every channel | {med['live']:.3f} | {live_pct:+.1f} % vs recorder "
        f"| {pair_live:+.1f} % |",
        "",
        f"Messages the client received per run: median {statistics.median(received):.0f}.",
        "",
        "| CPU time added (median of per-repeat differences) | s |",
        "|---|---|",
        f"| recorder: run's processes with it − without | {rec_cpu:+.2f} |",
        f"| live view: run's processes with it − recorder alone | {live_run_cpu:+.2f} |",
        f"| live view: its thread (`live.cpu_s`) | {statistics.median(thread_cpus):.2f} |",
        f"| live view: the client process | {statistics.median(client_cpus):.2f} |",
        f"| live view, total | {live_cpu:+.2f} |",
        "",
        f"Run's processes' CPU, median: no recorder {statistics.median(cpus['none']):.2f} s, recorder "
        f"{statistics.median(cpus['record']):.2f} s, live {statistics.median(cpus['live']):.2f} s. "
        f"Load average at the end: {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} (1 / 5 / 15 min).",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    if args.out is not None:
        with args.out.open("a", encoding="utf-8") as fh:
            fh.write("\n" + text)


if __name__ == "__main__":
    main()
