"""Lockstep benchmark: 1 hub + N-1 agents, one value each way per step, 1 ms period, separate processes.

    python bench/lockstep.py --federates 4 --steps 5000 [--json] [--vs-helics] [--record]

Prints steps/s of cosim (and, with --vs-helics, of HELICS 3 from PyPI with its zmq and tcp cores on the same
topology in the same invocation, and the ratio against the best HELICS core). With --json the last line of
output is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def run_cosim(n: int, steps: int, record: bool) -> dict[str, float]:
    from federates.launch.runner import describe_failure, launch
    from federates.scenario import parse_scenario

    agents = [f"agent{i}" for i in range(1, n)]
    doc = {
        "name": "bench",
        "stop_time": steps * 1_000_000,
        "record": record,
        "federates": {
            "hub": {"kind": "bench.hub", "period": "1ms", "params": {"agents": agents}},
            **{a: {"kind": "bench.agent", "period": "1ms"} for a in agents},
        },
    }
    sc = parse_scenario(doc)
    with tempfile.TemporaryDirectory() as tmp:
        res = launch(sc, doc, Path(tmp))
    if not res.ok:
        raise SystemExit(f"cosim run failed (N={n}): {describe_failure(res)}")
    return {"steps_per_s": steps / res.exec_wall_s, "wall_s": res.exec_wall_s}


HELICS_FED = r"""
import sys, time, helics as h
role, core, broker_port = sys.argv[1], sys.argv[5], sys.argv[6]
idx, n, steps = int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
fi = h.helicsCreateFederateInfo()
h.helicsFederateInfoSetCoreTypeFromString(fi, core)
h.helicsFederateInfoSetCoreInitString(fi, f"--federates=1 --broker_address=127.0.0.1:{broker_port}")
h.helicsFederateInfoSetTimeProperty(fi, h.helics_property_time_period, 0.001)
name = "hub" if role == "hub" else f"agent{idx}"
fed = h.helicsCreateValueFederate(name, fi)
if role == "hub":
    reg = h.helicsFederateRegisterGlobalPublication
    pubs = [reg(fed, f"hub/to/agent{i}", h.helics_data_type_double, "") for i in range(1, n)]
    subs = [h.helicsFederateRegisterSubscription(fed, f"agent{i}/reply", "") for i in range(1, n)]
else:
    pubs = [h.helicsFederateRegisterGlobalPublication(fed, f"agent{idx}/reply", h.helics_data_type_double, "")]
    subs = [h.helicsFederateRegisterSubscription(fed, f"hub/to/agent{idx}", "")]
h.helicsFederateEnterExecutingMode(fed)
t0 = time.perf_counter()
t = 0.0
for k in range(1, steps + 1):
    t = h.helicsFederateRequestTime(fed, k * 0.001)
    acc = sum(h.helicsInputGetDouble(s) for s in subs)
    for p in pubs:
        h.helicsPublicationPublishDouble(p, acc + 1.0)
wall = time.perf_counter() - t0
h.helicsFederateDisconnect(fed)
h.helicsFederateFree(fed)
if role == "hub":
    print(wall, flush=True)
