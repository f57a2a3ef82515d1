"""The end of a recorded run: no federate closes its session before the recorder has its last batch, and a
recorder that gives up on a silent sender still writes what everyone else sent.

zenoh drops what a session's transmit pipeline still holds when the session closes; with the recorder niced on a
busy machine its links back up, and a federate that closed right after its last ``put`` lost that batch (seen in
lockstep benchmark runs: the recorder then waited out its timeout for frames that never came). Modelled here
with an in-memory bus whose links to the recorder have latency and lose what is in flight when the sending
process closes its transport.
"""

from __future__ import annotations

import functools
import threading
import time
from collections import deque
from typing import Any

import pytest
from federation_threads import coordinate_threads

import federates.engine.recorder_link as link
from federates.engine.coordinator import Coordinator
from federates.engine.federate import Federate
from federates.engine.messages import Scalar
from federates.engine.protocol import frame_key
from federates.engine.timing import MS
from federates.engine.transport import MemoryHub, MemoryTransport

RUN = "hs"
STOP = 40 * MS


class SlowRecorderLinks(MemoryHub):
    """Messages to ``dst`` arrive ``latency`` s after their ``put``, in order; a transport that closes first
    loses those it sent that are still in flight (they belong to the thread that put them)."""

    def __init__(self, dst: str, latency: float, blackhole: frozenset[str] = frozenset()) -> None:
        super().__init__()
        self._suffix = f"/{dst}"
        self._latency = latency
        self._blackhole = blackhole  # senders whose messages to dst are lost after their first
        self._seen: set[str] = set()
        self._flight: deque[tuple[float, threading.Thread, str, bytes]] = deque()
        self._cv = threading.Condition()
        self._stop = False
        self.lost: list[str] = []
        self._link = threading.Thread(target=self._deliver_loop, daemon=True)
        self._link.start()

    def _put(self, key: str, payload: bytes) -> None:
        if not key.endswith(self._suffix):
            super()._put(key, payload)
            return
        src = key.split("/")[-2]
        if src in self._blackhole and src in self._seen:
            self.lost.append(key)
            return
        self._seen.add(src)
        with self._cv:
            self._flight.append((time.monotonic() + self._latency, threading.current_thread(), key, payload))
            self._cv.notify()

    def _drop(self, owner: MemoryTransport) -> None:
        me = threading.current_thread()
        with self._cv:
            self.lost += [key for _, who, key, _ in self._flight if who is me]
            self._flight = deque(m for m in self._flight if m[1] is not me)
        super()._drop(owner)

    def _deliver_loop(self) -> None:
        while True:
            with self._cv:
                while not self._flight and not self._stop:
                    self._cv.wait()
                if self._stop:
                    return
                due, _, key, payload = self._flight[0]
                wait = due - time.monotonic()
                if wait > 0:
                    self._cv.wait(wait)  # (a link's latency, not a test waiting for something to happen)
                    continue
                self._flight.popleft()
            super()._put(key, payload)

    def shutdown(self) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify()
        self._link.join(timeout=5)


def counting_federate(hub: MemoryHub, name: str, timeout: float, errors: list[str]) -> None:
    """Federate ``name`` on ``hub``: publishes ``x`` = its time in ms at every 1 ms grant until the run ends; an
    exception goes into ``errors``."""
    try:
        with Federate(name, run_id=RUN, transport=hub.transport(), timeout=timeout) as fed:
            pub = fed.publish("x", Scalar)
            fed.enter_initializing_mode()
            grant = fed.enter_executing_mode()
            while not grant.done:
                pub.publish(Scalar(value=grant.time / MS))
                grant = fed.request_time(grant.time + MS)
    except BaseException as exc:
        errors.append(f"{name}: {exc}")


