"""Summary metrics of a recorded run, with/without-DAC comparison, parameter sweeps and the results report.

The log is the source of truth: every number here is computed from a run's ``run.mcap``.

- `analyse` (called by ``cosim run`` when the scenario has ``meta.analysis``): frequency extremes, time
  outside the safe band after the first event, time below the IEEE 1547-2018 UF2 threshold, GFL trips, collapse,
  and the paper-style figure of the run.
- `compare_runs` (``cosim run --compare``): the scenario with and without DAC, both in one figure.
- `run_sweep` (``cosim sweep``): one run per parameter value, with and without DAC, into ``sweep.csv`` and the
  Fig. 9-style plot.
- ``python -m federates.analysis report``: runs every paper scenario and regenerates ``docs/results.md``.

"System frequency" is the set of frequency channels selected by ``meta.analysis.freq_sources`` (``gfm``,
``diesel``, ``bus``): at each logged instant the lowest and highest of them are compared with the band, so a
violation anywhere in the energised network counts. Bus channels of a de-energised bus (|V| < 0.5 pu, e.g.
Region 4 before its pick-up) are left out: their frequency is undefined.
"""

from __future__ import annotations

import csv
import json
import math
import sys
from collections.abc import Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .mcaplog import LogMessage, iter_messages, summarize
from .timing import SECOND

__all__ = [
    "AnalysisConfig",
    "SweepSpec",
    "analyse",
    "compare_runs",
    "frequency_metrics",
    "parse_sweep",
    "run_sweep",
    "simulate_inprocess",
]

_V_ENERGISED_PU = 0.5  # below this a bus is treated as dark (its frequency is meaningless)
_KINDS = ("gfm", "diesel", "bus")


@dataclass(frozen=True, slots=True)
class AnalysisConfig:
    """What `analyse` measures, from ``scenario.meta.analysis``.

    ``tol_hz``: ``band_violation_tol_s`` counts only excursions more than this beyond the band (default 10 mHz,
    the IEEE 1547-2018 frequency-measurement accuracy). The q = 3 barrier approaches a band edge from outside,
    so the strict ``band_violation_s`` alone cannot tell "held at the edge" from "left the band".
    """

    band_hz: tuple[float, float] = (59.9, 60.1)
    first_event_s: float = 0.0
    tol_hz: float = 0.01
    uf2_hz: float = 56.5
    freq_sources: tuple[str, ...] = _KINDS
    grid: str = "grid"

    @classmethod
    def from_meta(cls, meta: dict[str, Any] | None) -> AnalysisConfig:
        m = dict(meta or {})
        lo, hi = (float(x) for x in m.get("band_hz", (59.9, 60.1)))
        if not lo < hi:
            raise ValueError(f"meta.analysis.band_hz: need lo < hi, got {[lo, hi]}")
        sources = tuple(m.get("freq_sources", _KINDS))
        bad = [s for s in sources if s not in _KINDS]
        if bad or not sources:
            raise ValueError(f"meta.analysis.freq_sources: use some of {list(_KINDS)}, got {list(sources)}")
        tol = float(m.get("tol_hz", 0.01))
        if not tol >= 0:
            raise ValueError(f"meta.analysis.tol_hz must be >= 0, got {tol}")
        return cls((lo, hi), float(m.get("first_event_s", 0.0)), tol, float(m.get("uf2_hz", 56.5)), sources,
                   str(m.get("grid", "grid")))


def _freq_topics(topics: Iterable[str], cfg: AnalysisConfig) -> list[str]:
    prefixes = tuple(f"{cfg.grid}/{k}/" for k in cfg.freq_sources)
    return [t for t in topics if t.startswith(prefixes) and "/" not in t.split("/", 2)[2]]


