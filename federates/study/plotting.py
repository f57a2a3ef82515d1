"""Paper-style figures of recorded runs (``cosim plot``), readable without editing: titles, units, legends.

Panels are chosen by the topics a log contains (topic = ``<federate>/<name>``):

(a) frequency of every ``grid/gfm/*``, ``grid/diesel/*`` and ``grid/bus/*`` channel, one colour per source
    family. The axis spans the data and the safe band (shaded); the UF2 trip threshold (IEEE 1547-2018: 56.5 Hz
    for 0.16 s) is a line when it lies near the data, else a note on the panel saying how far below it is (an
    axis stretched down to it would flatten a 0.2 Hz band into a hairline);
(b) GFM active power ``p_pu`` with the secondary's set-point ``secondary/pset/<gfm>`` and the DAC agent's output
    ``dac-<gfm>/pset``, labelled "from DAC" only when the recorded scenario has that agent enabled (a disabled
    agent passes P* through), or, without a DAC channel, the set-point the inverter reports applying;
(c) GFL active power with trip markers (``grid/events/trip``, else ``tripped`` transitions), in kW with the
    GFL total when the channels carry their rating (`RATING_KEY` in the channel metadata);
(d) attacked vs original set-points (``attacker/record``, else ``attacker/pset/<gfm>`` against the secondary).

A log with none of these channels gets generic panels instead, one per quantity, chosen from the channels'
JSON schemas: every numeric field; a one-field channel (``Scalar``) is the quantity its topic names, with the
unit from its schema's description, so ``area1/f_hz`` and ``area2/f_hz`` share a panel.

Events are vertical lines across every panel, labelled on the top one: the switching and re-dispatch events of
the recorded scenario (the ``events`` of its grid federate, by their notes), the attacker's window (shaded),
any other ``*/events/*`` channel, and the collapse (``grid/events/collapse``). Several runs overlaid
(`plot_compare` is the paper's with/without-DAC figure) share colours, a colour being a device or a source
family, and differ by line style: first run solid, second dashed, keyed in every legend. The file format
follows the suffix: .png (150 dpi), .svg or .pdf (vector). Figures are drawn on a bare
`matplotlib.figure.Figure` with the Agg canvas: no pyplot state, no display needed.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure
from matplotlib.gridspec import GridSpec
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.transforms import blended_transform_factory

from federates.recording.mcaplog import LogMessage, channel_schemas, iter_messages, summarize

__all__ = [
    "DEFAULT_BAND_HZ",
    "FORMATS",
    "RATING_KEY",
    "UF2_HZ",
    "PlotError",
    "PlotResult",
    "plot_compare",
    "plot_run",
    "plot_sweep",
]

PathLike = str | os.PathLike[str]

DEFAULT_BAND_HZ = (59.9, 60.1)
"""Safe frequency limits of the paper's Section IV case study; pass the scenario's own limits."""
RATING_KEY = "rating_kva"
"""Channel-metadata key for a device's rating in kVA; with it on every ``grid/gfl/*`` channel, panel (c) is
drawn in kW with the GFL total (the paper's figure), else per device in pu."""
UF2_HZ = 56.5
"""IEEE 1547-2018 UF2 must-trip threshold (0.16 s), the GFL ride-through limit in the paper."""
FORMATS = ("png", "svg", "pdf")
"""File formats a figure is written in, chosen by the output's suffix."""

_RUN_BASES = ("#1f4e9c", "#c0392b", "#2e8b57", "#8e44ad", "#b8860b")  # sweep policies
_RUN_LINESTYLES = ("-", (0, (5, 2)), (0, (1, 1.5)), "-.")  # one per overlaid run: solid, dashed, dotted, ...
_RUN_LS_NAMES = ("solid", "dashed", "dotted", "dash-dot")
_FAMILY_COLORS = {"GFM": "#1f77b4", "diesel": "#d95f02", "bus": "#7f7f7f"}  # frequency panel: one per family
_DEVICE_COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf")
_EVENT_COLOR = "#555555"
_COLLAPSE_COLOR = "#b00000"
_DPI = 150
_MAX_GENERIC_PANELS = 6


class PlotError(ValueError):
    """A figure cannot be drawn from the given input; the message says what was expected."""


@dataclass(frozen=True, slots=True)
class PlotResult:
    """What was drawn: the file, its axes count, panels (top down), runs, title, each panel's legend and the
    event labels written on the top panel."""

    path: Path
    n_axes: int
    panels: tuple[str, ...]
    runs: tuple[str, ...] = field(default=())
    title: str = ""
    legends: tuple[tuple[str, ...], ...] = field(default=())
    events: tuple[str, ...] = field(default=())
    ylims: tuple[tuple[float, float], ...] = field(default=())


# ----------------------------------------------------------------------------------------------- loading


@dataclass(slots=True)
class _Run:
    label: str
    finalized: bool
    topics: dict[str, list[LogMessage]]
    channel_metadata: dict[str, Mapping[str, str]]
    scenario: dict[str, Any] = field(default_factory=dict)  # the resolved scenario the recorder stored
    schemas: dict[str, tuple[str, dict[str, Any]]] = field(default_factory=dict)

    def rating_kva(self, topic: str) -> float | None:
        """The device rating recorded in the channel metadata (key `RATING_KEY`), if any."""
        text = self.channel_metadata.get(topic, {}).get(RATING_KEY)
        if text is None:
            return None
        try:
            value = float(text)
        except ValueError:
            value = float("nan")
        if not value > 0:
            raise PlotError(
                f"{self.label}: channel {topic} has {RATING_KEY}={text!r}; record the rating as kVA > 0"
            )
        return value

    def named(self, prefix: str) -> dict[str, list[LogMessage]]:
        """Channels ``<prefix><name>`` (name without further slashes), by name."""
        out = {}
        for topic, msgs in self.topics.items():
            name = topic.removeprefix(prefix)
            if name != topic and name and "/" not in name:
                out[name] = msgs
        return out

    def dac_outputs(self) -> dict[str, list[LogMessage]]:
        out = {}
        for topic, msgs in self.topics.items():
            federate, _, name = topic.partition("/")
            if federate.startswith("dac-") and name == "pset":
                out[federate.removeprefix("dac-")] = msgs
        return out

    def federates(self, kind: str) -> list[tuple[str, dict[str, Any]]]:
        """(name, params) of the recorded scenario's enabled federates of ``kind``."""
        feds = self.scenario.get("federates") or {}
        return [(n, f.get("params") or {}) for n, f in feds.items()
                if isinstance(f, dict) and f.get("kind") == kind and f.get("enabled", True)]

    def dac_enabled(self, federate: str) -> bool | None:
        """Whether the DAC agent ``federate`` acted (False: it passed P* through); None if the log does not say."""
        f = (self.scenario.get("federates") or {}).get(federate)
        if not isinstance(f, dict):
            return None
        return bool((f.get("params") or {}).get("enabled", True))


_PREFIXES = (
    "grid/gfm/", "grid/gfl/", "grid/diesel/", "grid/bus/", "grid/events/", "secondary/pset/", "attacker/",
)  # fmt: skip


def _plottable(topic: str) -> bool:
    return topic.startswith(_PREFIXES) or (topic.startswith("dac-") and topic.endswith("/pset"))


def _generic(topic: str) -> bool:
    """A channel of a federate's own data (not the ``@time``/``@msg``/``@security`` bookkeeping)."""
    return not any(part.startswith("@") for part in topic.split("/"))


def _load(path: Path, label: str) -> _Run:
    summary = summarize(path)
    with_messages = [c.topic for c in summary.channels if c.message_count]
    topics = [t for t in with_messages if _plottable(t)]
    schemas: dict[str, tuple[str, dict[str, Any]]] = {}
    if not any(not t.startswith("grid/events/") for t in topics):  # none of the paper's panels: generic ones
        topics = [t for t in with_messages if _generic(t)]
        schemas = channel_schemas(path)
    by_topic: dict[str, list[LogMessage]] = {t: [] for t in topics}
    if topics:
        for msg in iter_messages(path, topics):
            by_topic[msg.topic].append(msg)
    scenario: dict[str, Any] = {}
    for record in summary.metadata:
        if record.name == "scenario" and "resolved_json" in record.data:
            try:
                scenario = json.loads(record.data["resolved_json"])
            except ValueError:
                scenario = {}
    return _Run(label, summary.finalized, by_topic, {c.topic: c.metadata for c in summary.channels},
                scenario if isinstance(scenario, dict) else {}, schemas)


def load_run(path: PathLike, label: str | None = None) -> _Run:
    """Read the plottable channels of one log once (`draw_loaded` draws it; analysis reuses the messages)."""
    p = Path(path)
    return _load(p, label if label is not None else (p.stem if p.stem != "run" else p.parent.name or p.stem))


def draw_loaded(
    run: _Run, out: PathLike, *, band_hz: tuple[float, float] = DEFAULT_BAND_HZ, uf2_hz: float = UF2_HZ,
    title: str | None = None,
) -> PlotResult:
    """`plot_run` for a log already read with `load_run`."""
    return _draw_runs([run], out, band_hz=band_hz, uf2_hz=uf2_hz, title=title)


def _series(msgs: Sequence[LogMessage], name: str) -> tuple[np.ndarray, np.ndarray]:
    """Time (s) and values of one field; missing or null values become NaN (gaps in the line)."""
    t = np.fromiter((m.log_time_ns for m in msgs), dtype=np.int64, count=len(msgs)) / 1e9
    y = np.array([_number(m.data.get(name) if isinstance(m.data, dict) else None) for m in msgs], dtype=float)
    return t, y


def _number(v: Any) -> float:
    return float(v) if isinstance(v, int | float) else np.nan


# ----------------------------------------------------------------------------------------------- styling


def _mix(color: Any, towards: str, amount: float) -> tuple[float, float, float]:
    """``color`` moved ``amount`` (0..1) of the way towards ``towards`` (a lighter or darker tone of it)."""
    a, b = np.array(to_rgb(color)), np.array(to_rgb(towards))
    r, g, bl = a + (b - a) * amount
    return (float(r), float(g), float(bl))


class _Legend:
    """One panel's legend: an entry per label (the first line drawn with it), in drawing order."""

    def __init__(self) -> None:
        self.handles: dict[str, Any] = {}

    def add(self, label: str, handle: Any) -> None:
        if label and not label.startswith("_"):
            self.handles.setdefault(label, handle)


class _Style:
    """A colour per device (or per source family), a line style per overlaid run."""

    def __init__(self, runs: Sequence[_Run]) -> None:
        self.runs = runs
        self.n_runs = len(runs)
        self.devices: dict[str, int] = {}

    def device(self, name: str) -> tuple[int, tuple[float, float, float]]:
        """A device's index among its family (``"GFL pv1"``: the GFLs) and its colour, in first-seen order;
        the same in every run and panel."""
        k = self.devices.setdefault(name, len(self.devices))
        family = name.split(" ", 1)[0]
        in_family = sorted(v for n, v in self.devices.items() if n.split(" ", 1)[0] == family).index(k)
        return in_family, to_rgb(_DEVICE_COLORS[k % len(_DEVICE_COLORS)])

    def ls(self, run: int) -> Any:
        return _RUN_LINESTYLES[run % len(_RUN_LINESTYLES)] if self.n_runs > 1 else "-"

    def label(self, run: _Run, *parts: str) -> str:
        return " · ".join(([run.label] if self.n_runs > 1 else []) + [p for p in parts if p])

    def plot(self, ax: Axes, legend: _Legend, run: int, t: np.ndarray, y: np.ndarray, *, color: Any, label: str,
             lw: float = 1.3, step: bool = False, zorder: float = 2.0) -> None:
        ls = self.ls(run)
        if step:
            ax.step(t, y, where="post", color=color, ls=ls, lw=lw, zorder=zorder)
        else:
            ax.plot(t, y, color=color, ls=ls, lw=lw, zorder=zorder)
        legend.add(label, Line2D([], [], color=color, ls=ls, lw=max(lw, 1.2)))

    def run_keys(self, legend: _Legend) -> None:
        """With several runs: which line style is which run."""
        if self.n_runs > 1:
            for i, run in enumerate(self.runs):
                legend.add(f"{run.label} ({_RUN_LS_NAMES[i % len(_RUN_LS_NAMES)]})",
                           Line2D([], [], color="black", ls=self.ls(i), lw=1.3))


def _device_lw(k: int) -> float:
    """Later devices are drawn thinner on top of earlier ones, so that coinciding curves stay visible."""
    return max(0.9, 2.2 - 0.6 * k)


# ----------------------------------------------------------------------------------------------- panels


@dataclass(slots=True)
class _Panel:
    key: str
    title: str
    legend: _Legend = field(default_factory=_Legend)
    ylim: tuple[float, float] | None = None


def _draw_frequency(
    ax: Axes, panel: _Panel, runs: Sequence[_Run], style: _Style, band_hz: tuple[float, float], uf2_hz: float
) -> bool:
    values: list[np.ndarray] = []
    for i, run in enumerate(runs):
        for prefix, family in (("grid/gfm/", "GFM"), ("grid/diesel/", "diesel"), ("grid/bus/", "bus")):
            series = [(n, *_series(m, "f_hz")) for n, m in sorted(run.named(prefix).items())]
            series = [(n, t, f) for n, t, f in series if not np.isnan(f).all()]
            names = ", ".join(n for n, _, _ in series)
            for _, t, f in series:  # buses (measured, spiky at switching) thin and beneath the sources
                style.plot(ax, panel.legend, i, t, f, color=_FAMILY_COLORS[family], label=f"{family} {names}",
                           lw=0.9 if family == "bus" else 1.4, zorder=1.5 if family == "bus" else 2.0)
                values.append(f[np.isfinite(f)])
    if not values:
        return False
    lo, hi = band_hz
    ax.axhspan(lo, hi, color="#2ca02c", alpha=0.15, lw=0, zorder=0)
    panel.legend.add(f"safe band {lo:g}–{hi:g} Hz", Patch(color="#2ca02c", alpha=0.15, lw=0))
    data = np.concatenate(values)
    d_lo, d_hi = (float(data.min()), float(data.max())) if data.size else (lo, hi)
    y0, y1 = min(d_lo, lo), max(d_hi, hi)
    span = y1 - y0
    if uf2_hz >= y0 - 0.35 * span:  # near the data: part of the axis
        y0 = min(y0, uf2_hz)
        ax.axhline(uf2_hz, color="black", ls="--", lw=1.0)
        panel.legend.add(f"UF2 trip {uf2_hz:g} Hz (IEEE 1547)", Line2D([], [], color="black", ls="--", lw=1.0))
    else:
        ax.text(0.995, 0.02, f"UF2 trip {uf2_hz:g} Hz (IEEE 1547): off-scale, {d_lo - uf2_hz:.2f} Hz below "
                f"the lowest frequency", transform=ax.transAxes, ha="right", va="bottom", fontsize="x-small",
                color="black", bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.8, "pad": 1.5})
    pad = 0.08 * (y1 - y0)
    panel.ylim = (y0 - pad, y1 + pad)
    ax.set_ylim(*panel.ylim)
    ax.set_ylabel("frequency (Hz)")
    return True


