"""Cost of one 1 ms GridSim step on the IEEE 123-node feeder split into islanded microgrids (~8 sources).

Topology (the PROPOSED partition of ``grid/data/ieee123/region_partition_proposed.csv``): the substation
switch Sw1 and the region cuts Sw3 (18–135), Sw4 (60–160), Sw5 (97–197) are open, so MG1, MG2 and MG3 run
islanded and region R4 is de-energised.  Sources: MG1 a diesel (swing) + 2 GFMs + 1 GFL, MG2 2 GFMs (one
swing) + 1 GFL, MG3 1 GFM (swing) + 1 GFL — 9 sources.  A load step in the middle keeps the solver honest.

``--config black_start`` builds the grid of ``scenarios/black_start.yaml`` as the co-simulation does
(``federates.apps.grid_app.GridApp._build``: 3 diesels, 1 GFM, 3 GFLs; islanding at 2 s, re-dispatch at 8 s,
Region 4 pick-up at 12 s) and times the whole 20 s run, reported per phase (0–2 s quiescent, 2–12 s, 12–20 s
after the pick-up) and in total.

``--config black_start --governor both`` times the black start with the scenario's GGOV1 diesels and with DEGOV1
diesels (``governor_type: degov1`` at GridLAB-D's defaults, the same ratings and dispatch) in alternating runs
(``--pairs N``, default 3), each reported as above, then a summary of the CPU per step over the whole run and
over 0-12 s (up to the pick-up: a DEGOV1 run loses synchronism after it), the DEGOV1 / GGOV1 ratio of each pair
and their medians, and the diesel bank's own predictor + corrector per step (the kernel alone at the state of
t = 1 s).  The two trajectories differ (DEGOV1 at its defaults is a slow, integral-dominated governor: the
frequency swings far more), so the whole-run numbers include the solver's response to that; the kernel line
isolates the model.

``--config black_start --compare TREE`` checks the physics instead of timing: it runs the 20 s black-start trace
with this checkout's ``grid/`` and with the ``grid/`` of another tree (e.g. ``/work/main``), each in its own
process, and prints the largest differences of the outputs (source f, p, q, v; bus frequencies; final node
voltages); ``--reference-tol 1e-13`` adds a run of TREE with that solver tolerance as the "exact" trajectory
both are measured against.

``--config black_start --iterations`` counts instead of timing: the network solves per step and their load-law
evaluations per solve, per phase and kind (predictor, corrector, the GFM re-limit re-solves), which do not depend
on the machine's load; with ``--compare TREE`` for this checkout and for TREE's ``grid/``, with ``--governor
both`` for either governor.

Run: ``OPENBLAS_NUM_THREADS=1 python bench/grid_step.py [--steps N] [--config 9|paper|black_start]`` from the
repository root; prints µs per step (target ≤ 150 µs) and a breakdown.  On a busy 2-core machine OpenBLAS
threads (used by the solver's small dense products) cost 2× or more, hence the environment variable.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# benchmark this checkout, not whatever ``grid`` the environment has installed (an editable install of another
# worktree would otherwise be timed: running a script puts bench/, not the repository root, on sys.path)
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
if "--trace-grid" in sys.argv:  # (internal, --compare: the ``grid`` package of another tree; federates from here)
    sys.path.insert(0, sys.argv[sys.argv.index("--trace-grid") + 1])

from grid.devices import DieselParams, GflParams, GfmParams
from grid.feeder import load_feeder
from grid.network import Network
from grid.sim import DieselSource, GflSource, GfmSource, GridInputs, GridSim, LoadStep
from grid.solver import NetworkSolver

MS = 1_000_000
ROOT = Path(__file__).resolve().parents[1]


def build_black_start(governor: str = "ggov1", slip_check: bool = True) -> tuple[GridSim, GridInputs]:
    """The black-start scenario's grid, built by the grid federate's own builder, and the federate's inputs.

    The grid federate passes the DAC's set-point of gfm2 in every step (``GridInputs(pset_pu=...)``); the
    bench passes the constant initial dispatch (0.5 pu), i.e. the case without DAC action.  ``governor``
    "degov1" replaces every diesel's parameters by ``governor_type: degov1`` (DEGOV1 and the machine at
    GridLAB-D's defaults; ratings, buses and dispatch as in the scenario).  ``slip_check`` False turns the
    loss-of-synchronism collapse off (``max_pole_slip_deg: null``).
    """
    from federates.apps.grid_app import GridApp, GridParams
    from federates.scenario import load_scenario

    scenario = load_scenario(ROOT / "scenarios" / "black_start.yaml")[0]
    spec = scenario.federates["grid"]
    params = dict(spec.params)
    if governor == "degov1":
        params["diesel"] = {name: {**d, "params": {"governor_type": "degov1"}}
                            for name, d in params["diesel"].items()}
    if not slip_check:
        params["max_pole_slip_deg"] = None
    sim, _ = GridApp._build(GridParams(**params), spec.period)
    return sim, GridInputs(pset_pu={"gfm2": 0.5})


def build(config: str = "9") -> GridSim:
    """The islanded IEEE 123 microgrids, initialised from their power flow.

    ``config`` "9": the 9 sources listed in the module docstring; "paper": 3 GFMs (one per microgrid) and
    2 GFLs, the resource mix of the DAC paper's scenario.
    """
    net = Network.from_feeder(load_feeder())
    for sw in ("sw1", "sw3", "sw4", "sw5"):
        net.set_switch(sw, False)
    gfm = GfmParams(rated_power_va=1.0e6)
    if config == "paper":
        paper = [
            GfmSource("gfm1", "13", GfmParams(rated_power_va=2.5e6)),
            GflSource("pv1", "28", GflParams(rated_power_va=300e3), p_ref_pu=0.8),
            GfmSource("gfm2", "76", gfm),
            GflSource("pv2", "82", GflParams(rated_power_va=200e3), p_ref_pu=0.8),
            GfmSource("gfm3", "105", gfm),
        ]
        return GridSim(net, paper, solver=NetworkSolver(net), events=[LoadStep(500 * MS, None, 1.1, 1.1)])
    sources = [
        # MG1 (~1.9 MW of load): diesel swing at 13, GFMs at 54 and 60, PV at 28
        DieselSource("dg1", "13", DieselParams(rated_power_va=1.5e6)),
        GfmSource("gfm1", "54", gfm, p0_w=400e3, q0_var=100e3),
        GfmSource("gfm2", "60", gfm, p0_w=400e3, q0_var=100e3),
        GflSource("pv1", "28", GflParams(rated_power_va=300e3), p_ref_pu=0.8),
        # MG2: GFM swing at 76, GFM at 93, PV at 82
        GfmSource("gfm3", "76", gfm),
        GfmSource("gfm4", "93", gfm, p0_w=300e3, q0_var=50e3),
        GflSource("pv2", "82", GflParams(rated_power_va=200e3), p_ref_pu=0.8),
        # MG3: GFM swing at 105, PV at 108
        GfmSource("gfm5", "105", gfm),
        GflSource("pv3", "108", GflParams(rated_power_va=100e3), p_ref_pu=0.8),
    ]
    return GridSim(net, sources, solver=NetworkSolver(net), events=[LoadStep(500 * MS, None, 1.1, 1.1)])


def run_black_start(governor: str = "ggov1", slip_check: bool = True) -> tuple[float, float, float]:
    """Time the 20 000 steps of the black-start grid in 100-step batches (CPU time), per phase and in total;
    a run that collapses ends there, as the grid federate's does with ``stop_on_collapse`` (a collapsed
    `GridSim` returns at once, so steps after it would cost nothing and flatter the average).

    Returns the CPU µs per simulated step, the diesel bank's predictor + corrector CPU µs per step, the
    simulated seconds and the CPU µs per step over 0-12 s (up to the Region 4 pick-up).
    """
    t0 = time.perf_counter()
    sim, inputs = build_black_start(governor, slip_check)
    print(f"black_start ({governor} diesels): build + power flow + initialisation "
          f"{(time.perf_counter() - t0) * 1e3:.0f} ms; {len(sim.names)} sources {sim.names}, {sim.n_nodes} nodes")
    batch = 100
    n = 20_000
    cpu: list[float] = []
    sizes: list[int] = []
    t_wall, t_cpu = time.perf_counter(), time.process_time()
    out = sim.outputs
    steps = 0
    for k0 in range(1, n + 1, batch):
        cb = time.process_time()
        for k in range(k0, k0 + batch):
            out = sim.step(k * MS, inputs)
            if out.collapsed:
                break
        done = min(k, n) - k0 + 1
        steps += done
        cpu.append((time.process_time() - cb) / done * 1e6)
        sizes.append(done)
        if out.collapsed:
            break
    t_wall, t_cpu = time.perf_counter() - t_wall, time.process_time() - t_cpu
    span = steps * 1e-3
    if out.collapsed:
        print(f"collapsed at {out.collapse_t_ns / 1e9:.3f} s ({out.collapse_cause}): {out.collapse_reason}")
    print(f"{span:g} s simulated: {t_wall:.2f} s wall, {t_cpu:.2f} s CPU = {t_cpu / steps * 1e6:.1f} µs/step CPU")
    print(f"per {batch}-step batch, CPU µs/step (best / median / mean of the phase):")
    for label, lo, hi in (("0-2 s (quiescent)", 0, 2), ("2-12 s (islanded, re-dispatch)", 2, 12),
                          ("12-20 s (after the Region 4 pick-up)", 12, 20), ("13-16 s", 13, 16),
                          ("0-12 s (up to the pick-up)", 0, 12)):
        b = sorted(cpu[lo * 10:hi * 10])
        if b:  # (the mean weighted by the batches' steps is the phase's CPU per step)
            mean = statistics.fmean(cpu[lo * 10:hi * 10], weights=sizes[lo * 10:hi * 10])
            print(f"  {label:38s} {b[0]:7.1f} / {statistics.median(b):7.1f} / {mean:7.1f}")
    f = dict(zip(out.names, np.round(out.f_hz, 4), strict=True))
    print(f"  t = {out.t_ns / 1e9:.3f} s, frequencies: {f}")
    us_kernel = time_diesel_kernel(governor)
    print(f"  diesel bank ({sim.diesel.n} machines) predict + correct at t = 1 s: {us_kernel:.1f} µs CPU per step")
    return t_cpu / steps * 1e6, us_kernel, span, statistics.fmean(cpu[:120], weights=sizes[:120])


def time_diesel_kernel(governor: str) -> float:
    """The diesel bank alone: predictor + corrector µs per step at the grid's state of t = 1 s (quiescent, the
    same operating point for either governor), its terminal voltages held; best of 5 × 2000 passes."""
    sim, inputs = build_black_start(governor)
    sim.step(1000 * MS, inputs)
    dg = sim.diesel
    v = sim.voltages()[dg.nodes].tolist()
    best = float("inf")
    for _ in range(5):
        c0 = time.process_time()
        for _ in range(2000):
            dg.predict(v, sim.dt)
            dg.correct(v, sim.dt)
        best = min(best, (time.process_time() - c0) / 2000 * 1e6)
    return best


def run_governor_pairs(pairs: int, slip_check: bool = True) -> None:
    """GGOV1 and DEGOV1 black starts alternately (GGOV1 first), then the summary of both."""
    res: dict[str, list[tuple[float, float, float, float]]] = {"ggov1": [], "degov1": []}
    for i in range(pairs):
        for gov in ("ggov1", "degov1"):
            print(f"--- pair {i + 1}/{pairs}: {gov}")
            res[gov].append(run_black_start(gov, slip_check))
    print("summary, CPU µs per simulated 1 ms step (whole run | 0-12 s | diesel bank predict + correct), per run:")
    for gov, rows in res.items():
        whole = " / ".join(f"{r[0]:.1f}" for r in rows)
        pre = " / ".join(f"{r[3]:.1f}" for r in rows)
        kern = " / ".join(f"{r[1]:.1f}" for r in rows)
        print(f"  {gov:7s} whole run ({rows[0][2]:g} s) {whole}  (median {statistics.median(r[0] for r in rows):.1f}, "
              f"min {min(r[0] for r in rows):.1f})")
        print(f"  {gov:7s} 0-12 s {pre}  (median {statistics.median(r[3] for r in rows):.1f}, "
              f"min {min(r[3] for r in rows):.1f}) | kernel {kern}")
    for label, i in (("whole run", 0), ("0-12 s", 3)):
        ratios = sorted(d[i] / g[i] for g, d in zip(res["ggov1"], res["degov1"], strict=True))
        print(f"  DEGOV1 / GGOV1 per pair, {label}: {', '.join(f'{r:.3f}' for r in ratios)}; "
              f"median {statistics.median(ratios):.3f}")


def trace_black_start(out: str, tol: float | None, governor: str = "ggov1") -> None:
    """(Subprocess of --compare) the black-start outputs of all 20 000 steps (up to a collapse) and the final
    node voltages."""
    import grid

    sim, inputs = build_black_start(governor)
    if tol is not None:
        sim.solver.tol = tol
    rows = []
    for k in range(1, 20_001):
        o = sim.step(k * MS, inputs)
        rows.append(np.concatenate([o.f_hz, o.p_pu, o.q_pu, o.v_pu, list(o.bus_freq_hz.values())]))
        if o.collapsed:
            break
    t_end = o.collapse_t_ns if o.collapsed else o.t_ns
    np.savez(out, rows=np.array(rows), v=sim.voltages(), n=len(o.names), collapsed=o.collapsed, t_end_ns=t_end)
    end = f"collapsed at {t_end / 1e9:.3f} s ({o.collapse_cause})" if o.collapsed else "no collapse"
    print(f"  traced {grid.__file__} (solver tol {sim.solver.tol:g}): {len(rows)} steps, {end}")


PHASES = (("0-2 s", 0, 2), ("2-12 s", 2, 12), ("12-20 s", 12, 20))
SOLVE_KINDS = ("predictor", "predictor re-limit", "corrector", "corrector re-limit")


def count_iterations(governor: str) -> dict[tuple[str, str], list[int]]:
    """Network solves and their load-law evaluations (`BranchSolution.iterations`) in the black-start run, per
    phase and kind of solve (the predictor's and corrector's solves, the re-solves of `GridSim._limit_gfms`), up
    to a collapse: {(phase, kind): [solves, iterations]}, and {(phase, "steps"): [steps, 0]}.  The re-solves
    after an event or a trip count as predictor solves.  Untimed; deterministic (the same on any machine)."""
    sim, inputs = build_black_start(governor)
    solver = sim.solver
    if not hasattr(solver, "_solve_observed"):
        raise SystemExit("--iterations needs the dense solve_observed path (NetworkSolver._solve_observed)")
    counts = {(ph, kind): [0, 0] for ph, _, _ in PHASES for kind in (*SOLVE_KINDS, "steps")}
    state = {"phase": PHASES[0][0], "relimit": False}
    inner, limit = solver._solve_observed, sim._limit_gfms  # benchmark introspection: instance wrappers

    def solve(*a: object, **k: object) -> object:
        res = inner(*a, **k)
        refine = a[5] if len(a) > 5 else k.get("refine", True)
        kind = ("predictor" if refine else "corrector") + (" re-limit" if state["relimit"] else "")
        c = counts[(state["phase"], kind)]
        c[0] += 1
        c[1] += res.iterations
        return res

    def relimit(*a: object, **k: object) -> object:
        state["relimit"] = True
        try:
            return limit(*a, **k)
        finally:
            state["relimit"] = False

    solver._solve_observed = solve
    sim._limit_gfms = relimit
    for k in range(1, 20_001):
        state["phase"] = next(ph for ph, lo, hi in PHASES if lo * 1000 < k <= hi * 1000)
        counts[(state["phase"], "steps")][0] += 1
        if sim.step(k * MS, inputs).collapsed:
            break
    return counts


def print_iterations(label: str, counts: dict[tuple[str, str], list[int]]) -> None:
    print(f"{label}: network solves per step (load-law evaluations per solve) by phase and kind")
    tot_s = tot_i = 0
    for ph, _, _ in PHASES:
        parts = []
        steps = counts[(ph, "steps")][0]
        for kind in SOLVE_KINDS:
            n, it = counts[(ph, kind)]
            tot_s, tot_i = tot_s + n, tot_i + it
            if n:
                parts.append(f"{kind} {n / steps:.2f} ({it / n:.3f})")
        if steps:
            s_ph = sum(counts[(ph, kd)][0] for kd in SOLVE_KINDS)
            i_ph = sum(counts[(ph, kd)][1] for kd in SOLVE_KINDS)
            print(f"  {ph:8s} {steps:5d} steps: {', '.join(parts)}; per step {s_ph / steps:.2f} solves, "
                  f"{i_ph / steps:.2f} evaluations")
    print(f"  total: {tot_s} solves, {tot_i} evaluations ({tot_i / max(tot_s, 1):.3f} per solve)")


def compare_black_start(other: str, reference_tol: float | None, governor: str = "ggov1") -> None:
    """Black-start trace of this checkout vs the ``grid/`` of tree ``other`` (max differences per quantity)."""
    here = str(ROOT)
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    runs = [("this checkout", here, None), (f"{other}", other, None)]
    if reference_tol is not None:
        runs.append((f"{other}, tol {reference_tol:g}", other, reference_tol))
    traces = {}
    with tempfile.TemporaryDirectory() as tmp:
        # only the other tree's ``grid`` package goes on the path (its federates/ may be mid-edit): a link to it
        (Path(tmp) / "other").mkdir()
        (Path(tmp) / "other" / "grid").symlink_to(Path(other).resolve() / "grid")
        for label, root, tol in runs:
            out = str(Path(tmp) / f"{len(traces)}.npz")
            path = here if root == here else str(Path(tmp) / "other")
            cmd = [sys.executable, __file__, "--trace", out, "--trace-grid", path, "--trace-governor", governor]
            if tol is not None:
                cmd += ["--trace-tol", repr(tol)]
            subprocess.run(cmd, check=True, env=env)
            with np.load(out) as d:
                traces[label] = {k: d[k] for k in d.files}
    n = int(traces["this checkout"]["n"])
    groups = {"f_hz": slice(0, n), "p_pu": slice(n, 2 * n), "q_pu": slice(2 * n, 3 * n), "v_pu": slice(3 * n, 4 * n),
              "bus_freq_hz": slice(4 * n, None)}
    labels = list(traces)
    pairs = [(labels[0], labels[1])] + [(a, labels[2]) for a in labels[:2]] if len(labels) > 2 else [
        (labels[0], labels[1])]
    print("max |Δ| over the steps of the run, relative to each output's largest |value| over the run:")
    for a, b in pairs:
        ra, rb = traces[a]["rows"], traces[b]["rows"]
        if len(ra) != len(rb):  # (a collapse at another step: compare the common part, and say so)
            print(f"  {a}: {len(ra)} steps, {b}: {len(rb)} steps (collapse); the first {min(len(ra), len(rb))}:")
            ra, rb = ra[:len(rb)], rb[:len(ra)]
        scale = np.maximum(np.abs(rb).max(axis=0), 1e-300)
        rel = np.abs(ra - rb).max(axis=0) / scale
        parts = [f"{g} {rel[s].max():.1e}" for g, s in groups.items()]
        va, vbb = traces[a]["v"], traces[b]["v"]
        dv = np.abs(va - vbb).max() / np.abs(vbb).max()
        print(f"  {a}  vs  {b}: " + ", ".join(parts) + f"; final node voltages {dv:.1e}")


def main() -> None:
    if "--trace-iterations" in sys.argv:  # (internal, --iterations --compare: one tree's counts)
        gov = sys.argv[sys.argv.index("--trace-governor") + 1]
        label = sys.argv[sys.argv.index("--trace-iterations") + 1]
        print_iterations(f"{label} ({gov} diesels)", count_iterations(gov))
        return
    if "--trace" in sys.argv:
        i = sys.argv.index("--trace")
        tol = float(sys.argv[sys.argv.index("--trace-tol") + 1]) if "--trace-tol" in sys.argv else None
        gov = sys.argv[sys.argv.index("--trace-governor") + 1] if "--trace-governor" in sys.argv else "ggov1"
        trace_black_start(sys.argv[i + 1], tol, gov)
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000, help="1 ms steps to time (default 3000)")
    ap.add_argument("--config", choices=["9", "paper", "black_start"], default="9",
                    help="9 sources (default), the paper's 3 GFM + 2 GFL, or the black-start scenario's grid "
                         "(times its whole 20 s run; --steps is ignored)")
    ap.add_argument("--governor", choices=["ggov1", "degov1", "both"], default="ggov1",
                    help="with --config black_start: the diesels' governor; both = alternating runs of each")
    ap.add_argument("--pairs", type=int, default=3, help="with --governor both: alternating pairs (default 3)")
    ap.add_argument("--no-slip-check", action="store_true",
                    help="with --config black_start: step on through a loss of synchronism (max_pole_slip_deg: null)")
    ap.add_argument("--compare", metavar="TREE", default=None,
                    help="with --config black_start: compare the 20 s trace with the grid/ of TREE (no timing; "
                         "--governor ggov1 or degov1 picks the diesels)")
    ap.add_argument("--reference-tol", type=float, default=None,
                    help="with --compare: also run TREE with this solver tolerance as the reference")
    ap.add_argument("--iterations", action="store_true",
                    help="with --config black_start: count the network solves and their evaluations per phase "
                         "(untimed, deterministic); with --compare TREE, for this checkout and TREE")
    args = ap.parse_args()
    if args.iterations:
        if args.config != "black_start":
            ap.error("--iterations needs --config black_start")
        govs = ["ggov1", "degov1"] if args.governor == "both" else [args.governor]
        if args.compare is None:
            for gov in govs:
                print_iterations(f"this checkout ({gov} diesels)", count_iterations(gov))
            return
        with tempfile.TemporaryDirectory() as tmp:
            (Path(tmp) / "grid").symlink_to(Path(args.compare).resolve() / "grid")
            for gov in govs:
                for label, path in (("this checkout", str(ROOT)), (args.compare, tmp)):
                    subprocess.run([sys.executable, __file__, "--trace-iterations", label, "--trace-grid", path,
                                    "--trace-governor", gov], check=True,
                                   env=dict(os.environ, OPENBLAS_NUM_THREADS="1"))
        return
    if args.compare is not None:
        if args.config != "black_start":
            ap.error("--compare needs --config black_start")
        if args.governor == "both":
            ap.error("--compare takes --governor ggov1 or degov1")
        compare_black_start(args.compare, args.reference_tol, args.governor)
        return
    if args.config == "black_start":
        if args.governor == "both":
            run_governor_pairs(args.pairs, not args.no_slip_check)
        else:
            run_black_start(args.governor, not args.no_slip_check)
        return

    t0 = time.perf_counter()
    sim = build(args.config)
    t_init = time.perf_counter() - t0
    out = sim.outputs
    print(f"feeder + power flow + initialisation: {t_init * 1e3:.0f} ms; {len(out.names)} sources, "
          f"{sim.n_nodes} nodes")

    # warm-up (first factorisation, caches)
    sim.step(50 * MS)
    n = args.steps
    batch = 100
    batches: list[float] = []
    cpu_batches: list[float] = []
    t0, c0 = time.perf_counter(), time.process_time()
    k = 51
    while k < 51 + n:
        tb, cb = time.perf_counter(), time.process_time()
        for _ in range(batch):
            out = sim.step(k * MS)
            k += 1
        batches.append((time.perf_counter() - tb) / batch)
        cpu_batches.append((time.process_time() - cb) / batch)
    n = k - 51
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if out.collapsed:
        raise SystemExit(f"collapsed: {out.collapse_reason}")

    # breakdown: the two network solves vs everything else
    n_solve = 500
    t0 = time.process_time()
    with np.errstate(all="ignore"):  # (as inside GridSim.step)
        for _ in range(n_solve):
            sim._solve_obs(sim._vb)  # benchmark introspection
    t_solve = (time.process_time() - t0) / n_solve

    us = wall / n * 1e6
    print(f"GridSim.step (1 ms): {us:.1f} µs/step wall, {cpu / n * 1e6:.1f} µs/step CPU, over {n} steps "
          "(target ≤ 150 µs)")
    batches.sort()
    cpu_batches.sort()
    print(f"  per {batch}-step batch: best {batches[0] * 1e6:.1f} µs/step, median "
          f"{batches[len(batches) // 2] * 1e6:.1f} µs/step (the best batch is the least disturbed by other "
          "load on the machine)")
    print(f"  per {batch}-step batch, CPU time: best {cpu_batches[0] * 1e6:.1f} µs/step, median "
          f"{cpu_batches[len(cpu_batches) // 2] * 1e6:.1f} µs/step")
    us_cpu = cpu_batches[len(cpu_batches) // 2] * 1e6
    print(f"  network solve (CPU): {t_solve * 1e6:.1f} µs × 2 per step; devices + bookkeeping: "
          f"{us_cpu - 2 * t_solve * 1e6:.1f} µs (of the median CPU step)")
    print(f"  20 s scenario at this rate: {us * 20_000 / 1e6:.2f} s")
    f = dict(zip(out.names, np.round(out.f_hz, 4), strict=True))
    print(f"  t = {out.t_ns / 1e9:.3f} s, frequencies: {f}")


if __name__ == "__main__":
    main()
