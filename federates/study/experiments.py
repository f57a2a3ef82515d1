"""Experiments made of several runs: with and without DAC, parameter sweeps, and the in-process physics check.

- `compare_runs` (``cosim run --compare``): the scenario with and without DAC, both in one figure.
- `simulate_inprocess`: the grid and its DAC agents stepped in one process, without the bus, under a policy
  (`POLICIES`); `federates.study.sweep` runs it over parameter grids.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from federates.engine.timing import SECOND
from federates.errors import ScenarioError
from federates.study.metrics import AnalysisConfig, frequency_metrics

__all__ = ["POLICIES", "apply_policy", "compare_runs", "inprocess_problem", "simulate_inprocess"]


# ------------------------------------------------------------------------------------------- comparison


def compare_runs(path: Path, out: Path | None, sets: list[str], *, seed: int | None, quiet: bool) -> int:
    """Run the scenario with and without DAC into ``<out>/dac`` and ``<out>/nodac``; draw both in one figure."""
    from federates.study.plotting import plot_compare
    from federates.study.session import prepare, run_scenario

    scenario, _ = prepare(path, sets, seed=seed)
    if not any(f.kind == "dac" for f in scenario.active().values()):
        raise ScenarioError(f"--compare runs {scenario.name} with and without DAC, but it has no federate of kind "
                            f"'dac'; run it once (cosim run {path}) or overlay two runs (cosim plot A/run.mcap "
                            "B/run.mcap -o compare.png)")
    base = out or Path("runs") / f"{scenario.name}-compare"
    summaries: dict[str, dict[str, Any]] = {}
    for label, no_dac in (("dac", False), ("nodac", True)):
        res, summary = run_scenario(path, base / label, sets, seed=seed, no_dac=no_dac, progress=not quiet,
                                    label=f"{scenario.name} ({'no DAC' if no_dac else 'DAC'})")
        summaries[label] = summary
        if not res.ok:
            print(f"error: the {label} run failed: {summary.get('failure')}", file=sys.stderr)
            return 1
    cfg = AnalysisConfig.from_meta(scenario.meta.get("analysis"))
    png = base / "compare.png"
    plot_compare(base / "dac" / "run.mcap", base / "nodac" / "run.mcap", png, band_hz=cfg.band_hz,
                 uf2_hz=cfg.uf2_hz, title=f"{scenario.name}: with and without DAC")
    (base / "compare.json").write_text(json.dumps(summaries, indent=2))
    if not quiet:
        for label, s in summaries.items():
            print(f"{label:6s} " + _one_line(s))
        print(f"figure: {png}")
    return 0


def _one_line(s: dict[str, Any]) -> str:
    trips = s.get("gfl_trips") or []
    return (f"f {s.get('freq_min_hz')}..{s.get('freq_max_hz')} Hz, outside band {s.get('band_violation_s')} s, "
            f"below UF2 {s.get('uf2_violation_s')} s, trips {len(trips)}, collapsed {s.get('collapsed')}, "
            f"wall {s.get('wall_s')} s")


# ------------------------------------------------------------------------------- in-process physics check


POLICIES = ("dac", "nodac", "ideal")
"""What a scenario's DAC agents do in an experiment: the DAC (as configured), pass P* through (the no-DAC
case), or the reference policy `dac.ideal_setpoint`."""


def inprocess_problem(doc: dict[str, Any]) -> str | None:
    """Why a scenario cannot be stepped in-process (`simulate_inprocess`), or None when it can: its federates
    must be one ``grid`` and DAC agents with a constant P* (no other controller, no P* over the bus)."""
    feds = {n: f for n, f in (doc.get("federates") or {}).items() if isinstance(f, dict) and f.get("enabled", True)}
    kinds = {n: f.get("kind") for n, f in feds.items()}
    grids = [n for n, k in kinds.items() if k == "grid"]
    if grids != ["grid"]:
        return "it needs exactly one federate 'grid' of kind grid"
    others = sorted(n for n, k in kinds.items() if k not in ("grid", "dac"))
    if others:
        return f"federates {others} are not DAC agents (only the bus can run them)"
    fed_pstar = sorted(n for n, f in feds.items() if kinds[n] == "dac" and (f.get("params") or {}).get("pstar_key"))
    if fed_pstar:
        return f"DAC agents {fed_pstar} take P* from the bus (pstar_key)"
    return None


def apply_policy(doc: dict[str, Any], policy: str) -> dict[str, Any]:
    """The raw scenario document with every DAC agent set to ``policy`` (one of `POLICIES`), in place."""
    if policy not in POLICIES:
        raise ScenarioError(f"policy {policy!r}: use one of {', '.join(POLICIES)}")
    feds = doc.get("federates") or {}
    dacs = [n for n, f in feds.items() if isinstance(f, dict) and f.get("kind") == "dac"]
    if not dacs:
        raise ScenarioError(f"scenario {doc.get('name')!r} has no federate of kind 'dac', so policy {policy!r} "
                            "changes nothing; sweep it with --policy dac only")
    for n in dacs:
        params = feds[n].setdefault("params", {})
        params["enabled"] = policy != "nodac"
        params["policy"] = "ideal" if policy == "ideal" else params.get("policy", "dac")
    return doc


def simulate_inprocess(doc: dict[str, Any], *, policy: str = "dac", p_meas: str = "filtered") -> dict[str, Any]:
    """Step the scenario's grid (`grid.sim.GridSim`) with its DAC agents in the same process, no bus.

    For scenarios whose only controllers are DAC agents with a constant P* (`inprocess_problem` says why
    another cannot). Each step the DAC sees the previous step's outputs (the one-step delay of the bus).
    ``policy`` is one of `POLICIES` (applied over the agents' own parameters). ``p_meas`` chooses the P_inv
    the DAC gets: ``"filtered"`` (the droop's filtered p, what the DAC algebra assumes and `GfmMeasurement.p_pu`
    documents) or ``"published"`` (`GridOutputs.p_pu`, the unfiltered terminal power). Returns
    `frequency_metrics` of the sources plus ``gfl_trips``, ``dg_trips``, ``collapsed`` and the collapse's
    ``collapse_cause``, ``collapse_t_s`` and ``collapse_reason``.

    Runs with one BLAS thread (the solver's small dense products are slower on several).
    """
    import copy

    from threadpoolctl import threadpool_limits

    from dac import DacController
    from federates.apps.dac_agent import DacAgentParams
    from federates.apps.grid_app import GridApp, GridParams
    from federates.engine.timing import parse_duration
    from grid.sim import GridInputs

    if p_meas not in ("filtered", "published"):
        raise ValueError(f"p_meas must be 'filtered' or 'published', got {p_meas!r}")
    problem = inprocess_problem(doc)
    if problem:
        raise ScenarioError(f"scenario {doc.get('name')!r} cannot run in-process: {problem}")
    doc = apply_policy(copy.deepcopy(doc), policy) if policy != "dac" else doc
    feds = doc["federates"]
    with threadpool_limits(limits=1):
        sim, _ = GridApp._build(GridParams.model_validate(feds["grid"]["params"]),
                                parse_duration(feds["grid"].get("period", "1ms")))
        agents = []
        for f in feds.values():
            if f.get("kind") == "dac" and f.get("enabled", True):
                p = DacAgentParams.model_validate(f.get("params", {}))
                ctl = DacController(p.dac, policy=p.policy) if p.enabled else None
                agents.append((p.gfm, sim.outputs.index(p.gfm), sim.gfm.names.index(p.gfm), ctl, p.p_star0))
        kind_of = dict(zip(sim.names, sim.kinds, strict=True))
        cfg = AnalysisConfig.from_meta((doc.get("meta") or {}).get("analysis"))
        kinds = [i for i, k in enumerate(sim.outputs.kinds) if k in cfg.freq_sources]
        stop, dt = parse_duration(doc["stop_time"]), sim.dt_ns
        n = stop // dt
        t_s, lo, hi = np.zeros(n), np.zeros(n), np.zeros(n)
        out, trips, k = sim.outputs, [], 0
        for k in range(n):
            ps = {}
            for name, i, i_bank, ctl, p_star in agents:
                if ctl is None:
                    ps[name] = p_star
                    continue
                p_inv = float(sim.gfm.filt[0][i_bank]) if p_meas == "filtered" else float(out.p_pu[i])
                ps[name] = ctl.step(float(out.f_hz[i]), p_inv, float(out.q_pu[i]), p_star).p_set
            out = sim.step((k + 1) * dt, GridInputs(pset_pu=ps))
            trips += [{"name": tr.device, "t_s": round(tr.t_s, 4), "reason": tr.reason} for tr in out.trips
                      if kind_of.get(tr.device) == "gfl"]
            if out.collapsed:
                break
            f = out.f_hz[kinds]
            t_s[k], lo[k], hi[k] = (k + 1) * dt / SECOND, f.min(), f.max()
    m = k + (0 if out.collapsed else 1)
    res = frequency_metrics(t_s[:m], lo[:m], hi[:m], cfg)
    outcome = sim.outcome()
    res.update(gfl_trips=trips, dg_trips=outcome["dg_trips"], collapsed=bool(out.collapsed),
               collapse_t_s=outcome["collapse_t_s"], collapse_cause=outcome["collapse_cause"],
               collapse_reason=outcome["collapse_reason"])
    return res