def _draw_gfm(ax: Axes, panel: _Panel, runs: Sequence[_Run], style: _Style) -> bool:
    drawn = False
    for i, run in enumerate(runs):
        meas, secondary, dac = run.named("grid/gfm/"), run.named("secondary/pset/"), run.dac_outputs()
        attacked = any(t.startswith("attacker/") for t in run.topics)
        for name in sorted(set(meas) | set(secondary) | set(dac)):
            k, color = style.device(f"GFM {name}")
            if name in meas:
                t, p = _series(meas[name], "p_pu")
                style.plot(ax, panel.legend, i, t, p, color=color, lw=_device_lw(k), label=f"{name} P output")
                drawn = True
            if name in secondary and not attacked:  # under attack, panel (d) shows P* against the forged one
                t, p = _series(secondary[name], "p_pu")
                style.plot(ax, panel.legend, i, t, p, color=_mix(color, "white", 0.5), lw=1.2, step=True,
                           label=f"{name} P* from secondary")
                drawn = True
            if name in dac:
                t, p = _series(dac[name], "p_pu")
                acted = run.dac_enabled(f"dac-{name}") is not False
                style.plot(ax, panel.legend, i, t, p, color=_mix(color, "black", 0.45), lw=1.0, step=True,
                           label=f"{name} P_set from DAC" if acted else f"{name} P_set, DAC off (= P*)")
                drawn = True
            elif name in meas:
                t, p = _series(meas[name], "pset_pu")
                if not np.isnan(p).all():
                    style.plot(ax, panel.legend, i, t, p, color=_mix(color, "black", 0.45), lw=1.0,
                               label=f"{name} P_set applied")
    if drawn:
        ax.set_ylabel("GFM active power (pu of rating)")
    return drawn


