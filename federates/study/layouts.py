"""A Foxglove layout for a run, chosen from its log's channels: import it in Foxglove (Layouts → Import from file)
beside ``run.mcap`` or a live view (``cosim run --live``).

The file is in the format the Foxglove app exports and imports: ``configById`` (each panel's config, by a panel
id ``Type!name``), ``layout`` (the panel tree: a panel id, or a split ``{first, second, direction,
splitPercentage}``), ``globalVariables``, ``userNodes``, ``linkedGlobalVariables`` and ``playbackConfig``.
(foxglove-sdk's ``foxglove.layouts`` writes another format, for its notebook viewer; the app's "Import from
file" takes the exported one.)

Panels, each present when the log has messages on its channels: frequencies (every ``f_hz`` field, Hz), active
powers of the grid's sources (``p_pu``, pu of rating), set-points (`Setpoint` channels, pu), and the events —
scheduled events, trips, collapse, attack records, dropped forged messages (``@security``) — as raw messages,
one tab each. Series are Foxglove message paths with the topic quoted (``"grid/gfm/gfm1".f_hz``: cosim topics
have no leading ``/`` and may hold ``-``), plotted against the message's log time (``receiveTime``).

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


def _series(topic: str, field: str, label: str) -> dict[str, Any]:
    return {"value": _path(topic, field), "label": label, "enabled": True, "timestampMethod": "receiveTime"}


def _plot(title: str, series: list[dict[str, Any]]) -> dict[str, Any]:
    return {"foxglovePanelTitle": title, "paths": series[:_MAX_SERIES], "showLegend": True,
            "legendDisplay": "floating", "showXAxisLabels": True, "showYAxisLabels": True, "isSynced": True,
            "xAxisVal": "timestamp"}


def _raw(topic: str) -> dict[str, Any]:
    return {"topicPath": f'"{topic}"', "diffEnabled": False, "diffMethod": "custom", "diffTopicPath": "",
            "showFullMessageForDiff": False, "expansion": "all"}


def _split(nodes: list[Any], direction: str) -> Any:
    """Equal shares of a row or column for ``nodes`` (panel ids or trees), as nested binary splits."""
    if len(nodes) == 1:
        return nodes[0]
    return {"first": nodes[0], "second": _split(nodes[1:], direction), "direction": direction,
            "splitPercentage": round(100 / len(nodes), 3)}


def layout_for(schemas: Mapping[str, tuple[str, Mapping[str, Any]]], counts: Mapping[str, int] | None = None,
               *, title: str = "cosim") -> dict[str, Any]:
    """The layout (as JSON-ready data) for a log with these channels (``topic -> (schema name, JSON Schema)``);
    with ``counts`` (messages per topic) empty channels are left out. Panel ids are fixed names, so the same
    channels give the same file."""

    def has(topic: str) -> bool:
        return counts is None or counts.get(topic, 0) > 0

    freq: list[dict[str, Any]] = []
    power: list[dict[str, Any]] = []
    pset: list[dict[str, Any]] = []
    events: list[str] = []
    for topic, (name, schema) in sorted(schemas.items()):
        props = schema.get("properties") or {}
        if name in EVENT_SCHEMAS:
            if has(topic):
                events.append(topic)
            continue
        if not has(topic) or topic.rsplit("/", 1)[-1].startswith("@"):
            continue
        if "f_hz" in props:
            freq.append(_series(topic, "f_hz", f"{topic} f"))
        elif name == "Scalar" and (topic.endswith("f_hz") or ", Hz" in str(schema.get("description", ""))):
            freq.append(_series(topic, "value", topic))
        if name == "Setpoint":
            pset.append(_series(topic, "p_pu", topic))
        elif "p_pu" in props:
            power.append(_series(topic, "p_pu", f"{topic} P"))
    config: dict[str, dict[str, Any]] = {}
    plots = []
    for key, label, series in (("Plot!frequency", "Frequency, Hz", freq),
                               ("Plot!power", "Active power, pu of rating", power),
                               ("Plot!setpoints", "Set-points, pu", pset)):
        if series:
            config[key] = _plot(label, series)
            plots.append(key)
    tabs = []
    for k, topic in enumerate(events):
        config[f"RawMessages!event{k}"] = _raw(topic)
        tabs.append({"title": topic, "layout": f"RawMessages!event{k}"})
    if tabs:
        config["Tab!events"] = {"activeTabIdx": 0, "tabs": tabs}
    layout: Any
    if plots and tabs:
        layout = {"first": _split(plots, "row"), "second": "Tab!events", "direction": "column",
                  "splitPercentage": 75}
    elif plots or tabs:
        layout = _split(plots, "row") if plots else "Tab!events"
    else:
        config["RawMessages!log"] = {"foxglovePanelTitle": f"{title}: no plottable channels in this log",
                                     "topicPath": "", "expansion": "all"}
        layout = "RawMessages!log"
    return {"configById": config, "globalVariables": {}, "userNodes": {}, "linkedGlobalVariables": [],
            "playbackConfig": {"speed": 1.0}, "layout": layout}


def write_layout(log: Path, out: Path | None = None) -> Path:
    """Write the layout for the log at ``log`` (default: `LAYOUT_FILE` beside it); returns the file."""
    from federates.recording.mcaplog import channel_schemas, summarize

    counts = {c.topic: c.message_count for c in summarize(log).channels}
    target = out or log.with_name(LAYOUT_FILE)
    target.write_text(json.dumps(layout_for(channel_schemas(log), counts, title=log.parent.name), indent=1) + "\n")
    return target
