"""Wire screening: what a federate checks in every message before it acts on it.

A message that cannot belong to a legitimate stream (malformed, oversized, of the wrong schema, a control
message not from the coordinator, a frame whose claimed sender differs from its key's sender chunk or is not one
of this federate's publishers, a replay) is dropped, counted and logged, never fatal; a replay or a forgery is
also a *security event*, kept and sent to the recorder. What a dropped message cannot explain (a gap in a
legitimate stream, two different frames with one number, a promise taken back) fails loudly: the run cannot be
trusted.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from federates.engine.protocol import COORD, MAX_WIRE_BYTES, Frame, decode
from federates.engine.timing import INIT
from federates.errors import TransportError
from federates.recording.batch import MAGIC as _BATCH_MAGIC
from federates.recording.batch import RecordBatch, SenderChannels, decode_batch

__all__ = ["LOCAL", "BatchGap", "Screen", "Screened", "key_sender"]

LOCAL = "_local"  # the sender chunk of a federate's messages to its own inbox (wake-ups)
_CTL_KINDS = frozenset({"plan", "go", "end", "ack", "abort", "lost", "reject"})
_LOCAL_KIND = "interrupt"  # sent by a federate to its own inbox only (sender chunk LOCAL)
_RECENT = 16  # accepted frames (batches) kept per stream to tell a harmless replay from a conflicting forgery
_log = logging.getLogger("cosim.security")

#: a message that passed: the decoded object and, for a frame, the frame (a recorder batch is ``{"k": "fb"}``)
Screened = tuple[dict[str, Any], Frame | None]


class BatchGap(TransportError):
    """Batches ``expected`` … ``got - 1`` of ``src`` never reached the recorder: lost on the bus (a peer of the
    mesh that relayed them died) or dropped in favour of forged ones (without bus access control)."""

    def __init__(self, src: str, expected: int, got: int) -> None:
        self.src, self.expected, self.got = src, expected, got
        which = f"#{expected}" if got == expected + 1 else f"#{expected}-#{got - 1}"
        super().__init__(f"batch {which} of {src} never reached the recorder (the log lacks its frames)")


@dataclass(slots=True)
class _Sequence:
    """How far one sender's stream to us got: the next number, its last promise, the last items by number."""

    next: int = 0
    promise: int = INIT - 1
    recent: dict[int, Any] = field(default_factory=dict)


