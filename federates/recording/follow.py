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
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Schema

from federates.recording.mcaplog import _MESSAGE_BODY as _BODY
from federates.recording.mcaplog import _RECORD_HEAD as _HEAD
from federates.recording.mcaplog import McapLogError, _chunk_data

__all__ = ["FollowedChannel", "FollowedMessage", "follow_log"]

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
    path: Path, stop: threading.Event, *, poll_s: float = POLL_S
) -> Iterator[FollowedChannel | FollowedMessage]:
    """Channels (each before its first message) and messages of ``path`` as its chunks are written.

    Waits for the file to appear; ends at the log's end (its writer closed it) or, once ``stop`` is set, after
    reading what the file holds by then. A record cut off by a crash is never parsed (it is waited for).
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
                    yield from _split(_chunk_data(chunk), schemas)
                elif op in (_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE):  # (outside chunks: unchunked writers)
                    yield from _split(bytes(buf[pos:end]), schemas)
                elif op in (_OP_DATA_END, _OP_FOOTER):
                    return
                pos = end
            if pos:
                del buf[:pos]
                pos = 0


def _split(data: bytes, schemas: dict[int, Schema]) -> Iterator[FollowedChannel | FollowedMessage]:
    at, n = 0, len(data)
    while at + 9 <= n:
        op, length = _HEAD.unpack_from(data, at)
        body, at = at + 9, at + 9 + length
        if op == _OP_MESSAGE:
            ch, _, log_time, _ = _BODY.unpack_from(data, body)
            yield FollowedMessage(ch, log_time, data[body + 22 : at])
        elif op == _OP_SCHEMA:
            sc = Schema.read(ReadDataStream(io.BytesIO(data[body:at])))
            schemas[sc.id] = sc
        elif op == _OP_CHANNEL:
            c = Channel.read(ReadDataStream(io.BytesIO(data[body:at])))
            sc = schemas.get(c.schema_id)
            yield FollowedChannel(c.id, c.topic, "" if sc is None else sc.name, b"" if sc is None else sc.data)