def _trip_times(run: _Run) -> list[tuple[str, float]]:
    """(device, t_s) of each GFL trip: the trip-event channel when recorded, else rising ``tripped`` edges."""
    events = run.topics.get("grid/events/trip", [])
    if events:
        return [(str(e.get("device", "")), _event_time(m, e)) for m in events
                for e in m.data.get("trips", [m.data]) if e.get("kind", "gfl") == "gfl"]
    trips = []
    for name, msgs in run.named("grid/gfl/").items():
        was = False
        for m in msgs:
            now = bool(m.data.get("tripped"))
            if now and not was:
                trips.append((name, m.log_time_ns / 1e9))
            was = now
    return trips


def _event_time(m: LogMessage, data: Any = None) -> float:
    d = m.data if data is None else data
    t = d.get("t_s") if isinstance(d, dict) else None
    return float(t) if isinstance(t, int | float) else m.log_time_ns / 1e9


def _draw_gfl(ax: Axes, panel: _Panel, runs: Sequence[_Run], style: _Style) -> bool:
    """Per-GFL output; in kW with the total when every GFL channel carries its rating, else in pu."""
    ratings = [{n: run.rating_kva(f"grid/gfl/{n}") for n in run.named("grid/gfl/")} for run in runs]
    in_kw = any(ratings) and all(r is not None for rs in ratings for r in rs.values())
    drawn = False
    for i, run in enumerate(runs):
        gfl = {}
        for name, msgs in sorted(run.named("grid/gfl/").items()):
            t, p = _series(msgs, "p_pu")
            gfl[name] = (t, p * (ratings[i][name] or 1.0) if in_kw else p)
            k, color = style.device(f"GFL {name}")
            style.plot(ax, panel.legend, i, *gfl[name], color=color, lw=_device_lw(k), label=f"GFL {name}")
            drawn = True
        if in_kw and len(gfl) > 1:
            t_all = np.unique(np.concatenate([t for t, _ in gfl.values()]))
            total = sum(np.interp(t_all, t, p) for t, p in gfl.values())
            style.plot(ax, panel.legend, i, t_all, np.asarray(total), color="black", lw=1.6, label="GFL total")
        label = style.label(run, "trip (IEEE 1547)")
        for device, t_trip in _trip_times(run):
            if device in gfl:
                t, p = gfl[device]
                y = float(np.interp(t_trip, t, p)) if len(t) else 0.0
                color = style.device(f"GFL {device}")[1]
                ax.plot([t_trip], [y], marker="X" if i == 0 else "P", ms=9, ls="none", mec="black", color=color,
                        zorder=4)
                panel.legend.add(label, Line2D([], [], marker="X" if i == 0 else "P", ms=8, ls="none",
                                               mec="black", color="white"))
            else:
                ax.axvline(t_trip, color="black", ls=style.ls(i), lw=0.9)
                panel.legend.add(label, Line2D([], [], color="black", ls=style.ls(i), lw=0.9))
            drawn = True
    if drawn:
        ax.set_ylabel("GFL active power (kW)" if in_kw else "GFL active power (pu of rating)")
    return drawn


