"""The recorder's side of a run: every federate's batches, released in time order once no federate can add to them.

Each federate sends the recorder its steps in numbered batches (`federates.engine.recorder_link`); a batch
carries, per frame, the federate's time and promise. A frame is *safe* once every federate still running has
promised past its time: nothing earlier can arrive any more. `RecordStream.bursts` yields all frames that became
safe at once, as segments of the batches, for the recorder to order and write (`federates.recording.batch.assemble`).

Ending: after the last batch of every federate it stops. On an abort (or an interrupt) it keeps draining for up
to 1 s, until every surviving federate has sent its last batch, then yields everything it holds and raises the
abort, so the log keeps all of it; when a sender goes silent past the timeout, it yields what the others sent
and raises ``WaitTimeout``.
"""

from __future__ import annotations

import bisect
import contextlib
import time
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

from federates.engine.protocol import encode
from federates.engine.screening import BatchGap, Screen
from federates.engine.timing import INIT, NEVER
from federates.engine.transport import Sender
from federates.errors import FederateFailed, TransportError, WaitTimeout
from federates.recording.batch import RecordBatch, Segment

__all__ = ["ABORT_DRAIN_SECONDS", "Receive", "RecordStream"]

ABORT_DRAIN_SECONDS = 1.0
_GAP = "batches missing"  # (the reason of an abort that only a gap caused)

#: the recorder federate's inbox, screened: ``receive(what, deadline)`` -> ``(key, message)``. Without a deadline
#: it waits up to the federate's timeout (then ``WaitTimeout`` naming ``what()``); with one (monotonic s), None
#: once it has passed.
Receive = Callable[[Callable[[], str], float | None], tuple[str, dict[str, Any]] | None]


class RecordStream:
    """The batches of the federates ``sources`` to the recorder ``name`` (see the module docstring).

    ``screen`` checks each batch's number (`Screen.batch_in_sequence`); ``acks`` send each federate the
    acknowledgement of its last batch; control messages go to ``handle_ctl`` (which raises on an abort).
    """

    def __init__(
        self,
        name: str,
        sources: Sequence[str],
        *,
        screen: Screen,
        acks: Mapping[str, Sender],
        receive: Receive,
        handle_ctl: Callable[[dict[str, Any], str], None],
    ) -> None:
        self.name = name
        self._screen, self._acks, self._receive, self._handle_ctl = screen, acks, receive, handle_ctl
        self._heads: dict[str, deque[list[Any]]] = {s: deque() for s in sources}  # [batch, next frame] each
        self._promise: dict[str, int] = dict.fromkeys(sources, INIT - 1)
        self._finished: set[str] = set()  # sent their final frame
        self._ended: set[str] = set()  # sent their last batch (also after an abort)
        self.gaps: list[BatchGap] = []  # batches that never arrived

    def bursts(self) -> Iterator[list[Segment]]:
        """Every frame that became safe at once (often hundreds), as segments ``(src, batch, i, j)``, in runs
        disjoint in time, until every federate finished (see the module docstring for aborts)."""
        heads, finished = self._heads, self._finished
        abort: FederateFailed | None = None
        abort_deadline = gap_deadline = 0.0
        interrupted = False
        while len(finished) < len(heads) or any(heads.values()):
            ready = self._safe()
            if ready:
                yield ready  # (the promises cannot move while the caller writes them)
                continue
            if len(finished) == len(heads):
                break
            if abort is not None:
                waiting = set(heads) - self._ended - {abort.federate}
                got = self._receive(self._waited, abort_deadline) if waiting else None
                if got is None:
                    if rest := self._rest():
                        yield rest
                    if interrupted:
                        raise KeyboardInterrupt("interrupted (SIGINT/SIGTERM)")
                    raise self._with_gaps(abort)
            elif self.gaps:  # (a gap: the abort that explains it is due within the drain time)
                got = self._receive(self._waited, gap_deadline)
                if got is None:
                    abort, abort_deadline = FederateFailed(self.gaps[0].src, _GAP), 0.0
                    continue
            else:
                try:
                    got = self._receive(self._waited, None)
                except WaitTimeout:
                    # a sender went silent: keep what the others sent (in order among themselves) before failing
                    if rest := self._rest():
                        yield rest
                    raise
            assert got is not None  # (without a deadline `receive` returns a message or raises)
            key, msg = got
            kind = msg["k"]
            if kind == "fb":
                if self._add(key, msg["batch"]) and len(self.gaps) == 1 and abort is None:
                    gap_deadline = time.monotonic() + ABORT_DRAIN_SECONDS
            elif kind == "interrupt":
                if abort is None:
                    abort = FederateFailed(self.name, "interrupted (SIGINT/SIGTERM)")
                    abort_deadline, interrupted = time.monotonic() + ABORT_DRAIN_SECONDS, True
            elif abort is None:
                try:
                    self._handle_ctl(msg, key)
                except FederateFailed as exc:
                    abort, abort_deadline = exc, time.monotonic() + ABORT_DRAIN_SECONDS
        if self.gaps:  # (every sender finished, yet batches are missing: the log is not complete)
            raise self._with_gaps(FederateFailed(self.gaps[0].src, _GAP))

    def _waited(self) -> str:
        return f"frames from {sorted(set(self._heads) - self._finished)}"

    def _safe(self) -> list[Segment]:
        """Remove and return every frame stamped below the earliest promise of the federates still running."""
        safe = min((p for s, p in self._promise.items() if s not in self._finished), default=NEVER)
        ready: list[Segment] = []
        for s, q in self._heads.items():
            while q:
                cur = q[0]
                batch, i = cur
                j = bisect.bisect_left(batch.t, safe, i)
                if j > i:
                    ready.append((s, batch, i, j))
                if j < len(batch.t):
                    cur[1] = j
                    break
                q.popleft()
        return ready

    def _rest(self) -> list[Segment]:
        """Every frame still held (in order per federate), for the end of an aborted run."""
        return [(s, b, i, len(b.t)) for s, q in self._heads.items() for b, i in q]

    def _with_gaps(self, abort: FederateFailed) -> Exception:
        """The abort to raise, naming the missing batches; a gap no abort explains is the recorder's failure
        (``TransportError``: the coordinator is told and aborts the run)."""
        lost = [str(g) for g in self.gaps]
        if abort.reason == _GAP:
            return TransportError("; ".join(lost))
        return FederateFailed(abort.federate, "; ".join([abort.reason, *lost])) if lost else abort

    def _add(self, key: str, batch: RecordBatch) -> bool:
        """Take a batch; True when it came after a gap (recorded in `gaps`)."""
        gap = False
        try:
            fresh = self._screen.batch_in_sequence(key, batch)
        except BatchGap as exc:
            self.gaps.append(exc)
            self._screen.skip_gap(exc)
            fresh = gap = self._screen.batch_in_sequence(key, batch)
        if not fresh:
            return gap
        src = batch.src
        if batch.end:
            self._ended.add(src)
        if len(batch):
            self._heads[src].append([batch, 0])
            self._promise[src] = batch.next[-1]
            if True in batch.fin:
                self._finished.add(src)
        if batch.end or src in self._finished:  # its last batch: it may close its session now
            with contextlib.suppress(Exception):
                self._acks[src].put(encode({"k": "rack", "seq": batch.seq}))
        return gap
