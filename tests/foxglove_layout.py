"""Check a Foxglove layout file against the format the Foxglove app exports and imports, and against a log.

The format (the app's ``LayoutData``): ``configById`` maps panel ids ``Type!name`` to panel configs; ``layout`` is
the panel tree, a panel id or a split ``{"first", "second", "direction": "row"|"column", "splitPercentage"}``;
a ``Tab`` panel holds one such tree per tab (``{"activeTabIdx", "tabs": [{"title", "layout"}]}``); beside them
``globalVariables``, ``userNodes``, ``linkedGlobalVariables`` and ``playbackConfig``. Message paths follow
Foxglove's message-path grammar (a topic, quoted or slash-separated, then ``.field`` and ``[index]`` parts).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any

TOP_LEVEL = {"configById": dict, "layout": (str, dict), "globalVariables": dict, "userNodes": dict,
             "linkedGlobalVariables": list, "playbackConfig": dict}
PANEL_ID = re.compile(r"^[A-Za-z0-9_.-]+![A-Za-z0-9_-]+$")
_ID = r"[a-zA-Z0-9_-]+"
_QUOTED = r'"(?:[^"\\]|\\\\|\\")*"'
_TOPIC = re.compile(rf"{_QUOTED}|(?:/{_ID})+|{_ID}(?:/{_ID})*")
_ELEMENT = re.compile(rf"\.({_ID}|{_QUOTED})(\[[0-9]+\])?")


def parse_path(path: str) -> tuple[str, list[str | int]]:
    """``(topic, [field or index, ...])`` of a Foxglove message path; ValueError if it does not parse."""
    m = _TOPIC.match(path)
    if m is None:
        raise ValueError(f"no topic at the start of {path!r}")
    raw = m.group(0)
    topic = raw[1:-1].replace('\\"', '"').replace("\\\\", "\\") if raw.startswith('"') else raw
    parts: list[str | int] = []
    at = m.end()
    while at < len(path):
        e = _ELEMENT.match(path, at)
        if e is None:
            raise ValueError(f"{path!r}: cannot parse {path[at:]!r} (expected .field or .field[index])")
        name = e.group(1)
        parts.append(name[1:-1] if name.startswith('"') else name)
        if e.group(2):
            parts.append(int(e.group(2)[1:-1]))
        at = e.end()
    return topic, parts


def _field_problem(schema: Mapping[str, Any], parts: list[str | int]) -> str | None:
    node: Mapping[str, Any] = schema
    defs = schema.get("$defs") or schema.get("definitions") or {}
    for part in parts:
        while "$ref" in node:
            node = defs.get(str(node["$ref"]).rsplit("/", 1)[-1], {})
        if isinstance(part, int):
            if node.get("type") != "array":
                return f"[{part}] on a value that is not an array"
            node = node.get("items") or {}
            continue
        props = node.get("properties") or {}
        if part not in props:
            return f"no field {part!r} (fields: {', '.join(sorted(props)) or 'none'})"
        node = props[part]
    return None


def layout_problems(layout: Any, channels: Mapping[str, tuple[Mapping[str, Any], int]]) -> list[str]:
    """Every problem of ``layout``, with ``channels`` the log's ``topic -> (JSON Schema, message count)``: the
    structure, and each message path naming a topic with messages and a field of its schema."""
    if not isinstance(layout, dict):
        return ["the layout is not a JSON object"]
    problems = [f"top level: {k!r} missing or not a {t}" for k, t in TOP_LEVEL.items()
                if not isinstance(layout.get(k), t)]
    problems += [f"top level: unknown key {k!r}" for k in layout if k not in TOP_LEVEL]
    if problems:
        return problems
    speed = layout["playbackConfig"].get("speed")
    if not isinstance(speed, (int, float)) or speed <= 0:
        problems.append(f"playbackConfig.speed is {speed!r}, not a positive number")
    config: dict[str, Any] = layout["configById"]
    problems += [f"panel id {k!r} is not Type!name" for k in config if not PANEL_ID.match(k)]
    used: list[str] = []

    def walk(node: Any, where: str) -> None:
        if isinstance(node, str):
            used.append(node)
            if node not in config:
                problems.append(f"{where}: panel {node!r} has no entry in configById")
            elif node.startswith("Tab!"):
                tab = config[node]
                tabs = tab.get("tabs")
                if not isinstance(tabs, list) or not tabs:
                    problems.append(f"{node}: no tabs")
                    return
                if not isinstance(tab.get("activeTabIdx"), int) or not 0 <= tab["activeTabIdx"] < len(tabs):
                    problems.append(f"{node}: activeTabIdx {tab.get('activeTabIdx')!r} is not a tab's index")
                for k, t in enumerate(tabs):
                    if not isinstance(t.get("title"), str) or "layout" not in t:
                        problems.append(f"{node}: tab {k} needs a title and a layout")
                    else:
                        walk(t["layout"], f"{node} tab {t['title']!r}")
        elif isinstance(node, dict):
            if set(node) - {"first", "second", "direction", "splitPercentage"} or not {"first", "second"} <= set(node):
                problems.append(f"{where}: a split has the keys first, second, direction, splitPercentage: {node}")
                return
            if node.get("direction") not in ("row", "column"):
                problems.append(f"{where}: split direction {node.get('direction')!r} is not row or column")
            pct = node.get("splitPercentage", 50)
            if not isinstance(pct, (int, float)) or not 0 < pct < 100:
                problems.append(f"{where}: splitPercentage {pct!r} is not in (0, 100)")
            walk(node["first"], f"{where}.first")
            walk(node["second"], f"{where}.second")
        else:
            problems.append(f"{where}: {node!r} is neither a panel id nor a split")

    walk(layout["layout"], "layout")
    problems += [f"panel {k!r} is in configById but not in the layout" for k in config if k not in used]
    problems += [f"panel {k!r} appears {used.count(k)} times in the layout" for k in set(used) if used.count(k) > 1]

    def check_path(panel: str, path: Any, *, whole_message: bool) -> None:
        try:
            topic, parts = parse_path(path)
        except (TypeError, ValueError) as exc:
            problems.append(f"{panel}: {exc}")
            return
        if topic not in channels:
            problems.append(f"{panel}: {path}: topic {topic!r} is not in the log")
            return
        schema, count = channels[topic]
        if count <= 0:
            problems.append(f"{panel}: {path}: topic {topic!r} has no messages")
        if whole_message != (not parts):
            problems.append(f"{panel}: {path}: " + ("names a field" if whole_message else "names no field"))
        elif parts and (why := _field_problem(schema, parts)) is not None:
            problems.append(f"{panel}: {path}: {why}")

    for key, cfg in config.items():
        kind = key.partition("!")[0]
        if kind == "Plot":
            paths = cfg.get("paths")
            if not isinstance(paths, list) or not paths:
                problems.append(f"{key}: no paths")
                continue
            for series in paths:
                if not isinstance(series.get("enabled", True), bool):
                    problems.append(f"{key}: enabled is not a boolean in {series}")
                if series.get("timestampMethod", "receiveTime") not in ("receiveTime", "headerStamp"):
                    problems.append(f"{key}: timestampMethod {series.get('timestampMethod')!r}")
                check_path(key, series.get("value"), whole_message=False)
        elif kind == "RawMessages":
            if cfg.get("topicPath"):
                check_path(key, cfg["topicPath"], whole_message=True)
        elif kind != "Tab":
            problems.append(f"{key}: panel type {kind!r} is not one cosim writes (Plot, RawMessages, Tab)")
    return problems


def log_channels(path: Any) -> dict[str, tuple[dict[str, Any], int]]:
    """``topic -> (JSON Schema, message count)`` of the log at ``path``."""
    from federates.recording.mcaplog import channel_schemas, summarize

    counts = {c.topic: c.message_count for c in summarize(path).channels}
    return {t: (schema, counts.get(t, 0)) for t, (_, schema) in channel_schemas(path).items()}