def _draw_attack(ax: Axes, panel: _Panel, runs: Sequence[_Run], style: _Style) -> bool:
    drawn = False
    for i, run in enumerate(runs):
        records = run.topics.get("attacker/record", [])
        by_target: dict[str, list[LogMessage]] = {}
        for m in records:
            by_target.setdefault(str(m.data.get("target", "?")), []).append(m)
        pairs = []
        for target, msgs in sorted(by_target.items()):
            name = target.rsplit("/", 1)[-1]
            pairs.append((name, _series(msgs, "original_pu"), _series(msgs, "forged_pu")))
        if not records:  # no record channel: compare what the attacker forwarded with what the secondary sent
            secondary = run.named("secondary/pset/")
            for name, msgs in sorted(run.named("attacker/pset/").items()):
                original = _series(secondary.get(name, []), "p_pu")
                pairs.append((name, original, _series(msgs, "p_pu")))
        for name, (t0, y0), (t1, y1) in pairs:
            k, color = style.device(f"GFM {name}")
            style.plot(ax, panel.legend, i, t0, y0, color=_mix(color, "white", 0.5), lw=_device_lw(k) + 1.0,
                       step=True, label=f"{name} original P*")
            style.plot(ax, panel.legend, i, t1, y1, color=color, lw=max(0.8, _device_lw(k) - 0.6), step=True,
                       label=f"{name} forged P*")
            drawn = True
    if drawn:
        ax.set_ylabel("set-point (pu of rating)")
    return drawn


_PANELS = {
    "frequency": "Frequency",
    "gfm": "GFM set-points and outputs",
    "gfl": "GFL outputs and trips",
    "attack": "Set-points under attack: original vs forged",
}

_UNITS = {"_hz": "Hz", "_pu": "pu", "_kw": "kW", "_kvar": "kvar", "_kva": "kVA", "_s": "s", "_rad": "rad",
          "_v": "V", "_a": "A", "_deg": "°"}


def _unit_of(name: str) -> str:
    for suffix, unit in _UNITS.items():
        if name.endswith(suffix):
            return unit
    return ""


def _numeric(prop: Mapping[str, Any]) -> bool:
    kinds = [prop.get("type")] + [a.get("type") for a in prop.get("anyOf", []) if isinstance(a, dict)]
    return any(k in ("number", "integer") for k in kinds)


@dataclass(slots=True)
class _Quantity:
    """A generic panel: one quantity (a Scalar topic name, or a field of a schema) over its channels."""

    title: str
    unit: str
    lines: list[tuple[str, str, str]] = field(default_factory=list)  # (label, topic, field) per run's topics


def _quantities(runs: Sequence[_Run]) -> dict[str, _Quantity]:
    """The generic panels of logs without the paper's channels, from the channels' JSON schemas."""
    out: dict[str, _Quantity] = {}
    for run in runs:
        for topic in sorted(run.topics):
            name, props = run.schemas.get(topic, ("", {}))
            fields = {f: p for f, p in (props.get("properties") or {}).items()
                      if isinstance(p, dict) and _numeric(p) and not f.endswith("_ns")}
            federate, _, leaf = topic.rpartition("/")
            if len(fields) == 1:  # a one-value channel: the topic names the quantity (area1/f_hz)
                (fname,) = fields
                desc = str(props.get("description") or "")
                what, _, unit = desc.rpartition(",")
                q = out.setdefault(leaf, _Quantity((what or desc or leaf).strip(), unit.strip() or _unit_of(leaf)))
                line = (federate or leaf, topic, fname)
            else:
                for fname, p in fields.items():
                    key = f"{name}.{fname}"
                    desc = str(p.get("description") or "")
                    q = out.setdefault(key, _Quantity(f"{name}: {p.get('title') or fname}",
                                                      _unit_of(fname) or desc.rpartition(",")[2].strip()))
                    if (topic, topic, fname) not in q.lines:
                        q.lines.append((topic, topic, fname))
                continue
            if line not in q.lines:
                q.lines.append(line)
    hz_first = sorted(out.items(), key=lambda kv: kv[1].unit != "Hz")  # frequency on top, as in the paper
    return dict(hz_first[:_MAX_GENERIC_PANELS])


def _draw_quantity(ax: Axes, panel: _Panel, q: _Quantity, runs: Sequence[_Run], style: _Style) -> bool:
    drawn = False
    for i, run in enumerate(runs):
        for label, topic, fname in q.lines:
            msgs = run.topics.get(topic)
            if not msgs:
                continue
            t, y = _series(msgs, fname)
            if np.isnan(y).all():
                continue
            k, color = style.device(label)
            style.plot(ax, panel.legend, i, t, y, color=color, lw=_device_lw(k), label=label)
            drawn = True
    if drawn:
        ax.set_ylabel(f"{q.title} ({q.unit})" if q.unit else q.title)
    return drawn


# ----------------------------------------------------------------------------------------------- events


@dataclass(frozen=True, slots=True)
class _Event:
    t_s: float
    label: str
    end_s: float | None = None  # a window, shaded, when set


def _duration_s(value: Any) -> float | None:
    from federates.engine.timing import SECOND, parse_duration

    try:
        return parse_duration(value) / SECOND
    except (TypeError, ValueError):
        return None


