"""Recorder batches: a federate's frames for the recorder, as the MCAP Message records of the log (pure).

Every federate sends the recorder all it does, step by step, batched (at most ``RECORDER_BATCH_FRAMES`` frames
or ``RECORDER_BATCH_SECONDS`` per batch, `federates.federate`). Each frame's messages (its values, targeted
messages, time record and security events) travel as the exact MCAP Message records the log will hold: the
sender already knows each one's channel id (`recorder_topics`, the same list the recorder registers), the log
time (the frame's simulated time) and the publish time (its wall clock). So the recorder, the one process
that handles every message of the run, does no per-message Python work: it checks a batch with a few numpy
operations (`decode_batch`), orders frames by (time, sender) and appends runs of records to the open chunk
(`federates.mcaplog.McapLog.append_records`). On the sender a message costs one ``struct.pack``, about what
quoting it into a JSON batch cost before.

Layout of a batch (little-endian)::

    magic b"\\x00CRB1" | src length u16 | seq u64 | end u8 | frames n u32 | records m u32 | src (UTF-8)
    | t i64[n] | next i64[n] | records per frame u32[n] | flags u8[n] (1: final) | record sizes u32[m]
    | the m Message records

The leading NUL makes a batch impossible to mistake for a JSON message. A batch that fails any check is
dropped as malformed (the next one then shows a gap, which is fatal): sizes that do not add up, a record that
is not a Message, a channel that is not the sender's, a log time that is not its frame's time, frames out of
time order or promising a time before their own.
"""

from __future__ import annotations

import json
import struct
import sys
from array import array
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import orjson

from .mcaprecords import MessageRecords, scan_message_records

__all__ = [
    "MAGIC",
    "BatchFrame",
    "BatchWriter",
    "RecordBatch",
    "Segment",
    "SenderChannels",
    "assemble",
    "burst_frames",
    "channel_ids",
    "decode_batch",
    "recorder_topics",
    "sender_channels",
]

MAGIC = b"\x00CRB1"
_HEAD = struct.Struct("<5sHQBII")  # magic, len(src), seq, end, frames, records
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # an MCAP Message record's fixed part (opcode 0x05 .. publish time)
_OP_MESSAGE = 0x05
_OVERHEAD = 31  # the fixed part's size
_BIG_ENDIAN = sys.byteorder == "big"
_FRAME_BYTES = 8 + 8 + 4 + 1
for _code, _size in (("q", 8), ("I", 4), ("B", 1)):  # array's type codes map to these sizes on every platform
    if array(_code).itemsize != _size:  # pragma: no cover
        raise ImportError(f"array('{_code}') is {array(_code).itemsize} bytes here, not {_size}")

TIME, MSG, SECURITY = "@time", "@msg", "@security"


def recorder_topics(
    federates: Mapping[str, Mapping[str, Any]], recorder: str
) -> list[tuple[str, str, dict[str, Any]]]:
    """The log's channels in channel-id order (id = position + 1): ``(topic, schema name, JSON Schema)``.

    Per federate (sorted by name, the recorder left out): its publications sorted by name, then ``@time``,
    ``@msg`` and ``@security``. The schemas of the three are filled in by the recorder (``{}`` here). Both
    ends compute this from the run plan, so senders can stamp channel ids into their records.
    """
    out: list[tuple[str, str, dict[str, Any]]] = []
    for name, info in sorted(federates.items()):
        if name == recorder:
            continue
        for pub, schema in sorted(info["pubs"].items()):
            out.append((f"{name}/{pub}", schema.get("title", "Value"), schema))
        out += [(f"{name}/{TIME}", "TimeRecord", {}), (f"{name}/{MSG}", "MessageRecord", {}),
                (f"{name}/{SECURITY}", "SecurityEvent", {})]  # fmt: skip
    return out


def channel_ids(federates: Mapping[str, Mapping[str, Any]], recorder: str) -> dict[str, dict[str, int]]:
    """Per federate: publication name (or ``@time``/``@msg``/``@security``) -> channel id in the log."""
    out: dict[str, dict[str, int]] = {}
    for cid, (topic, _, _) in enumerate(recorder_topics(federates, recorder), start=1):
        src, _, pub = topic.partition("/")
        out.setdefault(src, {})[pub] = cid
    return out


