"""MCAP recording of cosim runs: write, read back (also after a crash), summarise, export to CSV, validate.

File layout: one channel per bus key, JSON message encoding, one JSON Schema per channel generated
from the pydantic message model (Foxglove's ``json`` / ``jsonschema`` convention, so a log opens and plots in
Foxglove), ``log_time`` = simulated time in integer ns, ``publish_time`` = wall-clock ns at publication.

Crash safety
------------
Messages are collected into a chunk in memory. A chunk goes to the kernel (unbuffered ``os.write``, no Python
buffer in between) as soon as its message records reach ``chunk_size`` bytes, when it is older than
``flush_interval_s`` (checked on each ``write`` / ``write_many``; there is no background thread), or on
`McapLog.flush`.
Metadata and attachments are written through at once. After a SIGKILL of the writer the file lacks its
summary and index, but every completed chunk is readable with `read_messages` / `iter_messages` /
`summarize`, which fall back to streaming. **At most the open chunk is lost**: fewer than
``chunk_size + 31 + payload_bytes`` bytes of message records, i.e. at most
``chunk_size // (31 + payload_bytes) + 1`` messages (501 messages of 100 B at the 64 KiB default) plus, with
`McapLog.write_many`, the rest of that call's messages, and, while
messages keep arriving, no more than ``flush_interval_s`` (1 s) of wall time. Call `McapLog.flush` at a step
boundary to bound the loss to the current step. The data sits in the OS page cache: it survives the death of
the process, not a power cut (use ``flush(fsync=True)`` for that).

Errors are `McapLogError` (a `ValueError`) naming the file and the fix; file-system failures stay `OSError`.

Speed: messages are appended to the open chunk with one ``struct.pack`` each and their Message Index records
packed in one call per channel and chunk (`_ChunkSink`); `McapLog.append_records` takes whole runs of records
built elsewhere (the recorder's senders, `federates.recording.batch`) and indexes them with numpy. The mcap library's
`Writer` does the rest of the file (chunks, compression, CRCs, chunk and summary indexes). The file is byte
for byte what ``Writer.add_message`` would write (tests/unit/test_mcaplog_index.py).
"""

from __future__ import annotations

import contextlib
import csv
import errno
import io
import itertools
import json
import operator
import os
import re
import struct
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import orjson
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, get_chunk_data_stream
from mcap.writer import CompressionType, Writer
from pydantic import BaseModel

from federates.recording.records import MessageRecords

__all__ = [
    "EMPTY_CHANNELS",
    "AttachmentInfo",
    "ChannelInfo",
    "LogMessage",
    "LogSummary",
    "LogWriteError",
    "McapLog",
    "McapLogError",
    "MetadataRecord",
    "RawLogMessage",
    "TruncatedLogError",
    "channel_schemas",
    "damaged_chunks",
    "export_csv",
    "iter_messages",
    "iter_raw_messages",
    "read_messages",
    "schema_errors",
    "schema_for",
    "summarize",
    "validate",
]

MESSAGE_ENCODING = "json"
#: metadata record by which a writer declares that file order is log-time order; readers then stream the file
#: instead of merging chunks by time (cosim's recorder declares windows of log time instead: `time_windows`)
TIME_ORDERED = ("order", {"messages": "log_time"})


def time_windows(window_ns: int) -> tuple[str, dict[str, str]]:
    """The metadata record by which a writer declares its file in windows of log time: every message of
    window ``log_time // window_ns`` comes after those of earlier windows, in any order within its window.
    Readers stream such a file and sort one window at a time (stable, so equal log times keep file order).
    cosim's recorder writes this (`federates.recording.batch.assemble`)."""
    return "order", {"messages": "log_time windows", "window_ns": str(window_ns)}


SCHEMA_ENCODING = "jsonschema"
#: metadata record listing the registered channels that never carried a message (`McapLog.register_channel`,
#: ``deferred``): topic -> JSON ``[schema name, JSON Schema]``
EMPTY_CHANNELS = "empty_channels"
PROFILE = ""  # no ROS profile: plain JSON
_MESSAGE_RECORD_OVERHEAD = 31  # opcode 1 + length 8 + channel 2 + sequence 4 + log/publish time 8 + 8
_U64 = 2**64
_U32 = 2**32
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
_MAGIC = b"\x89MCAP0\r\n"

PathLike = str | os.PathLike[str]


class McapLogError(ValueError):
    """A log cannot be written or read as asked; the message names the file and the fix."""


class LogWriteError(McapLogError):
    """The file system refused a write (full, over a quota or the file size limit): the file ends on the last
    whole record written before, and every later write (the summary too) raises this again."""


def _write_failure(path: Path, exc: OSError) -> str:
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        what = f"no space left on the file system of {path.parent}"
    elif exc.errno == errno.EFBIG:
        what = "the file size limit (ulimit -f) was reached"
    else:
        what = f"the write failed ({exc.strerror or exc})"
    return (f"{what} while writing {path.name} ({path}); the log keeps every chunk written before, "
            "unfinalised; free space (or raise the limit) and rerun")


class TruncatedLogError(McapLogError):
    """The log was never finalised (its writer died before `McapLog.close`)."""


# ------------------------------------------------------------------------------------------------ schemas


def schema_for(model_cls: type[BaseModel]) -> dict[str, Any]:
    """JSON Schema of a pydantic model as a channel schema: object-typed and self-contained.

    Field descriptions (with units) come from the model. ``$ref``s into ``$defs`` are inlined because viewers
    such as Foxglove expect one self-contained object schema per channel; recursive models are rejected.
    """
    raw = model_cls.model_json_schema(mode="serialization")
    defs = raw.pop("$defs", {})

    def inline(node: Any, stack: tuple[str, ...]) -> Any:
        if isinstance(node, list):
            return [inline(item, stack) for item in node]
        if not isinstance(node, dict):
            return node
        out = {k: inline(v, stack) for k, v in node.items() if k != "$ref"}
        ref = node.get("$ref")
        if ref is None:
            return out
        name = ref.removeprefix("#/$defs/")
        if name == ref or name not in defs:
            raise McapLogError(f"{model_cls.__name__}: cannot resolve $ref {ref!r} in its JSON Schema")
        if name in stack:
            raise McapLogError(
                f"{model_cls.__name__} is recursive through {name}; channel schemas must be self-contained, "
                "so use a non-recursive message model"
            )
        return {**inline(defs[name], (*stack, name)), **out}

    schema = inline(raw, ())
    if schema.get("type") != "object":
        raise McapLogError(
            f"{model_cls.__name__}: channel schemas must be object-typed (Foxglove convention)"
        )
    return schema


# ------------------------------------------------------------------------------------------------ writing


class _WriteThroughFile:
    """Minimal binary sink for `mcap.writer.Writer` that hands every write straight to the kernel.

    No user-space buffer: whatever the writer has emitted survives a SIGKILL. The writer emits whole records
    (a chunk in one call), so the file always ends on a record boundary or inside the record being written.
    """

    def __init__(self, path: Path, *, overwrite: bool) -> None:
        self._path = path
        self.failed: LogWriteError | None = None
        flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
        try:
            self._fd = os.open(path, flags, 0o644)
        except FileExistsError as exc:
            raise FileExistsError(
                exc.errno, f"{exc.strerror}; pass overwrite=True or choose another output path", str(path)
            ) from exc
        self._pos = 0

    def write(self, data: bytes) -> int:
        if self.failed is not None:
            raise self.failed
        view = memoryview(data)
        try:
            while view:
                view = view[os.write(self._fd, view) :]
        except OSError as exc:  # (ENOSPC, EDQUOT, EFBIG: a record half written is taken back)
            with contextlib.suppress(OSError):
                os.ftruncate(self._fd, self._pos)
            self.failed = LogWriteError(_write_failure(self._path, exc))
            raise self.failed from exc
        self._pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        """Nothing is buffered here."""

    def fsync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        os.close(self._fd)