_SCHEDULES = ("events", "load_steps")  # federate params that list timed changes: [{at: 2s, ...}, ...]


def _scenario_events(run: _Run) -> list[_Event]:
    """The recorded scenario's scheduled events (one per instant, by its notes) and attack windows."""
    at: dict[float, list[str]] = {}
    notes: dict[float, list[str]] = {}
    schedules = []
    for f in (run.scenario.get("federates") or {}).values():
        params = f.get("params") if isinstance(f, dict) and f.get("enabled", True) else None
        for key in _SCHEDULES:
            listed = (params or {}).get(key)
            schedules += listed if isinstance(listed, list) else []
    for e in schedules:
        t = _duration_s(e.get("at")) if isinstance(e, dict) else None
        if t is None:
            continue
        if e.get("note"):
            notes.setdefault(t, []).append(str(e["note"]).split(" - ")[0].strip())
        elif "switch" in e:
            at.setdefault(t, []).append(f"{e['switch']} {'closes' if e.get('closed') else 'opens'}")
        elif "redispatch" in e:
            at.setdefault(t, []).append(f"re-dispatch {e['redispatch']}")
        else:  # (a load step: load_kw 1200)
            at.setdefault(t, []).append(", ".join(f"{k} {v}" for k, v in e.items() if k != "at") or "event")
    events = [_Event(t, "; ".join(dict.fromkeys(notes.get(t) or at.get(t) or []))) for t in sorted({*at, *notes})]
    for _, params in run.federates("attacker"):
        t0, t1 = _duration_s(params.get("start")), _duration_s(params.get("end"))
        if t0 is not None:
            targets = ", ".join(params.get("targets") or [])
            events.append(_Event(t0, f"attack ({params.get('mode', '?')}) on {targets}".strip(), t1))
    return events


def _channel_events(run: _Run) -> list[_Event]:
    """Events recorded on ``*/events/*`` channels other than trips and the collapse (drawn on their own)."""
    out = []
    for topic, msgs in run.topics.items():
        if "/events/" not in topic or topic.endswith(("/events/trip", "/events/collapse")):
            continue
        for m in msgs:
            d = m.data if isinstance(m.data, dict) else {}
            label = d.get("note") or d.get("description") or d.get("kind") or topic.rsplit("/", 1)[-1]
            out.append(_Event(_event_time(m), str(label)))
    return out


def _events(runs: Sequence[_Run]) -> list[_Event]:
    scheduled = [e for run in runs for e in _scenario_events(run)]
    instants = {round(e.t_s, 3) for e in scheduled}
    recorded = [e for run in runs for e in _channel_events(run) if round(e.t_s, 3) not in instants]
    return sorted(dict.fromkeys(scheduled + recorded), key=lambda e: (e.t_s, e.label))


def _draw_events(kept: Sequence[tuple[_Panel, Axes]], runs: Sequence[_Run], style: _Style) -> tuple[str, ...]:
    top = kept[0][1]
    labels = []
    for e in _events(runs):
        for _, ax in kept:
            if e.end_s is not None:
                ax.axvspan(e.t_s, e.end_s, color="#e74c3c", alpha=0.07, lw=0, zorder=0)
            ax.axvline(e.t_s, color=_EVENT_COLOR, ls=":", lw=0.9, zorder=1)
        text = e.label + (f" ({e.t_s:g}–{e.end_s:g} s)" if e.end_s is not None else f" ({e.t_s:g} s)")
        top.text(e.t_s, 0.97, " " + text, transform=blended_transform_factory(top.transData, top.transAxes),
                 rotation=90, ha="left", va="top", fontsize="x-small", color="#333333", zorder=5,
                 bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.7, "pad": 0.5})
        labels.append(text)
    for i, run in enumerate(runs):
        for m in run.topics.get("grid/events/collapse", []):
            for k, (panel, ax) in enumerate(kept):
                ax.axvline(_event_time(m), color=_COLLAPSE_COLOR, ls=style.ls(i), lw=1.6, zorder=3)
                if k == 0:
                    panel.legend.add(style.label(run, "collapse"),
                                     Line2D([], [], color=_COLLAPSE_COLOR, ls=style.ls(i), lw=1.6))
    return tuple(labels)


# ----------------------------------------------------------------------------------------------- figure


def _nothing_to_plot(runs: Sequence[_Run]) -> PlotError:
    found = sorted({t for run in runs for t in run.topics}) or ["none"]
    return PlotError(
        f"nothing to plot in {', '.join(r.label for r in runs)}: no numeric channel; expected grid/gfm/*, "
        f"grid/gfl/*, grid/diesel/*, grid/bus/*, secondary/pset/*, dac-*/pset, attacker/* or channels "
        f"with numeric fields; channels with messages: {', '.join(found)}"
    )