class BatchWriter:
    """The sender's side: collects its frames as Message records and encodes them as one batch.

    ``ids`` maps the sender's publication names and ``@time``/``@msg``/``@security`` to channel ids
    (`channel_ids`). `add` is on every step of every federate of a recorded run, so it is kept lean.
    """

    __slots__ = ("_ids", "_src", "flags", "lens", "m_id", "nexts", "nrec", "parts", "s_id", "t_id", "ts")

    def __init__(self, src: str, ids: Mapping[str, int]) -> None:
        self._src = src
        self._ids = dict(ids)
        self.t_id, self.m_id, self.s_id = ids[TIME], ids[MSG], ids[SECURITY]
        self._reset()

    def _reset(self) -> None:
        self.parts: list[bytes] = []
        self.lens = array("I")
        self.ts, self.nexts = array("q"), array("q")
        self.nrec, self.flags = array("I"), array("B")

    def __len__(self) -> int:
        return len(self.flags)  # whole frames (see encode)

    def add(
        self,
        t: int,
        promise: int,
        wall: int,
        staged: Mapping[str, str] | None,
        msgs: list[tuple[str, str, str]] | None = None,
        security: list[str] | None = None,
        final: bool = False,
    ) -> None:
        """One frame: the values published at ``t`` (raw JSON text), targeted messages, security events."""
        lt = t if t > 0 else 0  # initialisation (t = -1) is logged at 0
        parts, lens, pack, ids = self.parts, self.lens, _MESSAGE_HEAD.pack, self._ids
        n = len(parts)
        if staged:
            for name, raw in staged.items():
                d = raw.encode()
                parts += (pack(_OP_MESSAGE, 22 + len(d), ids[name], 0, lt, wall), d)
                lens.append(_OVERHEAD + len(d))
        if msgs:
            src, m_id = self._src, self.m_id
            for ep, dst, raw in msgs:  # (the recorder's MessageRecord, as json.dumps writes it)
                d = json.dumps({"source": f"{src}/{ep}", "destination": dst, "value": orjson.loads(raw)}).encode()
                parts += (pack(_OP_MESSAGE, 22 + len(d), m_id, 0, lt, wall), d)
                lens.append(_OVERHEAD + len(d))
        d = f'{{"t_ns":{t},"next_ns":{promise}}}'.encode()
        parts += (pack(_OP_MESSAGE, 22 + len(d), self.t_id, 0, lt, wall), d)
        lens.append(_OVERHEAD + len(d))
        if security:
            for ev in security:
                d = ev.encode()
                parts += (pack(_OP_MESSAGE, 22 + len(d), self.s_id, 0, lt, wall), d)
                lens.append(_OVERHEAD + len(d))
        self.ts.append(t)
        self.nexts.append(promise)
        self.nrec.append((len(parts) - n) // 2)
        self.flags.append(1 if final else 0)

    def clear(self) -> None:
        """Start a new batch (after the last one was sent)."""
        self._reset()

    def encode(self, seq: int, *, end: bool = False) -> bytes:
        """The batch of the frames added since `clear`."""
        src = self._src.encode()
        # Only whole frames: `add` appends a frame's records, then its t, next, record count and flag last,
        # so an interrupt (SIGINT raises in the federate's loop) inside `add` leaves a partial frame at the
        # end that is left out here, instead of a batch the recorder would reject as malformed.
        k = len(self.flags)
        nrec = self.nrec[:k]
        m = sum(nrec)
        cols = [self.ts[:k], self.nexts[:k], nrec, self.flags[:k], self.lens[:m]]
        if _BIG_ENDIAN:  # pragma: no cover
            cols = [array(c.typecode, c) for c in cols]
            for c in cols:
                c.byteswap()
        head = _HEAD.pack(MAGIC, len(src), seq, 1 if end else 0, k, m)
        return b"".join([head, src, *(c.tobytes() for c in cols), *self.parts[: 2 * m]])


@dataclass(frozen=True, slots=True, eq=False)
class RecordBatch:
    """A checked batch. Per frame ``i``: ``t[i]``, ``next[i]``, ``fin[i]``; its records are numbers
    ``first[i]`` to ``first[i + 1]`` of ``lens``/``chans``/``times`` (at bytes ``start[i]`` to
    ``start[i + 1]`` of ``blob``), of which ``counted[i]`` are values or targeted messages. The arrays
    hold the same as numpy, for `assemble`."""

    src: str
    seq: int
    end: bool
    payload: bytes
    t: list[int]
    next: list[int]
    fin: list[bool]
    first: list[int]
    start: list[int]
    counted: list[int]
    blob: memoryview
    t_arr: np.ndarray  # int64 per frame
    nrec: np.ndarray  # int64 per frame: its records
    fbytes: np.ndarray  # int64 per frame: the bytes of its records
    lens: np.ndarray  # int64 per record: size, channel id, log time (uint64)
    chans: np.ndarray
    times: np.ndarray

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True, slots=True)
class SenderChannels:
    """Which channels a sender may write (lookup tables by channel id), and which of them count as messages."""

    own: np.ndarray  # bool per channel id
    counted: np.ndarray  # bool per channel id: values and targeted messages (not @time, @security)


