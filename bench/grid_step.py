"""Cost of one 1 ms GridSim step on the IEEE 123-node feeder split into islanded microgrids (~8 sources).

Topology (the PROPOSED partition of ``grid/data/ieee123/region_partition_proposed.csv``): the substation
switch Sw1 and the region cuts Sw3 (18–135), Sw4 (60–160), Sw5 (97–197) are open, so MG1, MG2 and MG3 run
islanded and region R4 is de-energised.  Sources: MG1 a diesel (swing) + 2 GFMs + 1 GFL, MG2 2 GFMs (one
swing) + 1 GFL, MG3 1 GFM (swing) + 1 GFL — 9 sources.  A load step in the middle keeps the solver honest.

Run: ``OPENBLAS_NUM_THREADS=1 python bench/grid_step.py [--steps N]`` from the repository root; prints µs per
step (target ≤ 150 µs) and a breakdown.  On a busy 2-core machine OpenBLAS threads (used by the solver's small
dense products) cost 2× or more, hence the environment variable.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from grid.devices import DieselParams, GflParams, GfmParams
from grid.feeder import load_feeder
from grid.network import Network
from grid.sim import DieselSource, GflSource, GfmSource, GridSim, LoadStep
from grid.solver import NetworkSolver

MS = 1_000_000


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000, help="1 ms steps to time (default 3000)")
    ap.add_argument("--config", choices=["9", "paper"], default="9",
                    help="9 sources (default) or the paper's 3 GFM + 2 GFL")
    args = ap.parse_args()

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
    t0, c0 = time.perf_counter(), time.process_time()
    k = 51
    while k < 51 + n:
        tb = time.perf_counter()
        for _ in range(batch):
            out = sim.step(k * MS)
            k += 1
        batches.append((time.perf_counter() - tb) / batch)
    n = k - 51
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if out.collapsed:
        raise SystemExit(f"collapsed: {out.collapse_reason}")

    # breakdown: the two network solves vs everything else
    n_solve = 500
    t0 = time.perf_counter()
    for _ in range(n_solve):
        sim._solve()  # benchmark introspection
    t_solve = (time.perf_counter() - t0) / n_solve

    us = wall / n * 1e6
    print(f"GridSim.step (1 ms): {us:.1f} µs/step wall, {cpu / n * 1e6:.1f} µs/step CPU, over {n} steps "
          "(target ≤ 150 µs)")
    batches.sort()
    print(f"  per {batch}-step batch: best {batches[0] * 1e6:.1f} µs/step, median "
          f"{batches[len(batches) // 2] * 1e6:.1f} µs/step (the best batch is the least disturbed by other "
          "load on the machine)")
    print(f"  network solve: {t_solve * 1e6:.1f} µs × 2 per step; devices + bookkeeping: "
          f"{us - 2 * t_solve * 1e6:.1f} µs")
    print(f"  20 s scenario at this rate: {us * 20_000 / 1e6:.2f} s")
    f = dict(zip(out.names, np.round(out.f_hz, 4), strict=True))
    print(f"  t = {out.t_ns / 1e9:.3f} s, frequencies: {f}")


if __name__ == "__main__":
    main()
