"""GridSim's warm starts in each island's rotating frame: an island steady at an off-nominal frequency solves
at the first evaluation of every solve, whatever the islands' frequencies, and to the same fixed point as the
60 Hz frame's warm start (only the starting point of the iteration differs)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

import grid.sim as grid_sim
from grid.devices import GfmParams
from grid.network import NetworkBuilder
from grid.sim import GfmSource, GridSim, PsetStep
from grid.solver import NetworkSolver

V_LN = 277.1363
MS = 1_000_000
Z_LINE = np.eye(3) * (0.05 + 0.05j) * 1000.0 / 5280.0  # 1000 ft of 0.05+j0.05 Ω/mile
MP = 37.7  # P–f droop of 10 %: a set-point 0.8 pu above the load moves the island by 4.8 Hz


class _CountingSolver(NetworkSolver):
    """The network solver, recording the load-law evaluations of every step solve."""

    def __init__(self, net: Any) -> None:
        super().__init__(net)
        self.iterations: list[int] = []

    def _solve_observed(self, *args: Any, **kwargs: Any) -> Any:
        res = super()._solve_observed(*args, **kwargs)
        self.iterations.append(res.iterations)
        return res


def _two_islands() -> tuple[GridSim, _CountingSolver]:
    """Two islands, each a GFM feeding a constant-PQ load over a line; at 0.1 s island A's set-point rises and
    island B's falls, so A settles 4.8 Hz above 60 Hz and B 3.6 Hz below."""
    net = (NetworkBuilder().add_bus("a1", V_LN).add_bus("a2", V_LN).add_bus("b1", V_LN).add_bus("b2", V_LN)
           .add_line("la", "a1", "a2", Z_LINE).add_line("lb", "b1", "b2", Z_LINE)
           .add_load("lda", "a2", 60e3, 10e3, model=1).add_load("ldb", "b2", 100e3, 20e3, model=1).build())
    par = GfmParams(rated_power_va=200e3, mp=MP)
    solver = _CountingSolver(net)
    sim = GridSim(net, [GfmSource("ga", "a1", par), GfmSource("gb", "b1", par)], solver=solver,
                  events=[PsetStep(100 * MS, "ga", 0.3 + 0.8), PsetStep(100 * MS, "gb", 0.5 - 0.6)])
    return sim, solver


def _run(sim: GridSim, solver: _CountingSolver) -> tuple[np.ndarray, list[int], np.ndarray]:
    """Step to 1 s; (frequencies and powers at 1 s, iterations per solve over 0.5–1 s, node voltages)."""
    for k in range(1, 501):
        sim.step(k * MS)
    solver.iterations.clear()
    for k in range(501, 1001):
        out = sim.step(k * MS)
    assert not out.collapsed
    return np.concatenate([out.f_hz, out.p_pu, out.q_pu, out.v_pu]), list(solver.iterations), sim.voltages()


def test_off_nominal_islands_solve_at_the_first_evaluation() -> None:
    sim, solver = _two_islands()
    rows, its, _ = _run(sim, solver)
    f = rows[:2]
    # (the islands really are off-nominal, on either side of 60 Hz)
    assert f[0] == pytest.approx(60.0 + MP / (2 * math.pi) * 0.8, abs=0.05)
    assert f[1] == pytest.approx(60.0 - MP / (2 * math.pi) * 0.6, abs=0.05)
    assert len(its) == 1000  # predictor and corrector solve per step, nothing else
    assert max(its) == 1, f"solves needing more than one evaluation: {sum(i > 1 for i in its)} of {len(its)}"


def test_the_rotating_frame_changes_the_warm_start_only(monkeypatch: pytest.MonkeyPatch) -> None:
    """The same run with every island kept in the 60 Hz frame: each predictor solve then needs a second evaluation (the
    cubic extrapolation of a 1.7°-per-step turn misses the tolerance), and both reach the same solution to
    within the solver tolerance; two runs with the frames are bit-identical."""
    sim, solver = _two_islands()
    rows, its, v = _run(sim, solver)
    again, its2, v2 = _run(*_two_islands())
    np.testing.assert_array_equal(again, rows)
    np.testing.assert_array_equal(v2, v)
    assert its2 == its

    monkeypatch.setattr(grid_sim, "_FRAME_MIN_HZ", math.inf)
    fixed, its60, v60 = _run(*_two_islands())
    # (what the frames remove, so that this test measures something: every predictor solve evaluates twice)
    assert sum(its60) / len(its60) >= 1.4
    # within the solver tolerance (1e-8 pu on the branch voltages), carried through 1 s of dynamics
    np.testing.assert_allclose(fixed, rows, rtol=0, atol=1e-6)
    assert np.abs(v60 - v).max() / np.abs(v).max() < 1e-7