def _freq_series(log: Path, cfg: AnalysisConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time (s), lowest and highest frequency over the selected channels at every logged instant."""
    topics = _freq_topics((c.topic for c in summarize(log).channels if c.message_count), cfg)
    if not topics:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    return _freq_from(iter_messages(log, topics), cfg)


def _freq_from(msgs: Iterable[LogMessage], cfg: AnalysisConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    lo: dict[int, float] = {}
    hi: dict[int, float] = {}
    bus = f"{cfg.grid}/bus/"
    for m in msgs:
        d = m.data
        f = d.get("f_hz") if isinstance(d, dict) else None
        if not isinstance(f, int | float) or not math.isfinite(f):
            continue
        if m.topic.startswith(bus) and float(d.get("v_pu", 1.0)) < _V_ENERGISED_PU:
            continue
        t = m.log_time_ns
        lo[t] = min(lo.get(t, math.inf), f)
        hi[t] = max(hi.get(t, -math.inf), f)
    ts = np.array(sorted(lo), dtype=np.int64)
    return ts / SECOND, np.array([lo[t] for t in ts]), np.array([hi[t] for t in ts])


def _longest_run(mask: np.ndarray, dt: float) -> float:
    best = cur = 0
    for x in mask:
        cur = cur + 1 if x else 0
        best = max(best, cur)
    return best * dt


def frequency_metrics(t: np.ndarray, f_lo: np.ndarray, f_hi: np.ndarray, cfg: AnalysisConfig) -> dict[str, Any]:
    """Extremes and violation times of a sampled frequency envelope (each sample stands for one step)."""
    if t.size == 0:
        return {"freq_min_hz": None, "freq_max_hz": None, "band_hz": list(cfg.band_hz), "band_violation_s": None,
                "band_violation_tol_s": None,
                "uf2_violation_s": None, "uf2_longest_s": None, "freq_final_hz": None}
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    after = t >= cfg.first_event_s
    out_band = after & ((f_lo < cfg.band_hz[0]) | (f_hi > cfg.band_hz[1]))
    below = f_lo < cfg.uf2_hz
    i_min, i_max = int(np.argmin(f_lo)), int(np.argmax(f_hi))
    return {
        "freq_min_hz": round(float(f_lo[i_min]), 4),
        "freq_min_t_s": round(float(t[i_min]), 3),
        "freq_max_hz": round(float(f_hi[i_max]), 4),
        "freq_max_t_s": round(float(t[i_max]), 3),
        "freq_final_hz": round(float(0.5 * (f_lo[-1] + f_hi[-1])), 4),
        "band_hz": list(cfg.band_hz),
        "band_violation_s": round(float(out_band.sum()) * dt, 4),
        "band_violation_above_s": round(float((after & (f_hi > cfg.band_hz[1])).sum()) * dt, 4),
        "band_violation_below_s": round(float((after & (f_lo < cfg.band_hz[0])).sum()) * dt, 4),
        "band_tol_hz": cfg.tol_hz,
        "band_violation_tol_s": round(float((after & ((f_lo < cfg.band_hz[0] - cfg.tol_hz)
                                                      | (f_hi > cfg.band_hz[1] + cfg.tol_hz))).sum()) * dt, 4),
        "uf2_hz": cfg.uf2_hz,
        "uf2_violation_s": round(float(below.sum()) * dt, 4),
        "uf2_longest_s": round(_longest_run(below, dt), 4),
    }


def _events(log: Path, grid: str) -> tuple[list[dict[str, Any]], bool, float | None, str | None]:
    topics = [f"{grid}/events/trip", f"{grid}/events/collapse"]
    present = {c.topic for c in summarize(log).channels if c.message_count}
    return _events_from(iter_messages(log, [t for t in topics if t in present]))


def _events_from(msgs: Iterable[LogMessage]) -> tuple[list[dict[str, Any]], bool, float | None, str | None]:
    trips: list[dict[str, Any]] = []
    collapse_t: float | None = None
    reason: str | None = None
    for m in msgs:
        d = m.data
        if m.topic.endswith("/trip"):
            trips.append({"name": d["device"], "t_s": round(float(d["t_s"]), 4), "reason": d["reason"]})
        elif collapse_t is None:
            collapse_t, reason = round(float(d["t_s"]), 4), str(d["reason"])
    return trips, collapse_t is not None, collapse_t, reason


def analyse(log_path: Path, scenario: Any, *, figure: bool = True) -> dict[str, Any]:
    """Summary metrics of one recorded run (keys listed in the module docstring) and its figure."""
    log = Path(log_path)
    cfg = AnalysisConfig.from_meta(scenario.meta.get("analysis"))
    title = f"{scenario.name} ({log.parent.name})"
    png = log.parent / "figure.png"
    if figure:
        from .plotting import draw_loaded, load_run

        if cfg.grid == "grid":  # (the figure loads grid/gfm|diesel|bus|events/*: all the metrics need)
            run = load_run(log)  # one pass over the log for the metrics and the figure (reading it dominates)
            t, lo, hi = _freq_from(_merged(run.topics, _freq_topics(run.topics, cfg)), cfg)
            out = frequency_metrics(t, lo, hi, cfg)
            events = [m for k, v in run.topics.items() if k.startswith(f"{cfg.grid}/events/") for m in v]
            trips, collapsed, collapse_t, reason = _events_from(sorted(events, key=lambda m: m.log_time_ns))
            out.update(gfl_trips=trips, collapsed=collapsed, collapse_t_s=collapse_t, collapse_reason=reason)
            draw_loaded(run, png, band_hz=cfg.band_hz, uf2_hz=cfg.uf2_hz, title=title)
            out["figure"] = str(png)
            return out
    t, lo, hi = _freq_series(log, cfg)
    out = frequency_metrics(t, lo, hi, cfg)
    trips, collapsed, collapse_t, reason = _events(log, cfg.grid)
    out.update(gfl_trips=trips, collapsed=collapsed, collapse_t_s=collapse_t, collapse_reason=reason)
    if figure:
        from .plotting import plot_run

        plot_run(log, png, band_hz=cfg.band_hz, uf2_hz=cfg.uf2_hz, title=title)
        out["figure"] = str(png)
    return out


def _merged(by_topic: dict[str, list[LogMessage]], topics: list[str]) -> list[LogMessage]:
    """The messages of ``topics`` in log-time order (stable: per-topic order within one time)."""
    return sorted((m for t in topics for m in by_topic[t]), key=lambda m: m.log_time_ns)


# ------------------------------------------------------------------------------------------- comparison


def compare_runs(path: Path, out: Path | None, sets: list[str], *, seed: int | None, quiet: bool) -> int:
    """Run the scenario with and without DAC into ``<out>/dac`` and ``<out>/nodac``; draw both in one figure."""
    from .plotting import plot_compare
    from .session import prepare, run_scenario

    scenario, _ = prepare(path, sets, seed=seed)
    base = out or Path("runs") / f"{scenario.name}-compare"
    summaries: dict[str, dict[str, Any]] = {}
    for label, no_dac in (("dac", False), ("nodac", True)):
        res, summary = run_scenario(path, base / label, sets, seed=seed, no_dac=no_dac, progress=not quiet)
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


# ----------------------------------------------------------------------------------------------- sweeps


@dataclass(frozen=True, slots=True)
class SweepSpec:
    """One swept parameter: dotted path into the scenario and its values (start..stop inclusive)."""

    path: str
    values: tuple[float, ...]

    @property
    def column(self) -> str:
        """CSV column name: ``rating_kva`` for a rating, else the last path component."""
        return self.path.rsplit(".", 1)[-1]


def parse_sweep(text: str) -> SweepSpec:
    """``dotted.path=start:stop:step`` (stop included when it lies on the grid) -> `SweepSpec`."""
    from .errors import ScenarioError

    path, eq, rng = text.partition("=")
    parts = rng.split(":")
    if not eq or not path or len(parts) != 3:
        raise ScenarioError(f"--param {text!r}: write dotted.path=start:stop:step, e.g. "
                            "federates.grid.params.gfm.gfm2.rating_kva=55:85:5")
    try:
        start, stop, step = (float(p) for p in parts)
    except ValueError:
        raise ScenarioError(f"--param {text!r}: start, stop and step must be numbers") from None
    if not step > 0 or stop < start:
        raise ScenarioError(f"--param {text!r}: need step > 0 and stop >= start")
    n = math.floor((stop - start) / step + 1e-9) + 1
    values = tuple(round(start + i * step, 10) for i in range(n))
    return SweepSpec(path, values)


def _fmt(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else repr(v)


def run_sweep(
    path: Path,
    spec: SweepSpec,
    out: Path,
    sets: Sequence[str] = (),
    *,
    jobs: int = 1,
    dac_cases: Iterable[bool] = (True, False),
    seed: int | None = None,
    retries: int = 1,
    resume: bool = False,
) -> Path:
    """One run per (value, dac) in a thread pool of ``jobs`` launches; writes ``sweep.csv`` and ``sweep.png``.

    Each run has its own run id and folder ``<out>/<column>=<value>-{dac,nodac}``; a failed run is retried
    ``retries`` times; ``resume`` keeps runs whose ``summary.json`` says ok. Failed runs go to
    ``sweep_failed.csv`` and raise `SimulationError` after the CSV and plot of the others are written.
    Returns the CSV path.
    """
    from .plotting import plot_sweep
    from .session import run_scenario

    out.mkdir(parents=True, exist_ok=True)
    cases = [(v, d) for v in spec.values for d in dac_cases]

    def one(case: tuple[float, bool]) -> dict[str, Any]:
        value, dac = case
        folder = out / f"{spec.column}={_fmt(value)}-{'dac' if dac else 'nodac'}"
        done = folder / "summary.json"
        if resume and done.exists() and json.loads(done.read_text()).get("ok"):
            return {spec.column: value, "dac": dac, **json.loads(done.read_text())}
        for _ in range(1 + retries):  # runs are deterministic: a retry only repeats a failed start-up
            res, summary = run_scenario(path, folder, [*sets, f"{spec.path}={_fmt(value)}"], seed=seed,
                                        no_dac=not dac, progress=False, cpu_pinning=jobs == 1)
            if res.ok:
                break
        return {spec.column: value, "dac": dac, "ok": res.ok, **summary}

    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        rows = list(pool.map(one, cases))
    metric_cols = ["uf2_violation_s", "collapsed", "collapse_t_s", "freq_min_hz", "freq_max_hz",
                   "band_violation_s", "uf2_longest_s", "n_gfl_trips", "ok", "wall_s"]
    csv_path = out / "sweep.csv"
    failed = [r for r in rows if not r["ok"]]
    for name, subset in (("sweep.csv", [r for r in rows if r["ok"]]), ("sweep_failed.csv", failed)):
        if name == "sweep_failed.csv" and not subset:
            (out / name).unlink(missing_ok=True)
            continue
        with (out / name).open("w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow([spec.column, "dac", *metric_cols, "failure"])
            for r in subset:
                r["n_gfl_trips"] = len(r.get("gfl_trips") or [])
                w.writerow([_fmt(r[spec.column]), str(r["dac"]).lower(),
                            *[_cell(r.get(c)) for c in metric_cols], _cell(r.get("failure"))])
    if spec.column == "rating_kva" and len(failed) < len(rows):
        plot_sweep(csv_path, out / "sweep.png", title="GFM rating sweep (black start, Fig. 9)")
    if failed:
        from .errors import SimulationError

        raise SimulationError(f"{len(failed)} of {len(rows)} sweep runs failed (listed in {out / 'sweep_failed.csv'}"
                              f"; the others are in {csv_path})")
    return csv_path


def _cell(v: Any) -> str:
    if isinstance(v, bool):
        return str(v).lower()
    return "" if v is None else str(v)


# ------------------------------------------------------------------------------- in-process physics check


def simulate_inprocess(doc: dict[str, Any], *, dac: bool, p_meas: str = "filtered") -> dict[str, Any]:
    """Step the scenario's grid (`grid.sim.GridSim`) with its DAC agents in the same process, no bus.

    For scenarios whose only controllers are DAC agents with a constant P* (IV-B, IV-C). Each step the DAC
    sees the previous step's outputs (the one-step delay of the bus). ``p_meas`` chooses the P_inv it gets:
    ``"filtered"`` (the droop's filtered p, what the DAC algebra assumes and `GfmMeasurement.p_pu`
    documents) or ``"published"`` (`GridOutputs.p_pu`, the unfiltered terminal power the grid federate
    publishes today). Returns `frequency_metrics` of the sources plus trips and collapse.
    """
    from dac import DacController
    from grid.sim import GridInputs

    from .apps.dac_agent import DacAgentParams
    from .apps.grid_app import GridApp, GridParams
    from .timing import parse_duration

    if p_meas not in ("filtered", "published"):
        raise ValueError(f"p_meas must be 'filtered' or 'published', got {p_meas!r}")
    feds = doc["federates"]
    sim = GridApp._build(GridParams.model_validate(feds["grid"]["params"]), parse_duration(feds["grid"].get(
        "period", "1ms")))
    agents = []
    for f in feds.values():
        if f.get("kind") == "dac" and f.get("enabled", True):
            p = DacAgentParams.model_validate(f.get("params", {}))
            if p.pstar_key is not None:
                raise ValueError("simulate_inprocess: DAC agents with a P* source need the bus (cosim run)")
            agents.append((p.gfm, sim.gfm.names.index(p.gfm), DacController(p.dac), p.p_star0))
    cfg = AnalysisConfig.from_meta((doc.get("meta") or {}).get("analysis"))
    kinds = [i for i, k in enumerate(sim.outputs.kinds) if k in cfg.freq_sources]
    stop, dt = parse_duration(doc["stop_time"]), sim.dt_ns
    n = stop // dt
    t_s, lo, hi = np.zeros(n), np.zeros(n), np.zeros(n)
    out, trips, k = sim.outputs, [], 0
    for k in range(n):
        ps = {}
        for name, i_bank, ctl, p_star in agents:
            i = out.index(name)
            p_inv = float(sim.gfm.filt[0][i_bank]) if p_meas == "filtered" else float(out.p_pu[i])
            ps[name] = ctl.step(float(out.f_hz[i]), p_inv, float(out.q_pu[i]), p_star).p_set if dac else p_star
        out = sim.step((k + 1) * dt, GridInputs(pset_pu=ps))
        trips += [{"name": tr.device, "t_s": round(tr.t_s, 4), "reason": tr.reason} for tr in out.trips]
        if out.collapsed:
            break
        f = out.f_hz[kinds]
        t_s[k], lo[k], hi[k] = (k + 1) * dt / SECOND, f.min(), f.max()
    m = k + (0 if out.collapsed else 1)
    res = frequency_metrics(t_s[:m], lo[:m], hi[:m], cfg)
    res.update(gfl_trips=trips, collapsed=bool(out.collapsed),
               collapse_t_s=None if out.collapse_t_ns is None else out.collapse_t_ns / SECOND)
    return res


# ----------------------------------------------------------------------------------------------- report

_INPROCESS = ("transients", "black_start")  # only DAC agents with a constant P*: no bus needed
_PAPER: dict[str, tuple[str, str]] = {
    "transients": ("IV-B", "Without DAC the frequency settles above 60.1 Hz after islanding and near 59.8 Hz after "
                   "the Region 4 pick-up; with DAC it stays within 59.9-60.1 Hz."),
    "black_start": ("IV-C", "Without DAC all 3 GFLs trip (below 56.5 Hz for 160 ms) and the system collapses; "
                    "with DAC no GFL trips."),
    "cyber_attack": ("IV-D", "Without DAC the masked set-points push the frequency out of the band (2-12 s) and "
                     "GFM#1 goes to 0 pu; with DAC the frequency stays within the band."),
}


def _ours(s: dict[str, Any]) -> str:
    if not s.get("ok", True):
        return f"run failed: {s.get('failure')}"
    trips = s.get("gfl_trips") or []
    names = sorted({t["name"] for t in trips})
    return (f"f {s.get('freq_min_hz')}-{s.get('freq_max_hz')} Hz (final {s.get('freq_final_hz')}), "
            f"outside band {s.get('band_violation_s')} s (above {s.get('band_violation_above_s')}, below "
            f"{s.get('band_violation_below_s')}; more than {s.get('band_tol_hz')} Hz outside: "
            f"{s.get('band_violation_tol_s')} s), below 56.5 Hz {s.get('uf2_violation_s')} s, "
            f"GFL trips {len(trips)}{' ' + ','.join(names) if names else ''}, "
            f"collapsed {'yes at ' + str(s.get('collapse_t_s')) + ' s' if s.get('collapsed') else 'no'}")


def report(
    scenarios_dir: Path, docs_dir: Path, runs_dir: Path, *, names: Sequence[str] = tuple(_PAPER),
    sweep: bool = False, jobs: int = 1, reuse: bool = False, inprocess: bool = True,
) -> Path:
    """Run every paper scenario with and without DAC (and the sweep if asked); write ``docs/results.md``."""
    import shutil

    from .session import run_scenario

    fig_dir = docs_dir / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    import yaml

    rows: list[str] = []
    inproc_rows: list[str] = []
    figures: list[str] = []
    for name in names:
        path = scenarios_dir / f"{name}.yaml"
        res: dict[str, dict[str, Any]] = {}
        for label, no_dac in (("dac", False), ("nodac", True)):
            done = runs_dir / name / label / "summary.json"
            if reuse and done.exists() and json.loads(done.read_text()).get("ok"):
                from .session import prepare

                res[label] = json.loads(done.read_text())  # re-analysed: metrics may be newer than the run
                res[label].update(analyse(done.parent / "run.mcap", prepare(path, [], no_dac=no_dac)[0]))
                done.write_text(json.dumps(res[label], indent=2))
            else:
                _, res[label] = run_scenario(path, runs_dir / name / label, [], no_dac=no_dac, progress=False)
        from .plotting import plot_compare

        cfg = AnalysisConfig.from_meta(_meta(path))
        png = fig_dir / f"{name}_compare.png"
        logs = [runs_dir / name / label / "run.mcap" for label in ("dac", "nodac")]
        if all(p.exists() for p in logs):
            plot_compare(logs[0], logs[1], png, band_hz=cfg.band_hz, uf2_hz=cfg.uf2_hz,
                         title=f"{name}: with and without DAC")
            figures.append(f"![{name}](figures/{png.name})")
        sec, claim = _PAPER.get(name, ("", ""))
        rows.append(f"| {sec} `{name}` | {claim} | **without DAC:** {_ours(res['nodac'])}<br>**with DAC:** "
                    f"{_ours(res['dac'])} | {res['dac'].get('wall_s')} / {res['nodac'].get('wall_s')} |")
        (runs_dir / name / "summaries.json").write_text(json.dumps(res, indent=2))
        if inprocess and name in _INPROCESS:
            doc = yaml.safe_load(path.read_text(encoding="utf-8"))
            ip = {label: simulate_inprocess(doc, dac=d) for label, d in (("dac", True), ("nodac", False))}
            (runs_dir / name / "inprocess.json").write_text(json.dumps(ip, indent=2))
            inproc_rows.append(f"| {sec} `{name}` | **without DAC:** {_ours(ip['nodac'])}<br>**with DAC (filtered "
                               f"P):** {_ours(ip['dac'])} |")
    sweep_txt = ""
    if sweep:
        spec_path = scenarios_dir / "inverter_size_sweep.yaml"
        m = _meta(spec_path, key="sweep")
        spec = parse_sweep(f"{m['param']}={m['start']}:{m['stop']}:{m['step']}")
        csv_path = runs_dir / "sweep" / "sweep.csv"
        if not (reuse and csv_path.exists()):
            csv_path = run_sweep(spec_path, spec, runs_dir / "sweep", jobs=jobs)
        shutil.copy(csv_path, fig_dir / "sweep.csv")
        shutil.copy(csv_path.parent / "sweep.png", fig_dir / "sweep.png")
        sweep_txt = _csv_table(fig_dir / "sweep.csv") + "\n![sweep](figures/sweep.png)\n"
    generated = (
        "| case | paper | ours | wall s (DAC / no DAC) |\n|---|---|---|---|\n" + "\n".join(rows) + "\n\n"
        + "\n\n".join(figures) + "\n"
    )
    if inproc_rows:
        generated += ("\nIn-process check (`simulate_inprocess`: same grid, DAC agents stepped in the same process "
                      "with the droop's *filtered* P as P_inv; no bus):\n\n| case | ours, in-process |\n|---|---|\n"
                      + "\n".join(inproc_rows) + "\n")
    out = docs_dir / "results.md"
    text = out.read_text(encoding="utf-8") if out.exists() else f"# Results\n\n{_BEGIN}\n{_END}\n"
    text = _splice(text, _BEGIN, _END, generated)
    if sweep_txt:
        text = _splice(text, _SWEEP_BEGIN, _SWEEP_END, sweep_txt)
    out.write_text(text, encoding="utf-8")
    return out


_BEGIN, _END = "<!-- results:begin (generated) -->", "<!-- results:end -->"
_SWEEP_BEGIN, _SWEEP_END = "<!-- sweep:begin (generated) -->", "<!-- sweep:end -->"


def _splice(text: str, begin: str, end: str, body: str) -> str:
    """Replace what lies between the two markers (appending them if absent); the rest is hand-written."""
    if begin not in text or end not in text:
        text = text.rstrip("\n") + f"\n\n{begin}\n{end}\n"
    head, _, rest = text.partition(begin)
    _, _, tail = rest.partition(end)
    return f"{head}{begin}\n{body.strip()}\n{end}{tail}"


def _meta(path: Path, key: str = "analysis") -> dict[str, Any]:
    import yaml

    return dict((yaml.safe_load(path.read_text(encoding="utf-8")).get("meta") or {}).get(key) or {})


def _csv_table(path: Path) -> str:
    with path.open(newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    keep = [i for i, c in enumerate(rows[0]) if c in
            ("rating_kva", "dac", "uf2_violation_s", "uf2_longest_s", "n_gfl_trips", "collapsed", "freq_min_hz")]
    lines = ["| " + " | ".join(rows[0][i] for i in keep) + " |", "|" + "---|" * len(keep)]
    lines += ["| " + " | ".join(r[i] for i in keep) + " |" for r in rows[1:]]
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m federates.analysis report [--sweep] [--jobs J] [--runs DIR]``."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m federates.analysis")
    sub = ap.add_subparsers(dest="cmd", required=True)
    rp = sub.add_parser("report", help="run the paper scenarios and regenerate docs/results.md")
    rp.add_argument("--sweep", action="store_true", help="also run the Fig. 9 inverter-size sweep")
    rp.add_argument("--jobs", type=int, default=1, help="parallel runs in the sweep")
    rp.add_argument("--runs", type=Path, default=Path("runs/report"), help="where the runs go")
    rp.add_argument("--reuse", action="store_true", help="keep runs whose summary.json exists (redraw only)")
    rp.add_argument("--no-inprocess", action="store_true", help="skip the in-process filtered-P check")
    rp.add_argument("--only", nargs="*", default=list(_PAPER), help="scenario names to run")
    root = Path(__file__).resolve().parents[1]
    rp.add_argument("--root", type=Path, default=root, help="project root (scenarios/, docs/)")
    a = ap.parse_args(argv)
    out = report(a.root / "scenarios", a.root / "docs", a.runs, names=a.only, sweep=a.sweep, jobs=a.jobs,
                 reuse=a.reuse, inprocess=not a.no_inprocess)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
