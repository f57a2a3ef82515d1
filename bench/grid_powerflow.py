"""Timing of the IEEE 123-node power flow and of one `NetworkSolver.solve` call (prints microseconds).

Run: ``python bench/grid_powerflow.py``. Reports the best of several repeats (the minimum is the least noisy
estimate on a shared machine) for: reading the feeder with OpenDSS, a full power flow, a re-factorisation
(switch change), a warm solve with unchanged injections, and a warm solve after a 0.1 % injection change
(about what one 1 ms simulation step does). No assertions: this is a measurement, not a test.
"""

from __future__ import annotations

import os

# before numpy loads OpenBLAS: threaded BLAS stalls on these small mat-vecs (see grid/solver.py)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import time
from collections.abc import Callable

import numpy as np

from grid.feeder import load_feeder
from grid.network import Network
from grid.powerflow import powerflow, solve_grid_connected
from grid.solver import NetworkSolver


def best_us(fn: Callable[[], object], number: int, repeat: int = 5) -> float:
    """Best mean time of ``repeat`` batches of ``number`` calls, in microseconds."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - t0) / number)
    return best * 1e6


def main() -> None:
    feeder = load_feeder()
    net = Network.from_feeder(feeder)
    solver = NetworkSolver(net)
    base, _ = solve_grid_connected(net, solver)
    src = net.source
    assert src is not None
    inj = np.zeros(net.n_nodes, dtype=complex)
    inj[src.nodes] = src.norton_current()
    energized = net.energized(src.nodes)
    stepped = inj * (1.0 + 1e-3 * np.exp(0.2j))
    warm = solver.solve(stepped, energized=energized, v0=base.v)

    def refactor() -> None:
        net.set_switch("Sw8", not net.switches["Sw8"])
        solver.solve(inj, energized=net.energized(src.nodes), v0=base.v)

    print(
        f"IEEE 123: {net.n_nodes} nodes, {len(net.loads)} loads, tol {solver.tol:g} pu, "
        f"OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']}"
    )
    print(f"load_feeder (OpenDSS compile + Yprims)   {best_us(load_feeder, 3, 3):10.0f} us")
    print(f"powerflow() end to end                   {best_us(powerflow, 3, 3):10.0f} us")
    print(f"switch change + solve (re-factorisation) {best_us(refactor, 20):10.0f} us")
    print(
        f"solve, warm, unchanged injections        "
        f"{best_us(lambda: solver.solve(inj, energized=energized, v0=base.v), 2000):10.1f} us"
    )
    print(
        f"solve, warm, 0.1 % injection step        "
        f"{best_us(lambda: solver.solve(stepped, energized=energized, v0=base.v), 2000):10.1f} us"
        f"  ({warm.iterations} iterations)"
    )


if __name__ == "__main__":
    main()