def sender_channels(ids: Mapping[str, Mapping[str, int]]) -> dict[str, SenderChannels]:
    """`decode_batch`'s tables from `channel_ids`."""
    top = max((c for m in ids.values() for c in m.values()), default=0) + 1
    out = {}
    for src, m in ids.items():
        own, counted = np.zeros(top, dtype=bool), np.zeros(top, dtype=bool)
        for pub, cid in m.items():
            own[cid] = True
            counted[cid] = pub not in (TIME, SECURITY)
        out[src] = SenderChannels(own, counted)
    return out


def decode_batch(payload: bytes, allowed: Mapping[str, SenderChannels]) -> RecordBatch | str:
    """Parse and check a batch; ``allowed`` is `sender_channels` (who may write which channel). A problem: str."""
    if len(payload) < _HEAD.size or not payload.startswith(MAGIC):
        return "recorder batch too short or without its magic"
    _, slen, seq, end, n, m = _HEAD.unpack_from(payload)
    pos = _HEAD.size + slen
    fixed = pos + n * _FRAME_BYTES + m * 4
    if fixed > len(payload) or end > 1:
        return "recorder batch with a malformed header"
    try:
        src = payload[_HEAD.size : pos].decode()
    except UnicodeDecodeError:
        return "recorder batch with an undecodable sender name"
    tables = allowed.get(src)
    if tables is None:
        return f"recorder batch from {src!r}, which has no channels in this run"
    t = np.frombuffer(payload, "<i8", n, pos)
    nxt = np.frombuffer(payload, "<i8", n, pos + 8 * n)
    nrec = np.frombuffer(payload, "<u4", n, pos + 16 * n).astype(np.int64)
    flags = np.frombuffer(payload, "u1", n, pos + 20 * n)
    lens = np.frombuffer(payload, "<u4", m, pos + 21 * n)
    if int(nrec.sum()) != m or (n and int(nrec.min()) < 1) or (n and int(flags.max()) > 1):
        return "recorder batch with a malformed frame table"
    if n and (not (nxt >= t).all() or not (t[1:] >= t[:-1]).all()):
        return "recorder batch with frames out of time order or promising a time before their own"
    blob = memoryview(payload)[fixed:]
    scan = scan_message_records(blob, lens)
    if isinstance(scan, str):
        return f"recorder batch: {scan}"
    chans = scan.channels
    if m and (int(chans.max()) >= len(tables.own) or not tables.own[chans].all()):
        return f"recorder batch from {src!r} with records on channels that are not its own"
    if not (scan.log_times == np.repeat(np.maximum(t, 0), nrec).astype("<u8")).all():
        return "recorder batch with a record whose log time is not its frame's time"
    first_arr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(nrec, out=first_arr[1:])
    start_arr = np.append(scan.offsets, len(blob))[first_arr] if m else np.zeros(n + 1, dtype=np.int64)
    per_frame = np.add.reduceat(tables.counted[chans].astype(np.int64), first_arr[:-1]).tolist() if n else []
    return RecordBatch(
        src, seq, bool(end), payload, t.tolist(), nxt.tolist(), (flags == 1).tolist(), first_arr.tolist(),
        start_arr.tolist(), per_frame, blob, t, nrec, np.diff(start_arr), scan.lengths, chans, scan.log_times,
    )  # fmt: skip


