"""Static power flow of a grid-connected feeder (the OpenDSS Vsource as a stiff Thevenin source).

Backs ``cosim powerflow``: one row per bus and phase (``bus,phase,v_pu,angle_deg``) plus the power the source
delivers. Regulators sit at fixed taps (`grid.feeder.KERSTING_TAPS` for the shipped IEEE 123-node feeder).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from grid.feeder import load_feeder
from grid.network import Network
from grid.solver import NetworkSolver, SolveResult

__all__ = ["PowerFlowResult", "PowerFlowRow", "powerflow", "solve_grid_connected", "write_powerflow_csv"]


@dataclass(frozen=True)
class PowerFlowRow:
    """Voltage of one bus phase: magnitude in pu of the bus LN base, angle in degrees."""

    bus: str
    phase: int
    v_pu: float
    angle_deg: float


@dataclass(frozen=True, eq=False)
class PowerFlowResult:
    """Rows in feeder order, source power (kW/kvar delivered into the network) and solver diagnostics."""

    rows: tuple[PowerFlowRow, ...]
    p_kw: float
    q_kvar: float
    converged: bool
    iterations: int
    v: np.ndarray
    network: Network


def solve_grid_connected(
    network: Network, solver: NetworkSolver, *, v0: np.ndarray | None = None
) -> tuple[SolveResult, complex]:
    """Solve with the network's Thevenin source stamped; returns the result and the source power (VA)."""
    src = network.source
    if src is None:
        raise ValueError("network has no source (Vsource); a grid-connected power flow needs one")
    solver.set_shunt(f"source:{src.name}", src.nodes, src.y)
    inj = np.zeros(network.n_nodes, dtype=complex)
    inj[src.nodes] = src.norton_current()
    res = solver.solve(inj, energized=network.energized(src.nodes), v0=v0)
    vs = res.v[src.nodes]
    s = complex(np.sum(vs * np.conj(src.y @ (src.e - vs))))
    return res, s


def powerflow(
    feeder_path: Path | str | None = None,
    *,
    load_scale: float = 1.0,
    taps: dict[str, float] | None = None,
) -> PowerFlowResult:
    """Power flow of an OpenDSS feeder (default: the shipped IEEE 123-node) with all loads scaled.

    ``taps`` as in `grid.feeder.load_feeder`. Raises ``ValueError`` on a bad feeder or load scale, or when
    buses lack a voltage base (the per-unit rows would be meaningless).
    """
    if not (math.isfinite(load_scale) and load_scale >= 0):
        raise ValueError(f"load_scale must be finite and >= 0, got {load_scale}")
    feeder = load_feeder(feeder_path, taps=taps)
    missing = [b.name for b in feeder.buses if b.kv_base_ln <= 0]
    if missing:
        raise ValueError(
            f"buses without a voltage base: {', '.join(missing[:10])}; add 'Set VoltageBases=[...]' and "
            "'CalcVoltageBases' to the master file"
        )
    net = Network.from_feeder(feeder)
    solver = NetworkSolver(net)
    solver.set_load_scale(None, load_scale)
    res, s = solve_grid_connected(net, solver)
    vpu = np.abs(res.v) / net.v_base
    ang = np.degrees(np.angle(res.v))
    rows = tuple(
        PowerFlowRow(net.node_bus[i], int(net.node_phase[i]), float(vpu[i]), float(ang[i]))
        for i in range(net.n_nodes)
    )
    return PowerFlowResult(rows, s.real / 1e3, s.imag / 1e3, res.converged, res.iterations, res.v, net)


def write_powerflow_csv(result: PowerFlowResult, path: Path | str) -> None:
    """Write ``bus,phase,v_pu,angle_deg`` rows (the format of ``cosim powerflow --csv``)."""
    with Path(path).open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["bus", "phase", "v_pu", "angle_deg"])
        for r in result.rows:
            w.writerow([r.bus, r.phase, f"{r.v_pu:.6f}", f"{r.angle_deg:.4f}"])