class Screen:
    """The checks of one federate's inbox (see the module docstring), with its counters and security events.

    ``clock`` gives the federate's current time for the events. `expect` names each publisher of the plan; a
    recorder (``batches``) takes recorder batches, decoded with `channels`, and checks their numbering with
    `batch_in_sequence`; a federate that records names its recorder in `recorder` (the only sender of ``rack``)
    and sets `on_event` to pass each security event's JSON on to it.
    """

    def __init__(self, name: str, run_id: str, *, batches: bool, clock: Callable[[], int]) -> None:
        self.name = name
        self.batches = batches
        self.channels: dict[str, SenderChannels] = {}
        self.recorder: str | None = None
        self.on_event: Callable[[str], None] | None = None
        self.dropped = 0
        self.events: list[dict[str, Any]] = []
        self._clock = clock
        # frame_key(run, <sender>, name) == prefix + sender + suffix: slicing is cheaper than splitting
        self._affixes = (f"cosim/{run_id}/f/", f"/{name}")
        self._frames: dict[str, _Sequence] = {}
        self._batches: dict[str, _Sequence] = {}

    def expect(self, src: str) -> None:
        """``src`` is one of this federate's publishers: its frames (or batches) are admitted."""
        self._frames[src] = _Sequence()
        self._batches[src] = _Sequence()

    def screen(self, key: str, payload: bytes, in_stream: bool = False) -> Screened | None:
        """Decode a wire message and check who sent it; None for a dropped message.

        ``in_stream``: a frame must also be the next of its sender's stream, and then counts as received (a
        replay is dropped as a security event; a gap, a conflicting duplicate or a promise taken back raises
        ``TransportError``). Without it a frame is checked but not counted (when the federate ignores frames).
        """
        pre, post = self._affixes
        sender = key[len(pre) : -len(post)] if key.startswith(pre) and key.endswith(post) else key_sender(key)
        if payload[:5] == _BATCH_MAGIC:
            return self._screen_batch(key, sender, payload)
        try:
            msg = decode(payload, key)
        except TransportError as exc:
            self.drop(key, sender, str(exc))
            return None
        kind = msg["k"]
        if kind in _CTL_KINDS:
            if sender not in (COORD, LOCAL):
                self.security(key, sender, f"control message {kind!r} not from the coordinator")
                return None
            return msg, None
        if kind == _LOCAL_KIND:  # (a federate's wake-up to itself: `Federate.interrupt`)
            if sender != LOCAL:
                self.security(key, sender, f"a local {kind!r} message not from this process")
                return None
            return msg, None
        if kind != "f":
            if kind == "rack":  # (off the frames' path: one per run)
                if self.recorder is None or sender != self.recorder:
                    self.security(key, sender, "a recorder acknowledgement not from this run's recorder")
                    return None
                return msg, None
            self.drop(key, sender, f"unexpected message kind {kind!r}")
            return None
        if msg.get("src") != sender:
            self.security(key, sender, f"frame claims sender {msg.get('src')!r} but came on {sender!r}'s key")
            return None
        seq = self._frames.get(sender)
        if seq is None:
            self.security(key, sender, f"frame from {sender!r}, which is not one of this federate's publishers")
            return None
        try:
            fr = Frame.parse(msg, key)
        except TransportError as exc:
            self.drop(key, sender, str(exc))
            return None
        if in_stream:
            if fr.seq != seq.next:
                self._out_of_sequence(key, fr, seq)
                return None
            seq.next += 1
            recent = seq.recent
            recent[fr.seq] = fr
            recent.pop(fr.seq - _RECENT, None)
            if fr.next < seq.promise:
                raise TransportError(f"{self.name}: {fr.src} took back its time promise ({fr.next} < {seq.promise})")
            seq.promise = fr.next
        return msg, fr

    def _out_of_sequence(self, key: str, fr: Frame, seq: _Sequence) -> None:
        """A frame that is not the next of its stream: a replay (a security event) or a gap (fatal)."""
        if fr.seq < seq.next:
            seen = seq.recent.get(fr.seq)
            if seen is not None and seen != fr:
                raise TransportError(
                    f"{self.name}: two different frames #{fr.seq} from {fr.src} ({key}): another process is "
                    "forging its frames and the one already used may be the forgery; enable bus access control "
                    "(scenario bus.acl) and rerun"
                )
            what = "replayed" if seen is not None else "stale (restarted or second stream?)"
            self.security(key, fr.src, f"{what} frame #{fr.seq}, expected #{seq.next}")
            return
        raise TransportError(
            f"{self.name}: lost frame from {fr.src} (got #{fr.seq}, expected #{seq.next}); zenoh does not "
            "lose messages with congestion control BLOCK, so this is a bug or a forged frame"
        )

    def _screen_batch(self, key: str, sender: str, payload: bytes) -> Screened | None:
        """A recorder batch (federates.recording.batch): checked as a whole; returned as ``{"k": "fb", ...}``."""
        if not self.batches:
            self.drop(key, sender, "unexpected recorder batch")
            return None
        if len(payload) > MAX_WIRE_BYTES:
            self.drop(key, sender, f"recorder batch of {len(payload)} bytes (limit {MAX_WIRE_BYTES})")
            return None
        batch = decode_batch(payload, self.channels)
        if isinstance(batch, str):
            self.drop(key, sender, batch)
            return None
        if batch.src != sender:
            self.security(key, sender, f"frame claims sender {batch.src!r} but came on {sender!r}'s key")
            return None
        if sender not in self._batches:
            self.security(key, sender, f"frame from {sender!r}, which is not one of this federate's publishers")
            return None
        return {"k": "fb", "src": batch.src, "seq": batch.seq, "end": batch.end, "batch": batch}, None

    def batch_in_sequence(self, key: str, batch: RecordBatch) -> bool:
        """Whether a screened batch is the next of its sender's stream (then it counts as received); False for
        a replay (a security event). A gap raises `BatchGap` (`skip_gap` then admits the batch), a conflicting
        duplicate ``TransportError``."""
        src = batch.src
        seq = self._batches[src]
        if batch.seq < seq.next:
            seen = seq.recent.get(batch.seq)
            if seen is not None and seen != batch.payload:
                raise TransportError(
                    f"recorder: two different batches #{batch.seq} from {src} ({key}): another process "
                    "is forging its frames and the one already recorded may be the forgery; enable bus "
                    "access control (scenario bus.acl) and rerun"
                )
            what = "replayed" if seen is not None else "stale (restarted or second stream?)"
            self.security(key, src, f"{what} batch #{batch.seq}, expected #{seq.next}")
            return False
        if batch.seq != seq.next:
            raise BatchGap(src, seq.next, batch.seq)
        seq.next += 1
        seq.recent[batch.seq] = batch.payload
        seq.recent.pop(batch.seq - _RECENT, None)
        return True

    def skip_gap(self, gap: BatchGap) -> None:
        """Take up ``gap.src``'s batches at ``gap.got`` (the missing ones are reported, not awaited)."""
        self._batches[gap.src].next = gap.got

    def drop(self, key: str, sender: str, reason: str) -> None:
        """Count and log a message that cannot belong to a legitimate stream."""
        self.dropped += 1
        _log.warning("%s: dropped a message on %s from %s: %s", self.name, key, sender, reason)

    def security(self, key: str, sender: str, issue: str) -> None:
        """Record a security event: counted, logged with key and sender, kept, and passed to `on_event`."""
        self.dropped += 1
        event = {"t_ns": self._clock(), "key": key, "sender": sender, "issue": issue}
        self.events.append(event)
        _log.warning("%s: security event: %s (key %s, sender %s)", self.name, issue, key, sender)
        if self.on_event is not None:
            self.on_event(json.dumps(event))


def key_sender(key: str) -> str:
    """The ``<src>`` chunk of ``cosim/<run>/f/<src>/<dst>`` (what zenoh says, not what the payload claims)."""
    parts = key.split("/")
    return parts[3] if len(parts) == 5 else "?"
