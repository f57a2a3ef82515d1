"""Follow a log while it is written: the schemas, channels and messages of each chunk as soon as the writer
has handed it to the kernel (`federates.recording.mcaplog`: a chunk closes at ``chunk_size`` bytes or
``flush_interval_s``, 0.25 s in the recorder).

The follower reads the file, never the writer's memory, so it costs the run nothing but the CPU it uses itself
(the live view runs it at the lowest priority, `federates.study.live`). Messages come in file order, which in a
cosim log is by window of 100 ms of simulated time (`federates.recording.batch.WINDOW_NS`), not sorted within
a window.
"""

from __future__ import annotations

import io
import struct
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Schema

from federates.recording.mcaplog import _RECORD_HEAD as _HEAD
from federates.recording.mcaplog import McapLogError, _chunk_data

__all__ = ["FollowedChannel", "FollowedMessage", "Thinning", "follow_log"]

_MAGIC = b"\x89MCAP0\r\n"
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE = int(Opcode.SCHEMA), int(Opcode.CHANNEL), int(Opcode.MESSAGE)
_OP_CHUNK, _OP_DATA_END, _OP_FOOTER = int(Opcode.CHUNK), int(Opcode.DATA_END), int(Opcode.FOOTER)
#: how often an idle follower looks at the file again (s); the recorder closes a chunk at least every 0.25 s
POLL_S = 0.05


@dataclass(frozen=True, slots=True)
class FollowedChannel:
    """A channel declared in the log: its id, topic, schema name and JSON Schema bytes."""

    id: int
    topic: str
    schema_name: str
    schema: bytes


@dataclass(frozen=True, slots=True)
class FollowedMessage:
    channel_id: int
    log_time_ns: int
    data: bytes


def follow_log(
    path: Path, stop: threading.Event, *, poll_s: float = POLL_S, thin: Thinning | None = None
) -> Iterator[FollowedChannel | FollowedMessage]:
    """Channels (each before its first message) and messages of ``path`` as its chunks are written.

    Waits for the file to appear; ends at the log's end (its writer closed it) or, once ``stop`` is set, after
    reading what the file holds by then. A record cut off by a crash is never parsed (it is waited for).
    With ``thin``, only the messages it keeps are yielded (`Thinning`).
    """
    while not path.exists():
        if stop.wait(poll_s):
            return
    schemas: dict[int, Schema] = {}
    with path.open("rb") as f:
        buf = bytearray()
        pos = 0  # start of the next record in buf
        started = False
        while True:
            data = f.read(1 << 20)
            if not data:
                if stop.is_set():
                    return
                stop.wait(poll_s)  # (returns at once once stop is set: the next pass reads what is left)
                continue
            buf += data
            if not started:
                if len(buf) < len(_MAGIC):
                    continue
                if bytes(buf[: len(_MAGIC)]) != _MAGIC:
                    raise McapLogError(f"{path}: not an MCAP file; the live view follows a run's run.mcap")
                pos, started = len(_MAGIC), True
            while len(buf) - pos >= 9:
                op, length = _HEAD.unpack_from(buf, pos)
                end = pos + 9 + length
                if end > len(buf):
                    break
                if op == _OP_CHUNK:
                    chunk = Chunk.read(ReadDataStream(io.BytesIO(bytes(buf[pos + 9 : end]))))
                    yield from _split(_chunk_data(chunk), schemas, thin)
                elif op in (_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE):  # (outside chunks: unchunked writers)
                    yield from _split(bytes(buf[pos:end]), schemas, thin)
                elif op in (_OP_DATA_END, _OP_FOOTER):
                    return
                pos = end
            if pos:
                del buf[:pos]
                pos = 0


class Thinning:
    """Which messages a follower yields: per channel, all of them or at most one per ``every`` ns of log time.

    A channel's ``every`` is 0 (all its messages) until `set_every` says otherwise, which a consumer does when
    it is handed the channel (the follower yields a channel before looking at any of its messages). With
    ``every > 0``, a message at log time ``t`` is kept when ``t >= due``, and keeping it moves ``due`` to
    ``t + every``; a dropped message costs the follower one header read and no Python object.
    """

    __slots__ = ("due", "every")

    def __init__(self) -> None:
        self.due = [0] * 65536  # by channel id (u16), ns of log time
        self.every = [0] * 65536  # ns

    def set_every(self, channel_id: int, every_ns: int) -> None:
        if every_ns < 0:
            raise ValueError(f"every_ns is {every_ns}: give 0 (every message) or a positive number of ns")
        self.every[channel_id] = every_ns


_MESSAGE_FIXED = struct.Struct("<BQHIQ")  # opcode, record length, channel id, sequence, log time
_MESSAGE_DATA = _MESSAGE_FIXED.size + 8  # (then the publish time, then the data)


def _split(
    data: bytes, schemas: dict[int, Schema], thin: Thinning | None = None
) -> Iterator[FollowedChannel | FollowedMessage]:
    at, n = 0, len(data)
    fixed = _MESSAGE_FIXED.unpack_from
    due: list[int] = thin.due if thin is not None else []
    every: list[int] = thin.every if thin is not None else []
    while at + 9 <= n:
        if data[at] == _OP_MESSAGE:  # (most records: one unpack, and nothing more for one thinned out)
            _, length, ch, _, log_time = fixed(data, at)
            end = at + 9 + length
            if thin is None or not every[ch]:
                yield FollowedMessage(ch, log_time, data[at + _MESSAGE_DATA : end])
            elif log_time >= due[ch]:
                due[ch] = log_time + every[ch]
                yield FollowedMessage(ch, log_time, data[at + _MESSAGE_DATA : end])
            at = end
            continue
        op, length = _HEAD.unpack_from(data, at)
        body, at = at + 9, at + 9 + length
        if op == _OP_SCHEMA:
            sc = Schema.read(ReadDataStream(io.BytesIO(data[body:at])))
            schemas[sc.id] = sc
        elif op == _OP_CHANNEL:
            c = Channel.read(ReadDataStream(io.BytesIO(data[body:at])))
            sc = schemas.get(c.schema_id)
            yield FollowedChannel(c.id, c.topic, "" if sc is None else sc.name, b"" if sc is None else sc.data)