h.helicsCloseLibrary()
"""


def run_helics(n: int, steps: int, core: str) -> dict[str, float]:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with tempfile.TemporaryDirectory() as tmp:
        script = Path(tmp) / "hfed.py"
        script.write_text(HELICS_FED)
        from federates.apps.helics_bridge import broker_command  # (helics's own binary, venv activated or not)

        cmd = broker_command()
        if cmd is None:
            raise FileNotFoundError('helics_broker: pip install "cosim[bench]"')
        broker = subprocess.Popen(
            [*cmd, f"--core_type={core}", f"-f{n}", f"--port={port}", "--local_interface=127.0.0.1"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        # each federate's stderr goes to a file, shown only when the run fails: HELICS's tcp core prints
        # "connection error Connection refused" while it retries the broker that is still starting
        errs = [open(Path(tmp) / f"fed{i}.err", "w+") for i in range(n)]  # noqa: SIM115 (closed below)
        procs = [
            subprocess.Popen(
                [sys.executable, str(script), "hub", "0", str(n), str(steps), core, str(port)],
                stdout=subprocess.PIPE,
                stderr=errs[0],
                text=True,
            )
        ]
        procs += [
            subprocess.Popen(
                [sys.executable, str(script), "agent", str(i), str(n), str(steps), core, str(port)],
                stdout=subprocess.DEVNULL,
                stderr=errs[i],
            )
            for i in range(1, n)
        ]
        try:
            out, _ = procs[0].communicate(timeout=max(60.0, steps / 100))
            for p in procs[1:]:
                p.wait(timeout=60)
            broker.wait(timeout=60)
            timed_out = False
        except subprocess.TimeoutExpired:  # a stuck peer is reported as a failed run, never a hang
            for p in [*procs, broker]:
                p.kill()
                p.wait()
            out, timed_out = "", True
        finally:
            tails = []
            for i, f in enumerate(errs):
                f.seek(0)
                lines = [ln for ln in f.read().splitlines() if "Connection refused" not in ln]
                f.close()
                if lines:
                    tails.append(f"{'hub' if i == 0 else f'agent{i}'}: {lines[-1]}")
        if timed_out or any(p.returncode != 0 for p in procs) or not out.strip():
            why = "; ".join([*(["did not finish"] if timed_out else []), *tails]) or "no error output"
            raise RuntimeError(f"HELICS {core} run failed (N={n}): {why}")
    wall = float(out.strip().splitlines()[-1])
    return {"steps_per_s": steps / wall, "wall_s": wall}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--federates", type=int, default=4)
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--vs-helics", action="store_true")
    ap.add_argument("--record", action="store_true", help="include the MCAP recorder")
    ap.add_argument("--repeat", type=int, default=1, help="alternate cosim/HELICS runs R times, report medians")
    a = ap.parse_args()
    if a.federates < 2 or a.steps < 1:
        ap.error("--federates must be >= 2 and --steps >= 1")
    result: dict[str, object] = {"federates": a.federates, "steps": a.steps, "record": a.record, "repeat": a.repeat}
    cosim_runs: list[float] = []
    helics_runs: dict[str, list[float]] = {"zmq": [], "tcp": []}
    for _ in range(max(1, a.repeat)):
        c = run_cosim(a.federates, a.steps, a.record)
        cosim_runs.append(c["steps_per_s"])
        print(f"cosim   N={a.federates}: {c['steps_per_s']:8.0f} steps/s ({c['wall_s']:.2f} s)", flush=True)
        if a.vs_helics:
            for core in ("zmq", "tcp"):
                try:
                    r = run_helics(a.federates, a.steps, core)
                except Exception as exc:  # report, do not hide, a failing peer
                    print(f"helics {core}: failed: {exc}")
                    continue
                helics_runs[core].append(r["steps_per_s"])
                print(
                    f"helics {core:4s} N={a.federates}: {r['steps_per_s']:8.0f} steps/s ({r['wall_s']:.2f} s)",
                    flush=True,
                )
    med = statistics.median(cosim_runs)
    result["steps_per_s"] = round(med, 1)
    print(f"cosim median: {med:.0f} steps/s")
    best = 0.0
    for core, runs in helics_runs.items():
        if runs:
            m = statistics.median(runs)
            result[f"helics_{core}_steps_per_s"] = round(m, 1)
            best = max(best, m)
            print(f"helics {core} median: {m:.0f} steps/s")
    if best:
        result["ratio_vs_best_helics"] = round(med / best, 2)
        print(f"ratio cosim / best HELICS (medians): {med / best:.2f}")
    if a.json:
        print(json.dumps(result))


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    main()