_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log time, publish time
_OP_MESSAGE, _OP_INDEX = int(Opcode.MESSAGE), int(Opcode.MESSAGE_INDEX)


class _PackedIndex:
    """A chunk's Message Index record for one channel, serialised with one ``struct.pack``.

    Stands in for `mcap.records.MessageIndex` in the writer's chunk builder (the writer only calls ``write``);
    the library's version makes two ``struct.pack`` + ``BytesIO.write`` calls per message. ``flat`` holds
    ``log_time, offset, log_time, offset, ...`` in the order the messages were added (as the library does).
    """

    __slots__ = ("arrays", "channel_id", "flat")

    def __init__(self, channel_id: int, flat: list[int]) -> None:
        self.channel_id, self.flat = channel_id, flat
        self.arrays: list[np.ndarray] | None = None  # entries added in bulk (`McapLog.append_records`), then flat

    def add_array(self, entries: np.ndarray) -> None:
        """Append ``log_time, offset, ...`` entries as a uint64 array (after those already held)."""
        if self.arrays is None:
            self.arrays = []
        if self.flat:
            self.arrays.append(np.array(self.flat, dtype="<u8"))
            self.flat = []
        self.arrays.append(entries)

    def write(self, stream: Any) -> None:
        if self.arrays is not None:
            parts = [*self.arrays, np.array(self.flat, dtype="<u8")] if self.flat else self.arrays
            data = parts[0] if len(parts) == 1 else np.concatenate(parts)
            n = len(data)
            stream.write(struct.pack("<BQHI", _OP_INDEX, 6 + 8 * n, self.channel_id, 8 * n) + data.tobytes())
            return
        n = len(self.flat)  # opcode, record length, channel id, byte length of the entries, the entries
        stream.write(struct.pack(f"<BQHI{n}Q", _OP_INDEX, 6 + 8 * n, self.channel_id, 8 * n, *self.flat))


