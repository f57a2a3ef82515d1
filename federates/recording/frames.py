"""A cosim log read as what each federate did: its recorded steps (frames), for replaying them.

A frame is one step of one federate: its time, its promise, and the values and targeted messages it sent at
that step, as the recorder stored them (``<federate>/<publication>``, ``<federate>/@msg``, then the step's
``<federate>/@time`` record).
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from federates.errors import ScenarioError
from federates.recording.mcaplog import EMPTY_CHANNELS, McapLogError, channel_schemas, iter_raw_messages, summarize

__all__ = ["MSG_TOPIC", "TIME_TOPIC", "RecordedFrame", "RecordedLog", "frames_by_time", "load_log", "read_frames"]

TIME_TOPIC, MSG_TOPIC = "@time", "@msg"


@dataclass(frozen=True, slots=True)
class RecordedFrame:
    """One recorded step of one federate: its time, its promise, and what it published and sent."""

    t: int
    next: int
    values: tuple[tuple[str, str], ...] = ()  # (publication, JSON text)
    messages: tuple[tuple[str, str, str], ...] = ()  # (endpoint, destination, JSON text)


@dataclass(frozen=True, slots=True)
class RecordedLog:
    """What a replay needs from a log: the recorded scenario document and each federate's channels."""

    path: Path
    document: dict[str, Any]
    federates: tuple[str, ...]
    schemas: dict[str, tuple[str, dict[str, Any]]] = field(default_factory=dict)  # topic -> (name, schema)

    def publications(self, federate: str) -> dict[str, dict[str, Any]]:
        """``publication -> JSON Schema`` of a recorded federate (also those it never published on)."""
        out = {}
        for topic, (_, schema) in sorted(self.schemas.items()):
            fed, _, pub = topic.partition("/")
            if fed == federate and not pub.startswith("@"):  # @time, @msg, @security: the recorder's own
                out[pub] = schema
        return out


def load_log(path: Path) -> RecordedLog:
    """Open a cosim log for replay; `ScenarioError` (exit 2) when it is missing or not a cosim log."""
    if not path.exists():
        raise ScenarioError(f"log {path} does not exist (a run writes <out>/run.mcap)")
    if not path.is_file():
        raise ScenarioError(f"{path} is not a file; pass the .mcap log of a run")
    try:
        summary = summarize(path)
        schemas = channel_schemas(path)
    except McapLogError as exc:
        raise ScenarioError(str(exc)) from exc
    meta = {m.name: m.data for m in summary.metadata}
    raw = meta.get("scenario", {}).get("resolved_json")
    if raw is None:
        raise ScenarioError(f"{path}: no 'scenario' metadata; only logs written by the cosim recorder can be replayed")
    for topic, text in meta.get(EMPTY_CHANNELS, {}).items():  # (channels planned but never published on)
        name, schema = json.loads(text)
        schemas.setdefault(topic, (name, schema))
    feds = tuple(sorted(c.topic.partition("/")[0] for c in summary.channels if c.topic.endswith("/" + TIME_TOPIC)))
    return RecordedLog(path, json.loads(raw), feds, schemas)


def read_frames(path: Path, federate: str, topics: Sequence[str]) -> Iterator[RecordedFrame]:
    """The recorded frames of ``federate`` in order (file order: a frame's values precede its ``@time``)."""
    values: list[tuple[str, str]] = []
    messages: list[tuple[str, str, str]] = []
    prefix = federate + "/"
    for m in iter_raw_messages(path, topics, time_order=False):
        name = m.topic[len(prefix) :]
        if name == TIME_TOPIC:
            rec = json.loads(m.data)
            yield RecordedFrame(int(rec["t_ns"]), int(rec["next_ns"]), tuple(values), tuple(messages))
            values, messages = [], []
        elif name.startswith("@") and name != MSG_TOPIC:  # e.g. @security: what the recorder saw, not sent
            continue
        elif name == MSG_TOPIC:
            rec = json.loads(m.data)
            ep = rec["source"].partition("/")[2]
            messages.append((ep, rec["destination"], json.dumps(rec["value"])))
        else:
            values.append((name, m.data.decode()))


def frames_by_time(frames: Sequence[RecordedFrame]) -> dict[int, RecordedFrame]:
    """Frames that carry something, by step time (``timing.INIT`` = -1 for the initial values)."""
    return {fr.t: fr for fr in frames if fr.values or fr.messages}