def run(hub: SlowRecorderLinks, names: list[str], timeout: float) -> tuple[list[tuple[str, int]], list[str], Any]:
    """Federates ``names`` (each publishes every 1 ms step) and a recorder ``rec``, on ``hub``."""
    recorded: list[tuple[str, int]] = []
    errors: list[str] = []

    def recorder() -> None:
        try:
            with Federate("rec", run_id=RUN, transport=hub.transport(), timeout=timeout, role="recorder") as fed:
                fed.enter_initializing_mode()
                recorded.extend((src, fr.t) for src, fr in fed.records())
        except BaseException as exc:
            errors.append(f"rec: {exc}")

    coord = Coordinator(run_id=RUN, transport=hub.transport(), expected=[*names, "rec"], stop_time=STOP)
    outcome = coordinate_threads(
        coord, [functools.partial(counting_federate, hub, n, timeout, errors) for n in names] + [recorder])
    hub.shutdown()
    return recorded, errors, outcome


def test_federates_close_only_after_the_recorder_has_their_last_batch(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(link, "RECORDER_BATCH_FRAMES", 4)  # a batch every 4 frames: several per run
    hub = SlowRecorderLinks("rec", latency=0.15)
    recorded, errors, outcome = run(hub, ["a", "b"], timeout=5)
    assert not errors and outcome.ok, (errors, outcome.reason)
    assert hub.lost == []
    # every frame of both, each once: the initialisation frame and the grants 0..40 ms
    for name in ("a", "b"):
        times = [t for src, t in recorded if src == name]
        assert len(times) == len(set(times)) == 42
    assert recorded == sorted(recorded, key=lambda r: (r[1], r[0]))


def test_a_recorder_that_times_out_keeps_what_the_others_sent(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(link, "RECORDER_BATCH_FRAMES", 4)
    hub = SlowRecorderLinks("rec", latency=0.0, blackhole=frozenset({"b"}))  # b's batches lost after its first
    recorded, errors, outcome = run(hub, ["a", "b"], timeout=1.5)
    assert not outcome.ok
    assert any(e.startswith("rec:") and "frames from ['b']" in e for e in errors), errors
    a_times = [t for src, t in recorded if src == "a"]
    assert len(a_times) == 42 and a_times == sorted(a_times)  # all of a's frames, in time order
    assert 0 < len([1 for src, _ in recorded if src == "b"]) < 42
    assert frame_key(RUN, "b", "rec") in hub.lost


class OneBatchLost(SlowRecorderLinks):
    """b's second batch to the recorder is lost on the bus (as through a relaying peer that died); the rest
    arrives."""

    def __init__(self, dst: str = "rec") -> None:
        super().__init__(dst, latency=0.0)
        self._count = 0

    def _put(self, key: str, payload: bytes) -> None:
        if key.endswith(self._suffix) and key.split("/")[-2] == "b":
            self._count += 1
            if self._count == 2:
                self.lost.append(key)
                return
        super()._put(key, payload)


def test_a_batch_lost_on_the_bus_is_named_and_everything_else_is_recorded(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(link, "RECORDER_BATCH_FRAMES", 4)
    hub = OneBatchLost()
    recorded, errors, outcome = run(hub, ["a", "b"], timeout=5)
    assert not outcome.ok and hub.lost == [frame_key(RUN, "b", "rec")]
    rec_errors = [e for e in errors if e.startswith("rec:")]
    assert rec_errors and "batch #1 of b never reached the recorder" in rec_errors[0], errors
    assert "forged" not in outcome.reason and "batch #1 of b" in outcome.reason, outcome.reason
    a_times = [t for src, t in recorded if src == "a"]
    assert len(a_times) == 42 and a_times == sorted(a_times)  # all of a's frames
    b_times = [t for src, t in recorded if src == "b"]
    assert len(b_times) == 42 - 4, b_times  # all of b's but the 4 frames of the lost batch


def test_the_log_and_the_summary_name_the_batches_it_lacks(monkeypatch: pytest.MonkeyPatch, tmp_path: Any) -> None:
    """The recorder app itself (its McapLog) on the bus that loses b's second batch: the log's ``end`` metadata
    and summary.json list exactly that batch, with its sender; the status does not call it a forgery."""
    import json

    from federates.launch.runner import LaunchResult, build_app
    from federates.recording.mcaplog import iter_messages, summarize
    from federates.scenario import RECORDER, parse_scenario
    from federates.study.session import summarize_run

    monkeypatch.setattr(link, "RECORDER_BATCH_FRAMES", 4)
    scenario = parse_scenario({"name": RUN, "stop_time": STOP, "federates": {
        n: {"kind": "toy.counter", "period": "1ms", "params": {"log": False}} for n in ("a", "b")}})
    app = build_app(scenario, RECORDER, tmp_path)
    hub = OneBatchLost(RECORDER)
    errors: list[str] = []

    def recorder() -> None:
        try:
            with Federate(RECORDER, run_id=RUN, transport=hub.transport(), timeout=5, role="recorder") as fed:
                app.run(fed)
        except BaseException as exc:
            errors.append(f"{RECORDER}: {exc}")

    coord = Coordinator(run_id=RUN, transport=hub.transport(), expected=["a", "b", RECORDER], stop_time=STOP)
    outcome = coordinate_threads(
        coord, [functools.partial(counting_federate, hub, n, 5, errors) for n in ("a", "b")] + [recorder])
    hub.shutdown()
    assert not outcome.ok and hub.lost == [frame_key(RUN, "b", RECORDER)], (outcome.reason, hub.lost, errors)
    log = tmp_path / "run.mcap"
    end = {m.name: m.data for m in summarize(log).metadata}["end"]
    assert json.loads(end["missing_batches"]) == [{"federate": "b", "first": 1, "last": 1}], end
    assert "forged" not in end["status"] and "batch #1 of b" in end["status"], end
    b_steps = [m for m in iter_messages(log) if m.topic == "b/@time"]
    assert len(b_steps) == 42 - 4  # every frame of b but the lost batch's 4
    res = LaunchResult(False, RUN, tmp_path, outcome.reason, outcome.federate)
    assert summarize_run(res, scenario)["missing_batches"] == [{"federate": "b", "first": 1, "last": 1}]


def test_an_interrupt_as_the_recorder_creates_its_log_still_finalises_it(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Any
) -> None:
    """SIGINT reaches the recorder the moment its file appears (as when Ctrl-C or ``cosim run``'s forwarding
    lands there): the recorder already routes it to a clean stop, so the log ends with its ``end`` record."""
    import os
    import signal

    import federates.recording.mcaplog as mcaplog
    from federates.launch.runner import build_app
    from federates.recording.mcaplog import summarize
    from federates.scenario import RECORDER, parse_scenario

    class SignalledLog(mcaplog.McapLog):
        def __init__(self, *args: Any, **kw: Any) -> None:
            super().__init__(*args, **kw)
            os.kill(os.getpid(), signal.SIGINT)  # (handled in this, the main, thread before the next line)

    monkeypatch.setattr(mcaplog, "McapLog", SignalledLog)
    scenario = parse_scenario({"name": RUN, "stop_time": "3600s", "federates": {
        "a": {"kind": "toy.counter", "period": "1ms", "params": {"log": False}}}})
    app = build_app(scenario, RECORDER, tmp_path)
    hub = MemoryHub()
    errors: list[str] = []

    # (a run far longer than the recorder's 1 s drain: the interrupt, not the run's end, stops the recorder)
    coord = Coordinator(run_id=RUN, transport=hub.transport(), expected=["a", RECORDER], stop_time=3_600_000 * MS)
    outcomes: list[Any] = []
    threads = [threading.Thread(target=counting_federate, args=(hub, "a", 5, errors)),
               threading.Thread(target=lambda: outcomes.append(coord.run()))]
    for t in threads:
        t.start()
    recorder = Federate(RECORDER, run_id=RUN, transport=hub.transport(), timeout=5, role="recorder")
    with pytest.raises(KeyboardInterrupt), recorder as fed:  # (the recorder reports the interrupt once finalised)
        app.run(fed)
    for t in threads:
        t.join(timeout=30)
        assert not t.is_alive(), "the federation did not end after the recorder's interrupt"
    end = {m.name: m.data for m in summarize(tmp_path / "run.mcap").metadata}["end"]
    assert end["status"] == "interrupted", end
    assert outcomes and not outcomes[0].ok, outcomes  # (the recorder's departure ended the run)