class _ChunkSink:
    """Fast message path into the `mcap.writer.Writer`'s open chunk (mcap 1.x internals, checked on creation).

    `Writer.add_message` builds a `Message` object and makes five ``struct.pack`` and six buffer writes per
    message, and its chunk builder two more per message for the index. Here a message is one ``struct.pack``
    of its record header appended, with its JSON bytes, to a list; its (log time, offset) goes to a flat list
    per channel. `spill` hands the pending messages to the writer's chunk builder in one buffer write and the
    index as `_PackedIndex` records, and updates the builder's and the writer's statistics as
    ``add_message`` would have. The writer still does everything else: chunk records, compression, CRCs,
    chunk indexes, summary, footer. tests/unit/test_mcaplog_index.py checks that the file is byte for byte what
    ``Writer.add_message`` writes for the same calls.
    """

    __slots__ = ("builder", "bulk", "index", "n", "parts", "pos", "start", "stats")

    def __init__(self, builder: Any, stats: Any) -> None:
        self.builder, self.stats = builder, stats
        self.parts: list[bytes | memoryview] = []  # pending message records (header, data, ... or runs of records)
        self.n = 0  # pending messages
        self.index: dict[int, list[int]] = {}  # channel id -> log_time, offset, ... of the pending messages
        # (channel ids, log times, offsets) of pending messages added as runs of records (append_records)
        self.bulk: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self.pos = 0  # offset in the chunk's records of the next message
        self.start = 0  # offset of the first pending message

    @staticmethod
    def create(writer: Writer) -> _ChunkSink | None:
        """None when the installed mcap writer's internals are not the 1.x ones this relies on."""
        stats = getattr(writer, "_Writer__statistics", None)
        builder = getattr(writer, "_Writer__chunk_builder", None)
        buf = getattr(getattr(builder, "record_writer", None), "_buffer", None)
        if stats is None or builder is None or not isinstance(buf, io.BytesIO):
            return None
        needed = ("message_indices", "num_messages", "message_start_time", "message_end_time", "count")
        if not all(hasattr(builder, a) for a in needed):
            return None
        if not all(hasattr(stats, a) for a in ("message_count", "message_start_time", "message_end_time",
                                               "channel_message_counts")):  # fmt: skip
            return None
        return _ChunkSink(builder, stats)

    def begin(self) -> None:
        """Called before the first pending message: offsets continue after what the builder holds."""
        self.pos = self.start = self.builder.count

    def spill(self) -> int:
        """Move the pending messages into the writer's chunk builder; returns how many there were."""
        parts = self.parts
        if not parts:
            return 0
        b, st = self.builder, self.stats
        b.record_writer._buffer.write(b"".join(parts))  # replaced by the builder after each chunk
        n = self.n
        if self.bulk:
            lo, hi = self._index_bulk()
        else:
            lo, hi = self._index_flat()
        if b.num_messages == 0 or lo < b.message_start_time:
            b.message_start_time = lo
        b.message_end_time = max(b.message_end_time, hi)
        b.num_messages += n
        if st.message_count == 0 or lo < st.message_start_time:
            st.message_start_time = lo
        st.message_end_time = max(st.message_end_time, hi)
        st.message_count += n
        self.parts = []
        self.index = {}
        self.bulk = []
        self.n = 0
        return n

    def _index_flat(self) -> tuple[int, int]:
        """Index entries of messages added one by one: (lowest, highest log time)."""
        b, counts = self.builder, self.stats.channel_message_counts
        lo = hi = -1
        for ch, flat in self.index.items():
            times = flat[0::2]
            t_lo, t_hi = min(times), max(times)
            lo = t_lo if lo < 0 or t_lo < lo else lo
            hi = t_hi if t_hi > hi else hi
            counts[ch] += len(times)
            known = b.message_indices.get(ch)
            if isinstance(known, _PackedIndex):
                known.flat.extend(flat)
            else:
                b.message_indices[ch] = _PackedIndex(ch, flat)
        return lo, hi

    def _index_bulk(self) -> tuple[int, int]:
        """Index entries when runs of records were added: all pending messages at once, with numpy.

        The same entries in the same order as one by one: per channel in offset (= add) order, channels in
        the order of their first message.
        """
        segs = list(self.bulk)
        for channel, pairs in self.index.items():
            segs.append((np.full(len(pairs) // 2, channel, dtype=np.int64), np.array(pairs[0::2], dtype="<u8"),
                         np.array(pairs[1::2], dtype="<u8")))  # fmt: skip
        if len(segs) == 1:
            ch, t, off = segs[0]
        else:
            ch, t, off = (np.concatenate([s[k] for s in segs]) for k in range(3))
        if self.index:  # (runs alone are in offset order already)
            by_off = np.argsort(off, kind="stable")
            ch, t, off = ch[by_off], t[by_off], off[by_off]
        order = np.argsort(ch, kind="stable")  # per channel, still in offset order
        entries = np.empty((len(order), 2), dtype="<u8")
        entries[:, 0], entries[:, 1] = t[order], off[order]
        flat_entries = entries.reshape(-1)
        sorted_ch = ch[order]
        bounds = [0, *(np.flatnonzero(sorted_ch[1:] != sorted_ch[:-1]) + 1).tolist(), len(order)]
        groups = [(int(off[order[lo]]), int(sorted_ch[lo]), lo, hi) for lo, hi in itertools.pairwise(bounds)]
        b, counts = self.builder, self.stats.channel_message_counts
        for _, c, lo, hi in sorted(groups):  # channels in order of first appearance (lowest offset)
            counts[c] += hi - lo
            known = b.message_indices.get(c)
            if not isinstance(known, _PackedIndex):
                known = b.message_indices[c] = _PackedIndex(c, [])
            known.add_array(flat_entries[2 * lo : 2 * hi])
        return int(t.min()), int(t.max())


class _WriterTables:
    """The `mcap.writer.Writer`'s schema and channel tables (mcap 1.x internals, checked on creation), so that a
    channel can be declared with an id of our choosing (`McapLog.register_channel`, ``deferred``)."""

    __slots__ = ("builder", "channels", "schemas", "stats")

    def __init__(self, schemas: dict[int, Schema], channels: dict[int, Channel], builder: Any, stats: Any) -> None:
        self.schemas, self.channels, self.builder, self.stats = schemas, channels, builder, stats

    @staticmethod
    def create(writer: Writer) -> _WriterTables | None:
        """None when the installed mcap writer's internals are not the 1.x ones this relies on."""
        schemas = getattr(writer, "_Writer__schemas", None)
        channels = getattr(writer, "_Writer__channels", None)
        builder = getattr(writer, "_Writer__chunk_builder", None)
        stats = getattr(writer, "_Writer__statistics", None)
        if not (isinstance(schemas, dict) and isinstance(channels, dict) and builder is not None
                and hasattr(builder, "add_schema") and hasattr(builder, "add_channel")
                and hasattr(stats, "schema_count") and hasattr(stats, "channel_count")):  # fmt: skip
            return None
        return _WriterTables(schemas, channels, builder, stats)

    def add_schema(self, schema: Schema) -> None:
        """What ``Writer.register_schema`` does, with ``schema.id`` as given (into the open chunk)."""
        self.schemas[schema.id] = schema
        self.stats.schema_count += 1
        self.builder.add_schema(schema)

    def add_channel(self, channel: Channel) -> None:
        """What ``Writer.register_channel`` does, with ``channel.id`` as given (into the open chunk)."""
        self.channels[channel.id] = channel
        self.stats.channel_count += 1
        self.builder.add_channel(channel)

    def sort(self) -> None:
        """Order both tables by id, so that the summary lists them in the same order whatever order the
        channels got their first message in."""
        schemas, channels = sorted(self.schemas.items()), sorted(self.channels.items())
        self.schemas.clear()
        self.schemas.update(schemas)
        self.channels.clear()
        self.channels.update(channels)


class McapLog:
    """Writer of one run's MCAP log; use as a context manager so that the file is finalised on any exit.

    Not thread-safe: write from one thread (the recorder's receive loop).

    Args:
        path: output file (``<out>/run.mcap``); an existing file is an error unless ``overwrite``.
        chunk_size: message-record bytes per chunk, uncompressed. Bounds what a SIGKILL can lose (module doc).
        compression: chunk compression; zstd is smallest (22-35 B per ~100 B JSON message), none fastest.
        flush_interval_s: also close a chunk once it is this old (wall time), so a slow run loses little
            on a crash; ``None`` disables it.
        overwrite: replace an existing file.
        clock: monotonic clock in ns for the flush interval (injectable for tests).
    """

    def __init__(
        self,
        path: PathLike,
        *,
        chunk_size: int = 64 * 1024,
        compression: Literal["zstd", "lz4", "none"] = "zstd",
        flush_interval_s: float | None = 1.0,
        overwrite: bool = False,
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self.path = Path(path)
        if compression not in _COMPRESSION:
            raise McapLogError(
                f"{self.path}: compression must be one of {sorted(_COMPRESSION)}, not {compression!r}"
            )
        if chunk_size <= 0:
            raise McapLogError(
                f"{self.path}: chunk_size must be a positive number of bytes, not {chunk_size}"
            )
        if flush_interval_s is not None and not flush_interval_s > 0:
            raise McapLogError(f"{self.path}: flush_interval_s must be > 0 s or None, not {flush_interval_s}")
        self._chunk_size = chunk_size
        self._interval_ns = None if flush_interval_s is None else int(flush_interval_s * 1e9)
        self._clock = clock
        if not callable(getattr(Writer, "flush", None)):  # added in mcap 1.6 (foxglove/mcap#1839)
            raise McapLogError(
                f"{self.path}: the installed mcap package lacks Writer.flush; pip install 'mcap>=1.6'"
            )
        self._file = _WriteThroughFile(self.path, overwrite=overwrite)
        # The chunk size is enforced here (we need to know when a chunk closes); the writer never closes one.
        self._writer = Writer(
            self._file,  # type: ignore[arg-type]  # file-like: write and tell are all the writer uses
            chunk_size=2**62,
            compression=_COMPRESSION[compression],
        )
        self._writer.start(profile=PROFILE, library="cosim")
        self._sink = _ChunkSink.create(self._writer)
        # topic -> (channel id, schema name, schema bytes)
        self._topics: dict[str, tuple[int, str, bytes]] = {}
        self._channel_ids: set[int] = set()
        self._id_table: np.ndarray | None = None  # channel id -> registered (append_records' check)
        self._schemas: dict[tuple[str, bytes], int] = {}
        # deferred channels (`register_channel`): id -> (topic, schema id, metadata), until their first message
        self._undeclared: dict[int, tuple[str, int, dict[str, str]]] = {}
        self._declared_schemas: set[int] = set()
        self._declared_table: np.ndarray | None = None  # channel id -> declared in the file (append_records)
        self._internals = _WriterTables.create(self._writer)
        self._pending_bytes = 0  # message-record bytes in the open chunk
        self._chunk_started_ns = 0
        self._closed = False

    # -- context management
    def __enter__(self) -> McapLog:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def _check_open(self) -> None:
        if self._closed:
            raise McapLogError(f"{self.path}: the log is closed; open a new McapLog to write more")

    # -- channels
    def register_channel(
        self,
        topic: str,
        schema_name: str,
        json_schema: Mapping[str, Any],
        *,
        metadata: Mapping[str, str] | None = None,
        deferred: bool = False,
    ) -> int:
        """Register a channel (JSON messages described by an object-typed JSON Schema) and return its id.

        Ids are 1, 2, ... in registration order, schemas' ids likewise per distinct schema. A ``deferred``
        channel's Schema and Channel records are written just before its first message, so a channel that
        never carries one is not in the file (`close` lists such channels in the ``empty_channels`` metadata
        record); its id is still the one returned here. Registering the same topic again with the same schema
        returns the existing id; with a different schema it is an error, because one channel has one message
        type.
        """
        self._check_open()
        if json_schema.get("type") != "object":
            raise McapLogError(
                f"{self.path}: schema {schema_name!r} for {topic!r} is not object-typed; "
                "build it with schema_for(Model)"
            )
        data = json.dumps(json_schema, separators=(",", ":")).encode()
        known = self._topics.get(topic)
        if known is not None:
            if known[1:] != (schema_name, data):
                raise McapLogError(
                    f"{self.path}: topic {topic!r} is already registered with schema {known[1]!r}; "
                    "one channel carries one message type"
                )
            return known[0]
        schema_id = self._schemas.setdefault((schema_name, data), len(self._schemas) + 1)
        channel_id = len(self._topics) + 1
        self._topics[topic] = (channel_id, schema_name, data)
        self._channel_ids.add(channel_id)
        self._id_table = self._declared_table = None
        self._undeclared[channel_id] = (topic, schema_id, dict(metadata or {}))
        if not deferred or self._internals is None:  # (the mcap writer's own ids are in registration order)
            self._declare(channel_id)
        return channel_id

    def _declare(self, channel_id: int) -> None:
        """Write a registered channel's Schema (if new) and Channel records, after the pending messages."""
        topic, schema_id, metadata = self._undeclared.pop(channel_id)
        _, schema_name, data = self._topics[topic]
        if self._sink is not None:
            self._sink.spill()  # the schema and channel records go into the chunk after the pending messages
        tables = self._internals
        if tables is None:
            if schema_id not in self._declared_schemas:
                got_schema = self._writer.register_schema(schema_name, SCHEMA_ENCODING, data)
                assert got_schema == schema_id, (got_schema, schema_id)  # (both count in registration order)
            got = self._writer.register_channel(topic, MESSAGE_ENCODING, schema_id, metadata)
            assert got == channel_id, (got, channel_id)
        else:
            if schema_id not in self._declared_schemas:
                tables.add_schema(Schema(id=schema_id, name=schema_name, encoding=SCHEMA_ENCODING, data=data))
            tables.add_channel(Channel(id=channel_id, topic=topic, message_encoding=MESSAGE_ENCODING,
                                       schema_id=schema_id, metadata=metadata))
        self._declared_schemas.add(schema_id)
        self._declared_table = None

    def _declare_used(self, chans: np.ndarray) -> None:
        """Declare the deferred channels among ``chans`` (channel ids of messages about to be appended)."""
        table = self._declared_table
        if table is None or len(table) <= max(self._channel_ids):
            table = np.ones(max(self._channel_ids, default=0) + 1, dtype=bool)
            table[list(self._undeclared)] = False
            self._declared_table = table
        if not table[chans].all():
            for cid in np.unique(chans[~table[chans]]).tolist():
                self._declare(cid)

    def register_model(
        self, topic: str, model_cls: type[BaseModel], *, metadata: Mapping[str, str] | None = None
    ) -> int:
        """Declare a channel carrying ``model_cls`` messages (schema name = class name)."""
        return self.register_channel(topic, model_cls.__name__, schema_for(model_cls), metadata=metadata)

    def channel_id(self, topic: str) -> int:
        """Id of a registered topic; cache it for the hot path."""
        try:
            return self._topics[topic][0]
        except KeyError:
            raise McapLogError(
                f"{self.path}: topic {topic!r} is not registered; call register_channel first"
            ) from None

    # -- messages
    def write(
        self,
        channel: int | str,
        log_time_ns: int,
        publish_time_ns: int,
        data: bytes | Mapping[str, Any] | BaseModel,
        *,
        sequence: int = 0,
    ) -> None:
        """Append one message; bytes are stored as given (no re-serialisation), dicts and models JSON-encoded.

        ``log_time_ns`` is simulated time, ``publish_time_ns`` wall clock, both integer ns in [0, 2**64).
        """
        if self._closed:
            self._check_open()
        if channel.__class__ is str:
            channel_id = self.channel_id(channel)
        elif channel in self._channel_ids:
            channel_id = channel
        else:
            raise McapLogError(
                f"{self.path}: channel id {channel!r} is not registered; use register_channel's id"
            )
        if data.__class__ is not bytes:
            data = self._encode(channel, data)
        if self._undeclared and channel_id in self._undeclared:
            self._declare(channel_id)
        # checked before the mcap writer sees them: a struct error inside it would leave a half-added message
        if (
            log_time_ns.__class__ is not int
            or publish_time_ns.__class__ is not int
            or sequence.__class__ is not int
        ):
            log_time_ns, publish_time_ns = self._as_ns(log_time_ns), self._as_ns(publish_time_ns)
            sequence = self._as_ns(sequence)
        if not (0 <= log_time_ns < _U64 and 0 <= publish_time_ns < _U64 and 0 <= sequence < _U32):
            raise McapLogError(
                f"{self.path}: times must be integer ns in [0, 2**64) and sequence in [0, 2**32), got "
                f"log_time_ns={log_time_ns}, publish_time_ns={publish_time_ns}, sequence={sequence}"
            )
        sink = self._sink
        if sink is None:
            if self._pending_bytes == 0:
                self._chunk_started_ns = self._clock()
            self._writer.add_message(channel_id, log_time_ns, data, publish_time_ns, sequence)
            self._pending_bytes += _MESSAGE_RECORD_OVERHEAD + len(data)
        else:
            if not sink.parts:
                sink.begin()
                if self._pending_bytes == 0:
                    self._chunk_started_ns = self._clock()
            pos = sink.pos
            head = _MESSAGE_HEAD.pack(
                _OP_MESSAGE, 22 + len(data), channel_id, sequence, log_time_ns, publish_time_ns
            )
            sink.parts += (head, data)
            sink.n += 1
            sink.pos = pos + _MESSAGE_RECORD_OVERHEAD + len(data)
            flat = sink.index.get(channel_id)
            if flat is None:
                sink.index[channel_id] = [log_time_ns, pos]
            else:
                flat += (log_time_ns, pos)
            self._pending_bytes += _MESSAGE_RECORD_OVERHEAD + len(data)
        if self._pending_bytes >= self._chunk_size or (
            self._interval_ns is not None and self._clock() - self._chunk_started_ns >= self._interval_ns
        ):
            self.flush()

    def write_many(self, log_time_ns: int, publish_time_ns: int, messages: Iterable[tuple[int, bytes]]) -> int:
        """Append several messages with the same times: ``(channel id, JSON bytes)`` each; returns how many.

        The recorder's path (one frame of one federate): the times are checked once, each channel id and
        payload type once per message, and the chunk size and age once per call, so a chunk may exceed
        ``chunk_size`` by the messages of one call. Same result in the file as `write` for each message
        (sequence 0). A bad message raises `McapLogError`; the messages before it in the call are kept.
        """
        if self._closed:
            self._check_open()
        if log_time_ns.__class__ is not int or publish_time_ns.__class__ is not int:
            log_time_ns, publish_time_ns = self._as_ns(log_time_ns), self._as_ns(publish_time_ns)
        if not (0 <= log_time_ns < _U64 and 0 <= publish_time_ns < _U64):
            raise McapLogError(
                f"{self.path}: times must be integer ns in [0, 2**64), got "
                f"log_time_ns={log_time_ns}, publish_time_ns={publish_time_ns}"
            )
        if self._undeclared:
            messages = list(messages)
            for channel_id, _ in messages:
                if channel_id.__class__ is int and channel_id in self._undeclared:
                    self._declare(channel_id)
        sink = self._sink
        if sink is None:
            n = 0
            for channel_id, data in messages:
                if data.__class__ is not bytes:
                    self._bad_message(channel_id, data)
                self.write(channel_id, log_time_ns, publish_time_ns, data)
                n += 1
            return n
        ids, parts, index, pack = self._channel_ids, sink.parts, sink.index, _MESSAGE_HEAD.pack
        if not parts:
            sink.begin()
            if self._pending_bytes == 0:
                self._chunk_started_ns = self._clock()
        pos = start = sink.pos
        n = len(parts)
        try:
            for channel_id, data in messages:
                if channel_id.__class__ is not int or channel_id not in ids or data.__class__ is not bytes:
                    self._bad_message(channel_id, data)
                parts += (pack(_OP_MESSAGE, 22 + len(data), channel_id, 0, log_time_ns, publish_time_ns), data)
                flat = index.get(channel_id)
                if flat is None:
                    index[channel_id] = [log_time_ns, pos]
                else:
                    flat += (log_time_ns, pos)
                pos += _MESSAGE_RECORD_OVERHEAD + len(data)
        finally:  # what was appended stays consistent (a bad message raises after the good ones before it)
            sink.pos = pos
            sink.n += (len(parts) - n) // 2
            self._pending_bytes += pos - start
        if self._pending_bytes >= self._chunk_size or (
            self._interval_ns is not None and self._clock() - self._chunk_started_ns >= self._interval_ns
        ):
            self.flush()
        return (len(parts) - n) // 2

    def append_records(self, records: bytes | memoryview, scan: MessageRecords) -> int:
        """Append MCAP Message records built elsewhere: ``records``, with ``scan`` saying where each one is
        (`federates.recording.batch.assemble` gives both; `federates.recording.records.scan_message_records`
        checks others).

        The recorder's path: it builds a run's records with numpy (`assemble`), so that here the run costs a
        few numpy operations instead of Python work per message. The records are stored as given; their channel
        ids must be registered. Chunks close as with `write` (as soon as one holds ``chunk_size`` bytes of
        records: a run is split at record boundaries) and, when older than ``flush_interval_s``, at the end
        of the call. Returns how many messages were added.
        """
        if self._closed:
            self._check_open()
        sink = self._sink
        n = len(scan.offsets)
        if n == 0:
            return 0
        chans = scan.channels
        table = self._id_table
        if table is None or len(table) <= max(self._channel_ids):
            table = self._id_table = np.zeros(max(self._channel_ids, default=0) + 1, dtype=bool)
            table[list(self._channel_ids)] = True
        if int(chans.min()) < 0 or int(chans.max()) >= len(table) or not table[chans].all():
            bad = sorted(set(chans.tolist()) - self._channel_ids)
            raise McapLogError(f"{self.path}: channel ids {bad} are not registered; use register_channel's ids")
        if self._undeclared:
            self._declare_used(chans)
        if sink is None:  # an mcap writer whose internals we do not know: one message at a time
            for k in range(n):
                o = int(scan.offsets[k])
                _, size, ch, seq, log_time, publish = _MESSAGE_HEAD.unpack_from(records, o)
                data = bytes(records[o + _MESSAGE_RECORD_OVERHEAD : o + 9 + size])
                self.write(ch, log_time, publish, data, sequence=seq)
            return n
        ends = scan.offsets + scan.lengths
        done = 0
        while done < n:
            if not sink.parts:
                sink.begin()
                if self._pending_bytes == 0:
                    self._chunk_started_ns = self._clock()
            base = int(scan.offsets[done])
            # records up to the first that fills the chunk (as `write` would close it after that one)
            room = self._chunk_size - self._pending_bytes
            stop = min(n, int(np.searchsorted(ends[done:] - base, room, side="left")) + done + 1)
            end = int(ends[stop - 1])
            sink.parts.append(records[base:end] if base or end != len(records) else records)
            sink.bulk.append(
                (
                    scan.channels[done:stop],
                    scan.log_times[done:stop],
                    (scan.offsets[done:stop] - base + sink.pos).astype("<u8"),
                )
            )
            sink.pos += end - base
            sink.n += stop - done
            self._pending_bytes += end - base
            done = stop
            if self._pending_bytes >= self._chunk_size:
                self.flush()
        if self._pending_bytes and self._interval_ns is not None and (
            self._clock() - self._chunk_started_ns >= self._interval_ns
        ):
            self.flush()
        return n

    def _bad_message(self, channel_id: object, data: object) -> None:
        if channel_id.__class__ is not int or channel_id not in self._channel_ids:
            raise McapLogError(
                f"{self.path}: channel id {channel_id!r} is not registered; use register_channel's id"
            )
        raise McapLogError(
            f"{self.path}: write_many takes JSON bytes, not {type(data).__name__}; encode it (or use write)"
        )

    def _encode(self, channel: int | str, data: object) -> bytes:
        if isinstance(data, BaseModel):
            return data.model_dump_json().encode()
        if isinstance(data, Mapping):
            try:
                return json.dumps(data, separators=(",", ":"), allow_nan=False).encode()
            except (TypeError, ValueError) as exc:
                raise McapLogError(
                    f"{self.path}: message for {channel!r} is not JSON-serialisable: {exc}"
                ) from exc
        if isinstance(data, bytearray | memoryview):
            return bytes(data)
        raise McapLogError(
            f"{self.path}: message for {channel!r} must be bytes (JSON), a dict or a pydantic model, "
            f"not {type(data).__name__}"
        )

    def _as_ns(self, value: Any) -> int:
        try:
            return operator.index(value)  # int subclasses, numpy integers, objects with __index__
        except TypeError:
            raise McapLogError(
                f"{self.path}: times are integer nanoseconds, got {value!r} ({type(value).__name__}); "
                "convert seconds with round(t_s * 1e9)"
            ) from None

    def flush(self, *, fsync: bool = False) -> None:
        """Close the open chunk and hand it to the kernel; with ``fsync`` also force it to disk."""
        self._check_open()
        if self._sink is not None:
            self._sink.spill()
        self._writer.flush()
        self._pending_bytes = 0
        if fsync:
            self._file.fsync()

    # -- metadata and attachments
    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Add a metadata record (written through at once). MCAP metadata values are strings only."""
        self._check_open()
        bad = [
            f"{k!r}: {type(v).__name__}"
            for k, v in data.items()
            if not (isinstance(k, str) and isinstance(v, str))
        ]
        if bad:
            raise McapLogError(
                f"{self.path}: metadata {name!r} must map str to str; convert these entries (e.g. with "
                f"json.dumps): {', '.join(bad)}"
            )
        self._writer.add_metadata(name, dict(data))

    def add_attachment(
        self,
        name: str,
        data: bytes,
        media_type: str,
        *,
        log_time_ns: int | None = None,
        create_time_ns: int = 0,
    ) -> None:
        """Attach a file (e.g. the scenario YAML, ``application/yaml``); written through at once."""
        self._check_open()
        if not isinstance(data, bytes | bytearray):
            raise McapLogError(f"{self.path}: attachment {name!r} must be bytes; encode text with .encode()")
        log_time = time.time_ns() if log_time_ns is None else self._as_ns(log_time_ns)
        self._writer.add_attachment(create_time_ns, log_time, name, media_type, bytes(data))

    def close(self) -> None:
        """Write the last chunk, the summary and the index; idempotent."""
        if self._closed:
            return
        self._closed = True
        if self._file.failed is not None:  # (already raised: what was written stays, unfinalised)
            self._file.close()
            return
        try:
            if self._sink is not None:
                self._sink.spill()
            if self._undeclared:  # (deferred channels that never carried a message)
                self._writer.add_metadata(EMPTY_CHANNELS, {
                    topic: json.dumps([self._topics[topic][1], json.loads(self._topics[topic][2])])
                    for topic, _, _ in self._undeclared.values()
                })
            if self._internals is not None:
                self._internals.sort()
            self._writer.finish()
        finally:
            self._file.close()


# ------------------------------------------------------------------------------------------------ reading


@dataclass(frozen=True, slots=True)
class LogMessage:
    """One recorded message, decoded."""

    topic: str
    log_time_ns: int  # simulated time
    publish_time_ns: int  # wall clock at publication
    data: Any  # decoded JSON (a dict for cosim messages)


@dataclass(frozen=True, slots=True)
class RawLogMessage:
    """One recorded message as stored: the JSON bytes exactly as published (for replay, byte comparison)."""

    topic: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes
    schema_name: str
    sequence: int


@dataclass(frozen=True, slots=True)
class ChannelInfo:
    topic: str
    schema_name: str
    message_encoding: str
    message_count: int
    metadata: Mapping[str, str] = field(default_factory=dict)  # as given to register_channel


@dataclass(frozen=True, slots=True)
class MetadataRecord:
    name: str
    data: Mapping[str, str]


@dataclass(frozen=True, slots=True)
class AttachmentInfo:
    name: str
    media_type: str
    size_bytes: int


@dataclass(frozen=True, slots=True)
class LogSummary:
    """What ``cosim inspect`` shows; ``finalized`` is false when the writer died (then read by streaming)."""

    path: Path
    finalized: bool
    message_count: int
    start_ns: int | None
    end_ns: int | None
    channels: tuple[ChannelInfo, ...]
    metadata: tuple[MetadataRecord, ...] = field(default=())
    attachments: tuple[AttachmentInfo, ...] = field(default=())

    def describe(self) -> str:
        """Plain-text report, one channel per line."""
        state = "finalized" if self.finalized else "NOT finalized (writer died; complete chunks shown)"
        if self.start_ns is None or self.end_ns is None:
            span = "no messages"
        else:
            span = f"t = {_ns_to_s(self.start_ns)} s .. {_ns_to_s(self.end_ns)} s"
        lines = [
            f"{self.path}: {state}",
            f"{self.message_count} messages on {len(self.channels)} channels, {span}",
        ]
        width = max((len(c.topic) for c in self.channels), default=0)
        lines += [f"  {c.topic:<{width}}  {c.message_count:>9}  {c.schema_name}" for c in self.channels]
        for record in self.metadata:
            if record.name == EMPTY_CHANNELS:  # (its values are schemas: the topics say enough)
                lines.append("planned, no messages (not in the file): " + ", ".join(sorted(record.data)))
                continue
            lines.append(f"metadata {record.name}: " + ", ".join(f"{k}={v}" for k, v in record.data.items()))
        lines += [f"attachment {a.name} ({a.media_type}, {a.size_bytes} B)" for a in self.attachments]
        return "\n".join(lines)


class _StrictStream:
    """A file whose short reads raise `EndOfFile`, so a record cut off by a crash is never half-parsed."""

    def __init__(self, raw: Any) -> None:
        self._raw = raw

    def read(self, n: int = -1) -> bytes:
        data = self._raw.read(n)
        if n >= 0 and len(data) < n:
            raise EndOfFile()
        return data


def _is_finalized(path: Path) -> bool:
    """True when the file ends with a readable footer and magic (its writer called close)."""
    with path.open("rb") as f:
        if _read_magic(f, path) and f.seek(0, os.SEEK_END) >= 2 * len(_MAGIC):
            f.seek(-len(_MAGIC), os.SEEK_END)
            if f.read() == _MAGIC:
                f.seek(0)
                try:
                    make_reader(f).get_summary()
                except (McapError, EndOfFile, ValueError, OSError):
                    return False
                return True
    return False


def _read_magic(f: Any, path: Path) -> bool:
    head = f.read(len(_MAGIC))
    if head != _MAGIC:
        raise McapLogError(
            f"{path}: not an MCAP file (bad magic {head!r}); pass a .mcap log written by cosim"
        )
    return True


def _stream_records(path: Path) -> Iterator[Any]:
    """Records of a possibly truncated file in file order, stopping cleanly at the first incomplete record."""
    with path.open("rb") as f:
        reader = StreamReader(_StrictStream(f), validate_crcs=True)  # type: ignore[arg-type]
        try:
            yield from reader.records
        except EndOfFile:
            return
        except McapError as exc:
            raise McapLogError(
                f"{path}: corrupt record in the data section ({exc}); the file is damaged"
            ) from exc


def _raw_messages(
    path: Path, topics: Iterable[str] | None, *, tolerate_truncation: bool, time_order: bool
) -> Iterator[tuple[Channel, Schema | None, Message]]:
    wanted = None if topics is None else set(topics)
    if _is_finalized(path):
        with path.open("rb") as f:
            reader = make_reader(f, validate_crcs=True)
            try:
                # A log that declares itself time-ordered (cosim's recorder) streams in file order, checked as
                # it goes; any other log gets the reader's log-time merge (correct, ~5x slower: it compares
                # messages in Python)
                window = _declared_window(reader) if time_order else None
                declared = window is not None
                summary = reader.get_summary() if declared else None
                if summary is not None and summary.chunk_indexes:
                    items = _chunk_messages(f, summary, wanted)
                else:
                    items = reader.iter_messages(
                        topics=None if wanted is None else sorted(wanted),
                        log_time_order=time_order and not declared,
                    )
                if not declared:
                    for schema, channel, message in items:
                        yield channel, schema, message
                else:
                    yield from _in_windows(path, items, window or 1)
            except McapError as exc:
                raise McapLogError(f"{path}: cannot read messages ({exc}); the file is damaged") from exc
        return
    if not tolerate_truncation:
        raise TruncatedLogError(
            f"{path}: log was not finalised (its writer died before close); pass tolerate_truncation=True "
            "to read its complete chunks"
        )
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    found: list[tuple[Channel, Schema | None, Message]] = []
    for record in _stream_records(path):
        if isinstance(record, Message):
            channel = channels[record.channel_id]
            if wanted is None or channel.topic in wanted:
                found.append((channel, schemas.get(channel.schema_id), record))
        elif isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Schema):
            schemas[record.id] = record
    if time_order:
        found.sort(key=lambda item: item[2].log_time)  # stable: file order within one time
    yield from found


_MESSAGE_BODY = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_RECORD_HEAD = struct.Struct("<BQ")  # opcode, record length


def _chunk_messages(f: Any, summary: Any, wanted: set[str] | None) -> Iterator[tuple[Schema | None, Channel, Message]]:
    """The messages of a log's chunks in file order, parsed with one ``struct`` call per record; yields
    ``(schema, channel, message)`` as `McapReader.iter_messages` does.

    The mcap reader's own loop (`McapReader.iter_messages` → ``breakup_chunk``) builds each record through
    ~10 small stream reads a message, several times slower than splitting the chunk here
    (bench/RESULTS_recording.md, "Reading a log"). Here the library still reads the summary and each
    chunk record; this only splits the decompressed chunk (CRC checked) into records. Chunks holding none of
    ``wanted`` are skipped by their index. tests/unit/test_mcaplog.py compares it message for message with the
    library's reader.
    """
    channels, schemas = summary.channels, summary.schemas
    ids = None if wanted is None else {i for i, c in channels.items() if c.topic in wanted}
    body_of, head_of = _MESSAGE_BODY.unpack_from, _RECORD_HEAD.unpack_from
    op_message = int(Opcode.MESSAGE)
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        if ids is not None and ids.isdisjoint(ci.message_index_offsets):
            continue
        f.seek(ci.chunk_start_offset + 1 + 8)
        data = _chunk_data(Chunk.read(ReadDataStream(f)))
        pos, end = 0, len(data)
        while pos < end:
            if pos + 9 > end:
                raise McapError(f"chunk at offset {ci.chunk_start_offset}: truncated record header")
            op, length = head_of(data, pos)
            body = pos + 9
            pos = body + length
            if pos > end:
                raise McapError(f"chunk at offset {ci.chunk_start_offset}: record runs past the chunk's end")
            if op != op_message:
                continue  # (schema and channel records: the summary has them all)
            if length < 22:
                raise McapError(f"chunk at offset {ci.chunk_start_offset}: message record of {length} bytes")
            ch, seq, log_time, publish_time = body_of(data, body)
            if ids is not None and ch not in ids:
                continue
            channel = channels.get(ch)
            if channel is None:
                raise McapError(f"chunk at offset {ci.chunk_start_offset}: message on unknown channel {ch}")
            yield (schemas.get(channel.schema_id), channel,
                   Message(channel_id=ch, log_time=log_time, data=data[body + 22:pos], publish_time=publish_time,
                           sequence=seq))


def _chunk_data(chunk: Chunk) -> bytes:
    """A chunk's records, decompressed and CRC-checked by the mcap library (`get_chunk_data_stream`)."""
    try:
        stream, length = get_chunk_data_stream(chunk, validate_crc=True)
        return stream.read(length)
    except McapError:
        raise
    except Exception as exc:  # (a CRC mismatch, zstandard.ZstdError, lz4's RuntimeError)
        raise McapError(f"damaged chunk ({exc})") from exc


def damaged_chunks(path: PathLike) -> list[str]:
    """Every chunk of a log that cannot be trusted, one line each naming it (number, byte offset, what is
    wrong); ``[]`` for a sound log. Each chunk is read, decompressed and its CRC checked; in a finalised log
    by its index (a chunk overwritten, or another writer's record where the index says a chunk starts, is
    found), in an unfinalised one in file order up to its last complete record. A non-MCAP file raises
    `McapLogError`.
    """
    p = Path(path)
    problems: list[str] = []
    if _is_finalized(p):
        with p.open("rb") as f:
            summary = make_reader(f).get_summary()
            size = f.seek(0, os.SEEK_END)
            indexes = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset) if summary else []
            for k, ci in enumerate(indexes, 1):
                where = f"chunk {k} of {len(indexes)} at byte {ci.chunk_start_offset}"
                if ci.chunk_start_offset + ci.chunk_length > size:
                    problems.append(f"{where}: runs past the end of the file")
                    continue
                f.seek(ci.chunk_start_offset)
                head = f.read(9)
                if len(head) < 9 or head[0] != int(Opcode.CHUNK):
                    problems.append(f"{where}: no chunk record there (overwritten, or written by another process)")
                    continue
                try:
                    data = _chunk_data(Chunk.read(ReadDataStream(f)))
                except (McapError, EndOfFile, ValueError, struct.error) as exc:
                    problems.append(f"{where}: {exc}")
                    continue
                if len(data) != ci.uncompressed_size:
                    problems.append(f"{where}: {len(data)} bytes of records, its index says {ci.uncompressed_size}")
        return problems
    with p.open("rb") as f:
        _read_magic(f, p)
        f.seek(0)
        reader = StreamReader(_StrictStream(f), emit_chunks=True, validate_crcs=True)  # type: ignore[arg-type]
        chunks = 0
        try:
            for record in reader.records:
                if isinstance(record, Chunk):
                    chunks += 1
                    try:
                        _chunk_data(record)
                    except McapError as exc:  # (its framing held: the next chunks can still be checked)
                        problems.append(f"chunk {chunks} (ending at byte {f.tell()}, log not finalised): {exc}")
        except EndOfFile:
            pass
        except (McapError, ValueError, struct.error) as exc:
            problems.append(f"chunk {chunks + 1} (after byte {f.tell()}, log not finalised): {exc}")
    return problems


def _declared_window(reader: Any) -> int | None:
    """The file's declared order: 0 for plain log-time order (`TIME_ORDERED`), the window in ns for
    `time_windows`, None when it declares none."""
    try:
        for m in reader.iter_metadata():
            if m.name != TIME_ORDERED[0]:
                continue
            data = dict(m.metadata)
            if data == TIME_ORDERED[1]:
                return 0
            if data.get("messages") == "log_time windows" and str(data.get("window_ns", "")).isdigit():
                return int(data["window_ns"]) or None
    except McapError:
        return None
    return None


def _in_windows(
    path: Path, items: Iterable[tuple[Schema | None, Channel, Message]], window: int
) -> Iterator[tuple[Channel, Schema | None, Message]]:
    """A file declared in windows of log time (window 1: plain log-time order) in log-time order: each window
    sorted (stable), and checked that no window comes back after a later one."""
    group: list[tuple[Channel, Schema | None, Message]] = []
    current = -1
    for schema, channel, message in items:
        w = message.log_time // window
        if w != current:
            if w < current:
                what = "log-time order" if window == 1 else f"windows of {window} ns of log time"
                raise McapLogError(
                    f"{path}: declares its messages in {what}, but {channel.topic!r} at {message.log_time} ns "
                    f"follows one at {group[-1][2].log_time} ns; read it with time_order=False"
                )
            if window > 1 and len(group) > 1:
                group.sort(key=_log_time)
            yield from group
            group, current = [], w
        group.append((channel, schema, message))
    if window > 1 and len(group) > 1:
        group.sort(key=_log_time)
    yield from group


def _log_time(item: tuple[Channel, Schema | None, Message]) -> int:
    return item[2].log_time


def _decode(path: Path, channel: Channel, message: Message) -> Any:
    if channel.message_encoding != MESSAGE_ENCODING:
        raise McapLogError(
            f"{path}: channel {channel.topic!r} has message encoding {channel.message_encoding!r}; "
            "cosim logs carry JSON"
        )
    try:
        return orjson.loads(message.data)
    except ValueError as exc:
        raise McapLogError(
            f"{path}: message on {channel.topic!r} at log_time {message.log_time} ns is not valid JSON: {exc}"
        ) from exc


def iter_messages(
    path: PathLike, topics: Iterable[str] | None = None, *, tolerate_truncation: bool = True
) -> Iterator[LogMessage]:
    """Decoded messages in log-time (simulated-time) order, optionally only on ``topics``.

    A finalised log is read through its index; an unfinalised one (writer killed) is streamed and yields
    everything in its complete chunks, unless ``tolerate_truncation`` is false (then `TruncatedLogError`).
    """
    p = Path(path)
    for channel, _, message in _raw_messages(
        p, topics, tolerate_truncation=tolerate_truncation, time_order=True
    ):
        yield LogMessage(channel.topic, message.log_time, message.publish_time, _decode(p, channel, message))


def iter_raw_messages(
    path: PathLike,
    topics: Iterable[str] | None = None,
    *,
    tolerate_truncation: bool = True,
    time_order: bool = True,
) -> Iterator[RawLogMessage]:
    """Like `iter_messages` but undecoded: replay republishes these bytes without re-serialising them.

    ``time_order=False`` yields file (write) order, which keeps apart what one log time cannot: the recorder
    writes a frame's values before its ``@time`` record, and init values share log time 0 with step 0.
    """
    p = Path(path)
    for channel, schema, message in _raw_messages(
        p, topics, tolerate_truncation=tolerate_truncation, time_order=time_order
    ):
        yield RawLogMessage(
            channel.topic,
            message.log_time,
            message.publish_time,
            message.data,
            "" if schema is None else schema.name,
            message.sequence,
        )


def channel_schemas(path: PathLike) -> dict[str, tuple[str, dict[str, Any]]]:
    """``topic -> (schema name, JSON Schema)`` of every channel, also of an unfinalised log."""
    p = Path(path)
    out: dict[str, tuple[str, dict[str, Any]]] = {}
    schemas: dict[int, Schema] = {}
    channels: list[Channel] = []
    if _is_finalized(p):
        with p.open("rb") as f:
            summary = make_reader(f).get_summary()
        if summary is not None:
            schemas, channels = dict(summary.schemas), list(summary.channels.values())
    else:
        for record in _stream_records(p):
            if isinstance(record, Channel):
                channels.append(record)
            elif isinstance(record, Schema):
                schemas[record.id] = record
    for ch in channels:
        sc = schemas.get(ch.schema_id)
        if sc is None or sc.encoding != SCHEMA_ENCODING:
            continue
        try:
            out[ch.topic] = (sc.name, json.loads(sc.data))
        except ValueError as exc:
            raise McapLogError(f"{p}: schema of {ch.topic!r} is not valid JSON ({exc})") from exc
    return out


def read_messages(
    path: PathLike, *, topics: Iterable[str] | None = None, tolerate_truncation: bool = True
) -> list[LogMessage]:
    """All (complete) messages of a log in log-time order; see `iter_messages`."""
    return list(iter_messages(path, topics, tolerate_truncation=tolerate_truncation))


def summarize(path: PathLike) -> LogSummary:
    """Channels with message counts and schema names, time range, metadata and attachments of a log."""
    p = Path(path)
    if _is_finalized(p):
        with p.open("rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is not None and summary.statistics is not None:
                stats = summary.statistics
                channels = tuple(
                    ChannelInfo(
                        ch.topic,
                        summary.schemas[ch.schema_id].name if ch.schema_id in summary.schemas else "",
                        ch.message_encoding,
                        stats.channel_message_counts.get(ch.id, 0),
                        dict(ch.metadata),
                    )
                    for ch in summary.channels.values()
                )
                empty = stats.message_count == 0
                return LogSummary(
                    path=p,
                    finalized=True,
                    message_count=stats.message_count,
                    start_ns=None if empty else stats.message_start_time,
                    end_ns=None if empty else stats.message_end_time,
                    channels=tuple(sorted(channels, key=lambda c: c.topic)),
                    metadata=tuple(MetadataRecord(m.name, m.metadata) for m in reader.iter_metadata()),
                    attachments=tuple(
                        AttachmentInfo(a.name, a.media_type, a.data_size) for a in summary.attachment_indexes
                    ),
                )
        finalized = True  # finalised but without statistics (not written by cosim): count by streaming
    else:
        finalized = False
    return _summarize_by_streaming(p, finalized)


def _summarize_by_streaming(path: Path, finalized: bool) -> LogSummary:
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    counts: dict[int, int] = {}
    metadata: list[MetadataRecord] = []
    attachments: list[AttachmentInfo] = []
    start: int | None = None
    end: int | None = None
    for record in _stream_records(path):
        if isinstance(record, Message):
            counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
            t = record.log_time
            start = t if start is None or t < start else start
            end = t if end is None or t > end else end
        elif isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Metadata):
            metadata.append(MetadataRecord(record.name, record.metadata))
        elif isinstance(record, Attachment):
            attachments.append(AttachmentInfo(record.name, record.media_type, len(record.data)))
    infos = tuple(
        sorted(
            (
                ChannelInfo(
                    ch.topic,
                    schemas[ch.schema_id].name if ch.schema_id in schemas else "",
                    ch.message_encoding,
                    counts.get(ch.id, 0),
                    dict(ch.metadata),
                )
                for ch in channels.values()
            ),
            key=lambda c: c.topic,
        )
    )
    return LogSummary(
        path, finalized, sum(counts.values()), start, end, infos, tuple(metadata), tuple(attachments)
    )


# ------------------------------------------------------------------------------------------------ CSV export


def _ns_to_s(ns: int) -> str:
    """Exact decimal seconds of an integer ns time (no float rounding): 1_500_000_000 -> '1.5'."""
    sign = "-" if ns < 0 else ""
    whole, frac = divmod(abs(ns), 1_000_000_000)
    return f"{sign}{whole}.{frac:09d}".rstrip("0").rstrip(".") if frac else f"{sign}{whole}"


def _flatten(value: Any, prefix: str, out: dict[str, Any]) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            _flatten(v, f"{prefix}{k}.", out)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _flatten(v, f"{prefix}{i}.", out)
    else:
        out[prefix[:-1] or "value"] = value


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if value is True:
        return "true"
    if value is False:
        return "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


_UNSAFE = re.compile(r"[^A-Za-z0-9_.@-]+")


def export_csv(path: PathLike, out_dir: PathLike, *, topics: Iterable[str] | None = None) -> list[Path]:
    """Write one CSV per channel into ``out_dir``; return the files in topic order.

    File name: the topic with ``/`` as ``__`` (``grid/gfm/gfm1`` -> ``grid__gfm__gfm1.csv``,
    ``grid/@time`` -> ``grid__@time.csv``). First column ``t_s`` (simulated time, exact decimal seconds), then
    the message fields flattened with dots (``a.b``, list items ``a.0``), columns in first-seen order, empty
    cells where a message lacks a field. One row per time: a federate's initial value (initialisation mode)
    and its value at step 0 are both recorded at log time 0, and the file keeps the later, the value in effect
    once the run is under way (`iter_messages` yields both).
    """
    p, out = Path(path), Path(out_dir)
    columns: dict[str, dict[str, None]] = {}  # topic -> ordered set of columns
    for msg in iter_messages(p, topics):
        flat: dict[str, Any] = {}
        _flatten(msg.data, "", flat)
        columns.setdefault(msg.topic, {}).update(dict.fromkeys(flat))
    names: dict[str, Path] = {}
    for topic in sorted(columns):
        target = out / (_UNSAFE.sub("_", topic.replace("/", "__")) + ".csv")
        if target in names.values():
            raise McapLogError(f"{p}: topics {topic!r} and another map to the same CSV name {target.name}")
        names[topic] = target
    out.mkdir(parents=True, exist_ok=True)
    files = {topic: target.open("w", newline="", encoding="utf-8") for topic, target in names.items()}
    try:
        writers = {topic: csv.writer(fh) for topic, fh in files.items()}
        for topic, cols in columns.items():
            writers[topic].writerow(["t_s", *cols])
        last: dict[str, tuple[int, dict[str, Any]]] = {}  # topic -> its latest row, written once time moves on

        def emit(topic: str, t: int, row: dict[str, Any]) -> None:
            writers[topic].writerow([_ns_to_s(t), *(_cell(row.get(c)) for c in columns[topic])])

        for msg in iter_messages(p, topics):
            flat = {}
            _flatten(msg.data, "", flat)
            held = last.get(msg.topic)
            if held is not None and held[0] != msg.log_time_ns:
                emit(msg.topic, *held)
            last[msg.topic] = (msg.log_time_ns, flat)
        for topic, held in last.items():
            emit(topic, *held)
    finally:
        for fh in files.values():
            fh.close()
    return [names[t] for t in sorted(names)]


# ------------------------------------------------------------------------------------------------ validation

def schema_errors(schema: Mapping[str, Any], instance: Any) -> list[str]:
    """Why ``instance`` violates the JSON Schema ``schema`` (empty when valid), one line per problem: the path in
    the instance, then the `jsonschema` library's message (draft 2020-12, what pydantic emits)."""
    out = []
    for err in sorted(_validator(schema).iter_errors(instance), key=lambda e: [str(p) for p in e.absolute_path]):
        where = ".".join(str(p) for p in err.absolute_path)
        out.append(f"{where}: {err.message}" if where else err.message)
    return out


_VALIDATORS: dict[str, Any] = {}


def _validator(schema: Mapping[str, Any]) -> Any:
    """A compiled `jsonschema` validator, one per distinct schema (a log has one schema per channel)."""
    from jsonschema import Draft202012Validator

    key = json.dumps(schema, sort_keys=True)
    v = _VALIDATORS.get(key)
    if v is None:
        v = _VALIDATORS[key] = Draft202012Validator(schema)
    return v


def validate(path: PathLike, *, require_finalized: bool = True, max_problems: int = 100) -> list[str]:
    """Check every message against its channel's JSON Schema; return the problems (empty: the log is valid).

    Also reports channels without a JSON Schema or with another encoding, invalid schemas, undecodable JSON
    and, with ``require_finalized``, a log whose writer died. Messages are checked with the `jsonschema`
    library.
    Stops collecting after ``max_problems`` (the last entry then says how many more there were).
    """
    p = Path(path)
    problems: list[str] = []
    if require_finalized and not _is_finalized(p):
        problems.append(f"{p}: not finalised (writer died before close); summary and index are missing")
    parsed: dict[int, dict[str, Any] | None] = {}
    dropped = 0
    for channel, schema, message in _raw_messages(p, None, tolerate_truncation=True, time_order=False):
        if channel.id not in parsed:
            parsed[channel.id] = _channel_schema(p, channel, schema, problems)
        json_schema = parsed[channel.id]
        if json_schema is None:
            continue
        try:
            instance = json.loads(message.data)
        except ValueError as exc:
            found = [f"not valid JSON ({exc})"]
        else:
            found = schema_errors(json_schema, instance)
        for text in found:
            if len(problems) < max_problems:
                problems.append(f"{channel.topic} @ {_ns_to_s(message.log_time)} s: {text}")
            else:
                dropped += 1
    if dropped:
        problems.append(f"... and {dropped} more problems")
    return problems


def _channel_schema(
    path: Path, channel: Channel, schema: Schema | None, problems: list[str]
) -> dict[str, Any] | None:
    topic = channel.topic
    if channel.message_encoding != MESSAGE_ENCODING:
        problems.append(
            f"{topic}: message encoding {channel.message_encoding!r}, expected {MESSAGE_ENCODING!r}"
        )
        return None
    if schema is None or schema.encoding != SCHEMA_ENCODING:
        problems.append(f"{topic}: no {SCHEMA_ENCODING} schema; messages not checked")
        return None
    try:
        parsed = json.loads(schema.data)
    except ValueError as exc:
        problems.append(f"{topic}: schema {schema.name!r} is not valid JSON ({exc}); messages not checked")
        return None
    if not isinstance(parsed, dict) or parsed.get("type") != "object":
        problems.append(
            f"{topic}: schema {schema.name!r} is not object-typed (Foxglove needs an object schema)"
        )
    if not isinstance(parsed, dict):
        return None
    from jsonschema import Draft202012Validator, SchemaError

    try:
        Draft202012Validator.check_schema(parsed)
    except SchemaError as exc:
        problems.append(f"{topic}: schema {schema.name!r} is not a valid JSON Schema ({exc.message}); messages not "
                        "checked")
        return None
    return parsed
