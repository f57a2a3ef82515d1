"""Summary metrics of a recorded run: the log is the source of truth, every number is computed from ``run.mcap``.

`analyse` (called by ``cosim run`` when the scenario has ``meta.analysis``): frequency extremes, time outside the
safe band after the first event, time below the IEEE 1547-2018 UF2 threshold, GFL trips, collapse, and the
paper-style figure of the run. Comparisons and sweeps are in `federates.study.experiments`, the results report in
`federates.study.report`.

"System frequency" is the set of frequency channels selected by ``meta.analysis.freq_sources`` (``gfm``,
``diesel``, ``bus``): at each logged instant the lowest and highest of them are compared with the band, so a
violation anywhere in the energised network counts. Bus channels of a de-energised bus (|V| < 0.5 pu, e.g.
Region 4 before its pick-up) are left out: their frequency is undefined.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from federates.engine.timing import SECOND
from federates.recording.mcaplog import LogMessage, iter_messages, summarize

__all__ = ["AnalysisConfig", "analyse", "channel_metrics", "frequency_metrics", "outcome_line"]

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


def _events(log: Path, grid: str) -> dict[str, Any]:
    topics = [f"{grid}/events/trip", f"{grid}/events/collapse"]
    present = {c.topic for c in summarize(log).channels if c.message_count}
    return _events_from(iter_messages(log, [t for t in topics if t in present]))


def _events_from(msgs: Iterable[LogMessage]) -> dict[str, Any]:
    """``gfl_trips``, ``dg_trips`` (diesels and GFMs), ``collapsed``, ``collapse_t_s``, ``collapse_cause`` and
    ``collapse_reason`` from the grid's ``events/trip`` and ``events/collapse`` messages (the first collapse)."""
    gfl: list[dict[str, Any]] = []
    dg: list[dict[str, Any]] = []
    collapse: dict[str, Any] = {"collapsed": False, "collapse_t_s": None, "collapse_cause": None,
                                "collapse_reason": None}
    for m in msgs:
        d = m.data
        if m.topic.endswith("/trip"):
            for e in d.get("trips", [d]):  # (a message of one TripEvent, or without a kind: a GFL trip)
                rec = {"name": e["device"], "t_s": round(float(e["t_s"]), 4), "reason": e["reason"]}
                kind = e.get("kind", "gfl")
                if kind == "gfl":
                    gfl.append(rec)
                else:
                    dg.append({**rec, "kind": kind})
        elif m.topic.endswith("/collapse") and not collapse["collapsed"]:  # (not events/scheduled)
            collapse = {"collapsed": True, "collapse_t_s": round(float(d["t_s"]), 4),
                        "collapse_cause": d.get("cause"), "collapse_reason": str(d["reason"])}
    return {"gfl_trips": gfl, "dg_trips": dg, **collapse}


def analyse(log_path: Path, scenario: Any, *, figure: bool = True) -> dict[str, Any]:
    """Summary metrics of one recorded run (keys listed in the module docstring) and its figure."""
    log = Path(log_path)
    cfg = AnalysisConfig.from_meta(scenario.meta.get("analysis"))
    title = f"{scenario.name} ({log.parent.name})"
    png = log.parent / "figure.png"
    if figure:
        from federates.study.plotting import draw_loaded, load_run

        if cfg.grid == "grid":  # (the figure loads grid/gfm|diesel|bus|events/*: all the metrics need)
            run = load_run(log)  # one pass over the log for the metrics and the figure (reading it dominates)
            t, lo, hi = _freq_from(_merged(run.topics, _freq_topics(run.topics, cfg)), cfg)
            out = frequency_metrics(t, lo, hi, cfg)
            events = [m for k, v in run.topics.items() if k.startswith(f"{cfg.grid}/events/") for m in v]
            out.update(_events_from(sorted(events, key=lambda m: m.log_time_ns)))
            draw_loaded(run, png, band_hz=cfg.band_hz, uf2_hz=cfg.uf2_hz, title=title)
            out["figure"] = str(png)
            return out
    t, lo, hi = _freq_series(log, cfg)
    out = frequency_metrics(t, lo, hi, cfg)
    out.update(_events(log, cfg.grid))
    if figure:
        from federates.study.plotting import plot_run

        plot_run(log, png, band_hz=cfg.band_hz, uf2_hz=cfg.uf2_hz, title=title)
        out["figure"] = str(png)
    return out


def _merged(by_topic: dict[str, list[LogMessage]], topics: list[str]) -> list[LogMessage]:
    """The messages of ``topics`` in log-time order (stable: per-topic order within one time)."""
    return sorted((m for t in topics for m in by_topic[t]), key=lambda m: m.log_time_ns)


def outcome_line(s: dict[str, Any]) -> str:
    """The run's result in one line, from summary.json's metrics (empty for a scenario without analysis)."""
    if s.get("freq_min_hz") is None:
        return ""
    parts = [f"frequency {s['freq_min_hz']}-{s.get('freq_max_hz')} Hz (nadir at {s.get('freq_min_t_s')} s)"]
    if s.get("band_violation_tol_s") is not None:
        lo, hi = (s.get("band_hz") or [None, None])[:2]
        parts.append(f"outside {lo}-{hi} Hz (by > {s.get('band_tol_hz')} Hz) {s['band_violation_tol_s']} s")
    parts.append(f"below {s.get('uf2_hz')} Hz {s.get('uf2_violation_s')} s")
    gfl = sorted({t["name"] for t in s.get("gfl_trips") or []})
    parts.append(f"GFL trips {len(gfl)}" + (f" ({', '.join(gfl)})" if gfl else ""))
    dg = s.get("dg_trips") or []
    if dg:
        parts.append(f"DG/GFM trips {len(dg)} ({', '.join(str(t['name']) for t in dg)})")
    if s.get("collapsed"):
        parts.append(f"COLLAPSED at {s.get('collapse_t_s')} s: {s.get('collapse_cause')} ({s.get('collapse_reason')})")
    else:
        parts.append("no collapse")
    return "outcome: " + ", ".join(parts)


def channel_metrics(log_path: Path) -> dict[str, float]:
    """``<topic>[.<field>]:min|max|final`` of every numeric field the federates published (the ``@``
    bookkeeping channels aside): the sweep's metrics for a scenario without ``meta.analysis``. A one-field
    channel (``Scalar``, e.g. ``area1/f_hz``) is named by its topic alone."""
    from federates.recording.mcaplog import iter_messages, summarize

    topics = [c.topic for c in summarize(log_path).channels
              if c.message_count and not any(p.startswith("@") for p in c.topic.split("/"))]
    acc: dict[str, list[float]] = {}  # name -> [min, max, final]
    for m in iter_messages(log_path, topics):
        if not isinstance(m.data, dict):
            continue
        nums = {k: float(v) for k, v in m.data.items() if isinstance(v, int | float) and not isinstance(v, bool)
                and not k.endswith("_ns")}
        for k, v in nums.items():
            name = m.topic if len(m.data) == 1 else f"{m.topic}.{k}"
            a = acc.get(name)
            if a is None:
                acc[name] = [v, v, v]
            else:
                a[0], a[1], a[2] = min(a[0], v), max(a[1], v), v
    return {f"{name}:{stat}": round(v, 6) for name, a in sorted(acc.items())
            for stat, v in zip(("min", "max", "final"), a, strict=True)}
