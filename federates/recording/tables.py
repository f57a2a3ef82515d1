"""A cosim log as pandas DataFrames: one frame per topic, or one wide frame of many, with units as metadata.

::

    log = open_log("runs/two_area/run.mcap")
    f = log.frame("area1/f_hz")          # index t_s (float s), columns t_ns (int ns) and the message's fields
    f.attrs["units"]                     # {"value": "Hz"}: from the channel's JSON Schema descriptions
    w = log.wide()                       # every value topic, columns "<topic>.<field>", one row per time

Rows: one per recorded time of a topic. A federate's initial value (published in initialisation mode) and its
value at step 0 are both recorded at log time 0; a frame keeps the later one, the value in effect once the
run is under way (`read_messages` returns both). Nested fields are flattened with dots (``trips.0.device``).

Units come from the field descriptions of the channel's schema: the text after the last comma when it starts
with a unit (``"inverter droop frequency, Hz"`` -> ``Hz``); a `Scalar` takes its publication's description
(``"area frequency, Hz"``). Fields without one have no entry in ``attrs["units"]``.

pandas is imported on first use, so that importing `federates` does not load it.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

from federates.recording.mcaplog import (
    LogSummary,
    McapLogError,
    PathLike,
    _flatten,
    _ns_to_s,
    channel_schemas,
    iter_messages,
    summarize,
)

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["Log", "open_log", "units_of", "write_wide"]

#: the recorder's own channels (steps, targeted messages, security events): not values, left out of `Log.wide`
RECORDER_SUFFIXES = ("/@time", "/@msg", "/@security")
_UNIT = re.compile(
    r",\s*((?:pu|Hz|rad|s|ms|ns|kW|kVA|kvar|MW|MVA|W|V|kV|A|%|deg|Hz/s|rad/s)(?:\b|(?=\s|$)).*)$"
)


def _unit(description: str | None) -> str | None:
    if not description:
        return None
    m = _UNIT.search(description)
    return m.group(1).strip() if m else None


def units_of(schema: Mapping[str, Any]) -> dict[str, str]:
    """``flattened field -> unit`` from a channel's JSON Schema (see the module doc)."""
    out: dict[str, str] = {}
    top = _unit(schema.get("description"))

    def walk(node: Mapping[str, Any], prefix: str) -> None:
        for name, prop in (node.get("properties") or {}).items():
            if prop.get("type") == "object" and "properties" in prop:
                walk(prop, f"{prefix}{name}.")
                continue
            desc = prop.get("description") or ""
            unit = top if "unit given by the publication" in desc else _unit(desc)
            if unit:
                out[prefix + name] = unit

    walk(schema, "")
    return out