class BatchFrame(NamedTuple):
    """One frame of a `RecordBatch` as the recorder releases it (a named tuple: one per frame and step)."""

    t: int
    next: int
    batch: RecordBatch
    i: int

    @property
    def final(self) -> bool:
        return self.batch.fin[self.i]

    @property
    def counted(self) -> int:
        """How many of its records are values or targeted messages (``end.messages`` in the log)."""
        return self.batch.counted[self.i]

    def records(self) -> list[tuple[int, bytes]]:
        """``(channel id, JSON bytes)`` of its messages, in order (for tools and tests; the recorder copies
        whole runs of records instead)."""
        b, i = self.batch, self.i
        out, o = [], b.start[i]
        for k in range(b.first[i], b.first[i + 1]):
            size = int(b.lens[k])
            out.append((int(b.chans[k]), bytes(b.blob[o + _OVERHEAD : o + size])))
            o += size
        return out


#: frames ``i`` to ``j`` (exclusive) of one batch of sender ``src``
Segment = tuple[str, RecordBatch, int, int]


def burst_frames(segments: list[Segment]) -> list[tuple[str, BatchFrame]]:
    """The frames of a run of segments one by one, in (time, sender, stream) order (for tools and tests)."""
    new = tuple.__new__
    frames = [(b.t[i], src, k, new(BatchFrame, (b.t[i], b.next[i], b, i)))
              for k, (src, b, lo, hi) in enumerate(segments) for i in range(lo, hi)]  # fmt: skip
    frames.sort(key=_by_time_src)
    return [(src, fr) for _, src, _, fr in frames]


def _by_time_src(item: tuple[int, str, int, BatchFrame]) -> tuple[int, str, int]:
    return item[0], item[1], item[2]


def assemble(segments: list[Segment]) -> tuple[bytes, MessageRecords, int]:
    """The records of a run of segments in (time, sender, stream) order, ready for `McapLog.append_records`:
    ``(records, where they are, values and messages among them)``.

    Vectorised: the frames are ordered with one ``lexsort`` and their records gathered with one index array;
    only the bytes are copied frame by frame (one slice each). A sender's segments must come in stream order.
    """
    if len(segments) == 1:
        _, b, i, j = segments[0]
        lo, hi = b.first[i], b.first[j]
        lens = b.lens[lo:hi]
        recs = MessageRecords(np.cumsum(lens) - lens, lens, b.chans[lo:hi], b.times[lo:hi])
        return bytes(b.blob[b.start[i] : b.start[j]]), recs, sum(b.counted[i:j])
    rank = {src: r for r, src in enumerate(sorted({s[0] for s in segments}))}
    t = np.concatenate([b.t_arr[i:j] for _, b, i, j in segments])
    who = np.concatenate([np.full(j - i, rank[src]) for src, _, i, j in segments])
    nrec = np.concatenate([b.nrec[i:j] for _, b, i, j in segments])
    fbytes = np.concatenate([b.fbytes[i:j] for _, b, i, j in segments])
    lens = np.concatenate([b.lens[b.first[i] : b.first[j]] for _, b, i, j in segments])
    chans = np.concatenate([b.chans[b.first[i] : b.first[j]] for _, b, i, j in segments])
    times = np.concatenate([b.times[b.first[i] : b.first[j]] for _, b, i, j in segments])
    data = memoryview(b"".join([b.blob[b.start[i] : b.start[j]] for _, b, i, j in segments]))
    count = sum(sum(b.counted[i:j]) for _, b, i, j in segments)
    order = np.lexsort((who, t))  # stable: stream order within one (time, sender)
    rec_at = (np.cumsum(nrec) - nrec)[order]  # each frame's first record, in source order
    nrec_o = nrec[order]
    ridx = np.repeat(rec_at - (np.cumsum(nrec_o) - nrec_o), nrec_o) + np.arange(len(lens))
    lens, chans, times = lens[ridx], chans[ridx], times[ridx]
    byte_at = (np.cumsum(fbytes) - fbytes)[order].tolist()
    out = b"".join([data[a : a + k] for a, k in zip(byte_at, fbytes[order].tolist(), strict=True)])
    return out, MessageRecords(np.cumsum(lens) - lens, lens, chans, times), count
