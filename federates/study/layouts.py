"""A Foxglove layout for a run, chosen from its log's channels: import it in Foxglove (Layouts → Import from file)
beside ``run.mcap`` or a live view (``cosim run --live``).

Panels, each present when the log has its channels: frequencies (every ``f_hz`` field, Hz), active powers of the
grid's sources (``p_pu``, pu of rating), set-points (`Setpoint` channels, pu), and the events — trips,
collapse, attack records, dropped forged messages (``@security``) — as raw messages, one tab each. Series are
written as Foxglove message paths with the topic quoted (``"grid/gfm/gfm1".f_hz``: cosim topics have no
leading ``/``). Built with foxglove-sdk's `foxglove.layouts`; the file is the layout's JSON.

Time: ``log_time`` is simulated time, ns since t = 0, which Foxglove shows as 1970-01-01T00:00:00Z + t; set
Foxglove's timestamp format to seconds (Settings → Timestamp format) to read it as t in s. The plots use the
time since the log's start, which is simulated time either way.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

__all__ = ["EVENT_SCHEMAS", "LAYOUT_FILE", "layout_for", "write_layout"]

#: the file a run writes next to run.mcap
LAYOUT_FILE = "foxglove_layout.json"
#: channels shown as events (schema names)
EVENT_SCHEMAS = ("TripEvents", "CollapseEvent", "GridEvents", "AttackRecord", "SecurityEvent")
_MAX_SERIES = 24  # beyond this a plot is unreadable; the rest stay one click away in Foxglove


def _path(topic: str, field: str) -> str:
    return f'"{topic}".{field}'


def layout_for(schemas: Mapping[str, tuple[str, Mapping[str, Any]]], counts: Mapping[str, int] | None = None,
               *, title: str = "cosim") -> dict[str, Any]:
    """The layout (as JSON-ready data) for a log with these channels (``topic -> (schema name, JSON Schema)``);
    with ``counts`` (messages per topic) empty channels are left out."""
    import foxglove.layouts as fl

    def has(topic: str) -> bool:
        return counts is None or counts.get(topic, 0) > 0

    freq, power, pset, events = [], [], [], []
    for topic, (name, schema) in sorted(schemas.items()):
        props = schema.get("properties") or {}
        if name in EVENT_SCHEMAS:
            if has(topic):
                events.append(topic)
            continue
        if not has(topic) or topic.rsplit("/", 1)[-1].startswith("@"):
            continue
        if "f_hz" in props:
            freq.append(fl.PlotSeries(value=_path(topic, "f_hz"), label=f"{topic} f"))
        elif name == "Scalar" and (topic.endswith("f_hz") or ", Hz" in str(schema.get("description", ""))):
            freq.append(fl.PlotSeries(value=_path(topic, "value"), label=topic))
        if name == "Setpoint":
            pset.append(fl.PlotSeries(value=_path(topic, "p_pu"), label=topic, line_interpolation="step"))
        elif "p_pu" in props:
            power.append(fl.PlotSeries(value=_path(topic, "p_pu"), label=f"{topic} P"))
    plots = []
    for label, series in (("Frequency, Hz", freq), ("Active power, pu of rating", power), ("Set-points, pu", pset)):
        if series:
            plots.append(fl.SplitItem(content=fl.PlotPanel(title=label, config=fl.PlotConfig(
                paths=series[:_MAX_SERIES], show_legend=True))))
    items = []
    if plots:
        items.append(fl.SplitItem(proportion=3, content=fl.SplitContainer(direction="row", items=plots)))
    if events:
        tabs = [fl.TabItem(title=t, content=fl.RawMessagesPanel(config=fl.RawMessagesConfig(
            topic_path=f'"{t}"', expansion="all"))) for t in events]
        items.append(fl.SplitItem(proportion=1, content=fl.TabContainer(tabs=tabs)))
    if not items:
        items.append(fl.SplitItem(content=fl.MarkdownPanel(config=fl.MarkdownConfig(
            markdown=f"# {title}\n\nNo plottable channels in this log."))))
    layout = fl.Layout(content=fl.SplitContainer(direction="column", items=items))
    data: dict[str, Any] = json.loads(layout.to_json())
    return data


def write_layout(log: Path, out: Path | None = None) -> Path:
    """Write the layout for the log at ``log`` (default: `LAYOUT_FILE` beside it); returns the file."""
    from federates.recording.mcaplog import channel_schemas, summarize

    counts = {c.topic: c.message_count for c in summarize(log).channels}
    target = out or log.with_name(LAYOUT_FILE)
    target.write_text(json.dumps(layout_for(channel_schemas(log), counts, title=log.parent.name), indent=1) + "\n")
    return target