@dataclass(frozen=True)
class Log:
    """A recorded run (``run.mcap``) read as DataFrames; also a log whose writer died (its complete chunks)."""

    path: Path

    @cached_property
    def summary(self) -> LogSummary:
        """Channels, counts, metadata (what ``cosim inspect`` prints)."""
        return summarize(self.path)

    @cached_property
    def schemas(self) -> dict[str, tuple[str, dict[str, Any]]]:
        """``topic -> (schema name, JSON Schema)`` of every channel."""
        return channel_schemas(self.path)

    @property
    def topics(self) -> list[str]:
        """Topics with at least one message, sorted."""
        return [c.topic for c in self.summary.channels if c.message_count]

    @property
    def metadata(self) -> dict[str, dict[str, str]]:
        """The log's metadata records by name (``run``, ``versions``, ``scenario``, ``end``, ...)."""
        return {m.name: dict(m.data) for m in self.summary.metadata}

    def units(self, topic: str) -> dict[str, str]:
        """``field -> unit`` of a topic's messages."""
        return units_of(self._schema(topic)[1])

    def _schema(self, topic: str) -> tuple[str, dict[str, Any]]:
        try:
            return self.schemas[topic]
        except KeyError:
            raise McapLogError(
                f"{self.path}: no channel {topic!r}; the log has {', '.join(self.topics) or 'no messages'}"
            ) from None

    def frame(self, topic: str) -> pd.DataFrame:
        """One topic: index ``t_s`` (simulated time, s), column ``t_ns`` (exact, int), then its fields.

        ``attrs``: ``topic``, ``schema`` (its name), ``units`` and ``descriptions`` (by column).
        """
        return self.frames([topic])[topic]

    def frames(self, topics: Iterable[str] | None = None) -> dict[str, pd.DataFrame]:
        """`frame` of each of ``topics`` (default: every topic with messages), read in one pass."""
        import pandas as pd

        wanted = list(self.topics if topics is None else topics)
        for t in wanted:
            self._schema(t)
        rows: dict[str, dict[int, dict[str, Any]]] = {t: {} for t in wanted}
        for msg in iter_messages(self.path, wanted):
            flat: dict[str, Any] = {}
            _flatten(msg.data, "", flat)
            rows[msg.topic][msg.log_time_ns] = flat  # same time again: the step-0 value after the initial one
        out = {}
        for topic in wanted:
            by_time = rows[topic]
            t_ns = list(by_time)
            df = pd.DataFrame(list(by_time.values()), index=pd.Index([t / 1e9 for t in t_ns], name="t_s"))
            df.insert(0, "t_ns", pd.array(t_ns, dtype="int64"))
            name, schema = self._schema(topic)
            df.attrs = {
                "topic": topic,
                "schema": name,
                "units": {"t_ns": "ns", **self.units(topic)},
                "descriptions": _descriptions(schema),
            }
            out[topic] = df
        return out

    def wide(self, topics: Iterable[str] | None = None, *, fill: bool = False) -> pd.DataFrame:
        """One frame of many topics (default: every value topic, not the recorder's ``@`` channels): one row per
        time any of them has a value, columns ``<topic>.<field>`` (NaN where that topic has no value at that
        time; ``fill`` carries the last value forward). ``attrs["units"]`` by column."""
        import pandas as pd

        chosen = [t for t in self.topics if not t.endswith(RECORDER_SUFFIXES)] if topics is None else list(topics)
        parts = []
        units: dict[str, str] = {"t_ns": "ns"}
        for topic, df in self.frames(chosen).items():
            part = df.drop(columns="t_ns").set_index(df["t_ns"])
            part.columns = [f"{topic}.{c}" for c in part.columns]
            units.update({f"{topic}.{c}": u for c, u in df.attrs["units"].items() if c != "t_ns"})
            parts.append(part)
        if not parts:
            raise McapLogError(f"{self.path}: none of the chosen topics has messages")
        wide = pd.concat(parts, axis=1, sort=True)
        if fill:
            wide = wide.ffill()
        t_ns = wide.index.to_numpy(dtype="int64")
        wide.index = pd.Index(t_ns / 1e9, name="t_s")
        wide.insert(0, "t_ns", t_ns)
        wide.attrs = {"units": units, "topics": chosen}
        return wide


def _descriptions(schema: Mapping[str, Any]) -> dict[str, str]:
    out: dict[str, str] = {}
    top = schema.get("description") or ""

    def walk(node: Mapping[str, Any], prefix: str) -> None:
        for name, prop in (node.get("properties") or {}).items():
            if prop.get("type") == "object" and "properties" in prop:
                walk(prop, f"{prefix}{name}.")
            elif prop.get("description"):
                desc = prop["description"]
                out[prefix + name] = top if "unit given by the publication" in desc and top else desc

    walk(schema, "")
    return out


def open_log(path: PathLike) -> Log:
    """Open a recorded log (``<out>/run.mcap``) for reading as DataFrames."""
    p = Path(path)
    if not p.is_file():
        raise McapLogError(f"{p}: no such log; a run writes <out>/run.mcap")
    return Log(p)


def write_wide(path: PathLike, out: PathLike, *, topics: Iterable[str] | None = None, fill: bool = False) -> Path:
    """Write `Log.wide` to one file: ``.csv`` (header ``t_s``, then ``<topic>.<field> [unit]``; times as exact
    decimal seconds) or ``.parquet`` (needs pyarrow; columns ``t_ns`` then ``<topic>.<field>``, units in the
    file's pandas metadata as ``attrs["units"]``). Returns ``out``."""
    target = Path(out)
    suffix = target.suffix.lower()
    if suffix not in (".csv", ".parquet"):
        raise McapLogError(f"{target}: the wide table is written as .csv or .parquet; name the file so")
    wide = open_log(path).wide(topics, fill=fill)
    units = wide.attrs["units"]
    if suffix == ".parquet":
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise McapLogError(
                f"{target}: writing Parquet needs pyarrow; pip install pyarrow (or write .csv)"
            ) from None
        wide.reset_index(drop=True).to_parquet(target, index=False)
        return target
    table = wide.reset_index(drop=True)
    t_s = [_ns_to_s(int(t)) for t in table.pop("t_ns")]
    table.columns = [f"{c} [{units[c]}]" if c in units else c for c in table.columns]
    table.insert(0, "t_s", t_s)
    table.to_csv(target, index=False, float_format=None, na_rep="")
    return target