def _save(fig: Figure, out: Path, fmt: str) -> None:
    """Write the figure beside ``out`` and move it into place: a failed write leaves no partial figure."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    try:
        fig.savefig(tmp, format=fmt)
        tmp.replace(out)
    finally:
        tmp.unlink(missing_ok=True)


def _format_of(out: Path) -> str:
    fmt = out.suffix.lower().lstrip(".")
    if fmt not in FORMATS:
        raise PlotError(f"{out}: cannot write {out.suffix or 'a file without a suffix'}; name the figure "
                        f"{' or '.join('.' + f for f in FORMATS)}")
    return fmt


def _draw_runs(
    runs: Sequence[_Run],
    out_file: PathLike,
    *,
    band_hz: tuple[float, float],
    uf2_hz: float,
    title: str | None,
) -> PlotResult:
    lo, hi = band_hz
    if not lo < hi:
        raise PlotError(f"band_hz must be (low, high) with low < high, got {band_hz!r}")
    out = Path(out_file)
    fmt = _format_of(out)
    style = _Style(runs)
    paper = any(_plottable(t) and not t.startswith("grid/events/") for run in runs for t in run.topics)
    quantities = {} if paper else _quantities(runs)
    panels = ([_Panel(k, v) for k, v in _PANELS.items()] if paper
              else [_Panel(k, q.title[:1].upper() + q.title[1:]) for k, q in quantities.items()])
    if not panels:
        raise _nothing_to_plot(runs)
    fig = Figure(figsize=(10.0, 2.8 * len(panels)), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    kept: list[tuple[_Panel, Axes]] = []
    for panel, ax in zip(panels, axes, strict=True):
        if panel.key == "frequency":
            drawn = _draw_frequency(ax, panel, runs, style, band_hz, uf2_hz)
        elif panel.key == "gfm":
            drawn = _draw_gfm(ax, panel, runs, style)
        elif panel.key == "gfl":
            drawn = _draw_gfl(ax, panel, runs, style)
        elif panel.key == "attack":
            drawn = _draw_attack(ax, panel, runs, style)
        else:
            drawn = _draw_quantity(ax, panel, quantities[panel.key], runs, style)
        if drawn:
            kept.append((panel, ax))
        else:
            fig.delaxes(ax)
    if not kept:
        raise _nothing_to_plot(runs)
    events = _draw_events(kept, runs, style)
    grid = GridSpec(len(kept), 1, figure=fig)  # close the gaps left by dropped panels
    for k, (_, ax) in enumerate(kept):
        ax.set_subplotspec(grid[k])
    fig.set_size_inches(10.5, 1.2 + 2.6 * len(kept))
    for letter, (panel, ax) in zip("abcdefgh", kept, strict=False):
        ax.set_title(f"({letter}) {panel.title}", loc="left", fontsize="medium")
        ax.grid(True, alpha=0.3)
        style.run_keys(panel.legend)
        ax.legend(list(panel.legend.handles.values()), list(panel.legend.handles), loc="upper left",
                  bbox_to_anchor=(1.01, 1.0), fontsize="small", frameon=False)
    t_end = max((m.log_time_ns for run in runs for msgs in run.topics.values() for m in msgs[-1:]), default=0)
    if t_end > 0:
        kept[-1][1].set_xlim(0.0, t_end / 1e9)
    kept[-1][1].tick_params(labelbottom=True)  # sharex hid it if the bottom panel was dropped
    kept[-1][1].set_xlabel("simulated time (s)")
    heading = title or " vs ".join(r.label for r in runs)
    incomplete = [r.label for r in runs if not r.finalized]
    if incomplete:
        heading += f"  [recording incomplete: {', '.join(incomplete)}]"
    fig.suptitle(heading)
    _save(fig, out, fmt)
    return PlotResult(
        out,
        len(fig.axes),
        tuple(p.key for p, _ in kept),
        tuple(r.label for r in runs),
        heading,
        tuple(tuple(p.legend.handles) for p, _ in kept),
        events,
        tuple(tuple(float(v) for v in ax.get_ylim()) for _, ax in kept),  # type: ignore[misc]
    )


def _legend_texts(ax: Axes) -> tuple[str, ...]:
    legend = ax.get_legend()
    return () if legend is None else tuple(t.get_text() for t in legend.get_texts())


# ----------------------------------------------------------------------------------------------- public API


def plot_run(
    path_or_paths: PathLike | Iterable[PathLike],
    out_file: PathLike,
    *,
    band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
    uf2_hz: float = UF2_HZ,
    title: str | None = None,
    labels: Sequence[str] | None = None,
) -> PlotResult:
    """Draw the run figure of one log, or overlay several logs (labelled by file name or ``labels``), into
    ``out_file`` (.png, .svg or .pdf)."""
    paths = (
        [Path(path_or_paths)]
        if isinstance(path_or_paths, str | os.PathLike)
        else [Path(p) for p in path_or_paths]
    )
    if not paths:
        raise PlotError("plot_run needs at least one .mcap log")
    _format_of(Path(out_file))
    if labels is None:
        names = [p.stem if p.stem != "run" else p.parent.name or p.stem for p in paths]
        labels = names if len(set(names)) == len(names) else [str(p) for p in paths]
    if len(labels) != len(paths):
        raise PlotError(f"got {len(labels)} labels for {len(paths)} logs; give one label per log")
    runs = [_load(p, label) for p, label in zip(paths, labels, strict=True)]
    return _draw_runs(runs, out_file, band_hz=band_hz, uf2_hz=uf2_hz, title=title)


def plot_compare(
    first_log: PathLike,
    second_log: PathLike,
    out_file: PathLike,
    *,
    band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
    uf2_hz: float = UF2_HZ,
    title: str | None = None,
    labels: tuple[str, str] = ("with DAC", "without DAC"),
) -> PlotResult:
    """The paper's with/without-DAC figure (or any two runs, named by ``labels``): both on the same panels,
    the first solid, the second dashed."""
    return plot_run(
        [first_log, second_log],
        out_file,
        band_hz=band_hz,
        uf2_hz=uf2_hz,
        title=title or ("With and without DAC" if labels == ("with DAC", "without DAC") else " vs ".join(labels)),
        labels=labels,
    )


_SWEEP_COLUMNS = ("policy", "nadir_hz", "uf2_violation_s", "outcome")
_TRUE, _FALSE = {"true", "1", "yes"}, {"false", "0", "no"}
_POLICY_STYLE = {  # policy -> (label, colour, marker, line style)
    "dac": ("with DAC", _RUN_BASES[0], "o", "-"),
    "nodac": ("without DAC", _RUN_BASES[1], "s", "--"),
    "ideal": ("ideal policy (bound)", _RUN_BASES[2], "^", ":"),
    "none": ("as configured", "#333333", "o", "-"),  # a scenario without DAC agents
}
_OUTCOME_COLORS = {"ok": "#d9ead3", "uf2_violation": "#ffe599", "gfl_trip": "#f6b26b", "collapse": "#cc0000"}
_OUTCOME_LABELS = {"ok": "no UF2 violation", "uf2_violation": "below UF2, no trip", "gfl_trip": "GFL trips",
                   "collapse": "collapse"}


def _parse_bool(text: str, where: str) -> bool:
    v = text.strip().lower()
    if v in _TRUE:
        return True
    if v in _FALSE:
        return False
    raise PlotError(f"{where}: {text!r} is not a boolean (use true/false)")


def _parse_float(text: str, where: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise PlotError(f"{where}: {text!r} is not a number") from None


def _sweep_rows(src: Path, params: Sequence[str]) -> list[dict[str, Any]]:
    with src.open(newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        need = [*params, *_SWEEP_COLUMNS]
        missing = [c for c in need if c not in (reader.fieldnames or [])]
        if missing:
            raise PlotError(f"{src}: missing columns {missing}; expected {','.join(need)} (cosim sweep's sweep.csv)")
        rows = []
        for n, row in enumerate(reader, start=2):
            where = f"{src}:{n}"
            if row["outcome"] not in _OUTCOME_COLORS:
                raise PlotError(f"{where}: outcome {row['outcome']!r} is not one of {list(_OUTCOME_COLORS)}")
            if row["policy"] not in _POLICY_STYLE:
                raise PlotError(f"{where}: policy {row['policy']!r} is not one of {list(_POLICY_STYLE)}")
            rows.append({**{c: _parse_float(row[c], where) for c in params}, "policy": row["policy"],
                         "nadir_hz": _parse_float(row["nadir_hz"], where) if row["nadir_hz"] else math.nan,
                         "uf2_violation_s": _parse_float(row["uf2_violation_s"], where) if row["uf2_violation_s"]
                         else math.nan, "outcome": row["outcome"]})
    if not rows:
        raise PlotError(f"{src}: no sweep rows below the header")
    return rows


def plot_sweep(
    csv_path: PathLike, out_png: PathLike, *, params: Sequence[str] = ("rating_kva",), uf2_hz: float = UF2_HZ,
    title: str | None = None,
) -> PlotResult:
    """The figure of a sweep (``cosim sweep``'s sweep.csv: the parameter columns, then ``policy``, ``nadir_hz``,
    ``uf2_violation_s``, ``outcome``, ...).

    One parameter: the nadir and the time below the UF2 threshold against it, one line per policy (Fig. 9 for
    the GFM rating), a collapsed point marked X. Two parameters: for each policy a map of the outcome per cell
    (no UF2 violation / below UF2 / GFL trips / collapse), and the nadir margin of the DAC (and of the ideal
    policy) over no DAC, in mHz.
    """
    src, out = Path(csv_path), Path(out_png)
    fmt = _format_of(out)
    if not 1 <= len(params) <= 2:
        raise PlotError(f"a sweep figure shows one or two parameters, got {list(params)}")
    rows = _sweep_rows(src, params)
    if not any(math.isfinite(r["nadir_hz"]) for r in rows):  # no meta.analysis: the channels' own metrics
        fig = _sweep_channels(src, params, rows)
        fig.suptitle(title or f"Sweep over {' and '.join(params)}", fontsize="medium")
        _save(fig, out, fmt)
        axes = [a for a in fig.axes if a.get_visible()]
        return PlotResult(out, len(axes), tuple(a.get_ylabel() for a in axes), (), fig.get_suptitle(),
                          tuple(_legend_texts(a) for a in axes))
    policies = [p for p in _POLICY_STYLE if any(r["policy"] == p for r in rows)]
    one = len(params) == 1
    fig = _sweep_lines(rows, params[0], policies, uf2_hz) if one else _sweep_maps(rows, params, policies)
    fig.suptitle(title or f"Sweep over {' and '.join(params)}", fontsize="medium")
    _save(fig, out, fmt)
    axes = [a for a in fig.axes if a.get_visible()]
    return PlotResult(out, len(axes), ("sweep",), (), fig.get_suptitle(), tuple(_legend_texts(a) for a in axes))


def _sweep_channels(src: Path, params: Sequence[str], rows: list[dict[str, Any]]) -> Figure:
    """A sweep without frequency metrics: per quantity (``<topic>[.<field>]:min|max|final`` columns, frequency
    first, at most `_MAX_GENERIC_PANELS`), the final value and the run's minimum and maximum against the
    parameter, one colour per channel, one line style per policy."""
    if len(params) != 1:
        raise PlotError(f"{src}: a sweep without frequency metrics (no meta.analysis) is drawn for one "
                        f"parameter, got {list(params)}")
    with src.open(newline="", encoding="utf-8") as fh:
        raw = list(csv.DictReader(fh))
    names = list(dict.fromkeys(c.rsplit(":", 1)[0] for c in (raw[0] if raw else {}) if ":" in c))
    if not names:
        raise PlotError(f"{src}: no frequency metrics and no channel metrics (<topic>:min, :max, :final) to draw")
    by_quantity: dict[str, list[str]] = {}
    for name in names:  # area1/f_hz and area2/f_hz: one panel "f_hz"
        by_quantity.setdefault(name.rsplit("/", 1)[-1].split(".")[-1], []).append(name)
    quantities = sorted(by_quantity.items(), key=lambda kv: _unit_of(kv[0]) != "Hz")[:_MAX_GENERIC_PANELS]
    fig = Figure(figsize=(9.0, 0.8 + 2.4 * len(quantities)), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(quantities), 1, sharex=True, squeeze=False)[:, 0]
    param = params[0]
    policies = list(dict.fromkeys(r["policy"] for r in raw))
    for ax, (quantity, channels) in zip(axes, quantities, strict=True):
        for j, pol in enumerate(policies):
            label, _, marker, _ = _POLICY_STYLE.get(pol, (pol, "", "o", "-"))
            pts = sorted((_parse_float(r[param], str(src)), r) for r in raw if r["policy"] == pol)
            x = np.array([p[0] for p in pts])
            for k, name in enumerate(channels):
                color = _DEVICE_COLORS[k % len(_DEVICE_COLORS)]

                def col(stat: str, name: str = name, pts: list[tuple[float, Any]] = pts) -> np.ndarray:
                    return np.array([_parse_float(r[f"{name}:{stat}"], str(src)) if r.get(f"{name}:{stat}")
                                     else np.nan for _, r in pts])

                who = name.rsplit("/", 1)[0] + (f" ({label})" if len(policies) > 1 else "")
                style = _RUN_LINESTYLES[j % len(_RUN_LINESTYLES)]
                ax.plot(x, col("final"), color=color, marker=marker, ms=4, lw=1.6, ls=style, label=f"{who} final")
                ax.plot(x, col("min"), color=color, marker="v", ms=3, lw=0.8, ls=style, alpha=0.7,
                        label=f"{who} min")
                ax.plot(x, col("max"), color=color, marker="^", ms=3, lw=0.8, ls=style, alpha=0.7,
                        label=f"{who} max")
        unit = _unit_of(quantity)
        ax.set_ylabel(f"{quantity} ({unit})" if unit else quantity)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="x-small", loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    axes[-1].set_xlabel(param.replace("_kva", " (kVA)"))
    return fig


def _sweep_lines(rows: list[dict[str, Any]], param: str, policies: list[str], uf2_hz: float) -> Figure:
    below = [r["uf2_violation_s"] for r in rows if math.isfinite(r["uf2_violation_s"])]
    if not any(v > 0 for v in below):  # nothing below UF2 anywhere: a panel of zeros would say nothing
        fig = Figure(figsize=(7.5, 3.8), dpi=_DPI, layout="constrained")
        FigureCanvasAgg(fig)
        ax_n = fig.subplots(1, 1)
        ax_v = None
    else:
        fig = Figure(figsize=(7.5, 6.0), dpi=_DPI, layout="constrained")
        FigureCanvasAgg(fig)
        ax_n, ax_v = fig.subplots(2, 1, sharex=True)
    axes = [a for a in (ax_n, ax_v) if a is not None]
    for pol in policies:
        label, color, marker, ls = _POLICY_STYLE[pol]
        pts = sorted((r[param], r["nadir_hz"], r["uf2_violation_s"], r["outcome"]) for r in rows if r["policy"] == pol)
        x = np.array([p[0] for p in pts])
        nadir, viol = np.array([p[1] for p in pts]), np.array([p[2] for p in pts])
        collapsed = np.array([p[3] == "collapse" for p in pts])
        tripped = np.array([p[3] == "gfl_trip" for p in pts])
        ax_n.plot(x, nadir, color=color, marker=marker, ms=5, lw=1.5, ls=ls, label=label)
        if ax_v is not None:
            ax_v.plot(x, viol, color=color, marker=marker, ms=5, lw=1.5, ls=ls, label=label)
        pairs = [(a, y) for a, y in ((ax_n, nadir), (ax_v, viol)) if a is not None]
        if tripped.any():
            for ax, y in pairs:
                ax.plot(x[tripped], y[tripped], ls="none", marker="o", ms=11, mfc="none", mec=color, mew=1.8,
                        label=f"{label}: GFLs trip")
        if collapsed.any():
            for ax, y in pairs:
                ax.plot(x[collapsed], y[collapsed], ls="none", marker="X", ms=11, color=color, mec="black",
                        label=f"{label}: collapsed")
    lo = min((r["nadir_hz"] for r in rows if math.isfinite(r["nadir_hz"])), default=uf2_hz)
    if lo - uf2_hz < 1.0:  # the trip threshold is near the data: draw it, else it would flatten the curves
        ax_n.axhline(uf2_hz, color="black", lw=0.8, ls="--", label=f"UF2 {uf2_hz:g} Hz")
    else:
        ax_n.set_title(f"UF2 trip {uf2_hz:g} Hz off-scale: {lo - uf2_hz:.2f} Hz below the lowest nadir"
                       + ("; no point spends time below it" if ax_v is None else ""), loc="left",
                       fontsize="small")
    ax_n.set_ylabel("frequency nadir (Hz)")
    ax_n.ticklabel_format(axis="y", useOffset=False)  # absolute Hz, not an offset the reader must add back
    if ax_v is not None:
        ax_v.set_ylabel(f"time below {uf2_hz:g} Hz (s)")
        ax_v.set_ylim(bottom=0.0, top=1.1 * max(below))
    axes[-1].set_xlabel(param.replace("_kva", " (kVA)"))
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="small")
    return fig


def _sweep_maps(rows: list[dict[str, Any]], params: Sequence[str], policies: list[str]) -> Figure:
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.patches import Patch

    px, py = params
    xs = sorted({r[px] for r in rows})
    ys = sorted({r[py] for r in rows})
    margins = [p for p in ("dac", "ideal") if p in policies and "nodac" in policies]
    ncols = max(len(policies), len(margins), 1)
    nrows = 2 if margins else 1
    fig = Figure(figsize=(3.6 * ncols + 0.8, 3.3 * nrows + 0.6), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    cmap = ListedColormap([_OUTCOME_COLORS[o] for o in _OUTCOME_COLORS])
    norm = BoundaryNorm(np.arange(len(_OUTCOME_COLORS) + 1) - 0.5, cmap.N)
    code = {o: k for k, o in enumerate(_OUTCOME_COLORS)}
    by = {(r["policy"], r[px], r[py]): r for r in rows}
    extent = _extent(xs, ys)
    for j, pol in enumerate(policies):
        ax = axes[0][j]
        grid = np.full((len(ys), len(xs)), np.nan)
        for (p, x, y), r in by.items():
            if p == pol:
                grid[ys.index(y), xs.index(x)] = code[r["outcome"]]
        ax.imshow(grid, origin="lower", aspect="auto", cmap=cmap, norm=norm, extent=extent, interpolation="nearest")
        ax.set_title(_POLICY_STYLE[pol][0], fontsize="medium")
        ax.set_xlabel(px)
        ax.set_ylabel(py)
    for j in range(len(policies), ncols):
        axes[0][j].set_visible(False)
    axes[0][0].legend(handles=[Patch(color=c, label=_OUTCOME_LABELS[o]) for o, c in _OUTCOME_COLORS.items()],
                      fontsize="x-small", loc="upper left", framealpha=0.9)
    for j, pol in enumerate(margins):
        ax = axes[1][j]
        grid = np.full((len(ys), len(xs)), np.nan)
        for (p, x, y), r in by.items():
            base = by.get(("nodac", x, y))
            if p == pol and base is not None:
                grid[ys.index(y), xs.index(x)] = 1e3 * (r["nadir_hz"] - base["nadir_hz"])
        lim = max(1.0, float(np.nanmax(np.abs(grid))) if np.isfinite(grid).any() else 1.0)
        im = ax.imshow(grid, origin="lower", aspect="auto", cmap="RdBu", vmin=-lim, vmax=lim, extent=extent,
                       interpolation="nearest")
        fig.colorbar(im, ax=ax, label="nadir gain over no DAC (mHz)")
        ax.set_title(f"{_POLICY_STYLE[pol][0]} − without DAC", fontsize="medium")
        ax.set_xlabel(px)
        ax.set_ylabel(py)
    if margins:
        for j in range(len(margins), ncols):
            axes[1][j].set_visible(False)
    return fig


def _extent(xs: list[float], ys: list[float]) -> tuple[float, float, float, float]:
    """Cell edges for imshow: each value at the centre of its cell (a single value gets a unit-wide cell)."""
    def edges(v: list[float]) -> tuple[float, float]:
        half = (v[1] - v[0]) / 2 if len(v) > 1 else 0.5
        return v[0] - half, v[-1] + half
    (x0, x1), (y0, y1) = edges(xs), edges(ys)
    return x0, x1, y0, y1
