"""Wire hardening: decoders never fail with anything but ``TransportError``, and a federate drops (counts, logs)
malformed, oversized, wrong-schema and forged messages instead of crashing — while a real gap or a conflicting
duplicate in a legitimate stream still fails loudly. In-memory transport, threads in one process.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import pytest
from federation_threads import coordinate_threads
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from federates.engine.coordinator import Coordinator
from federates.engine.federate import Federate
from federates.engine.messages import Scalar
from federates.engine.protocol import MAX_WIRE_BYTES, Frame, decode, encode, frame_key
from federates.engine.screening import LOCAL, Screen, key_sender
from federates.engine.timing import MS
from federates.engine.transport import MemoryHub, MemoryTransport
from federates.errors import TransportError

RUN = "hard"
json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=4),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=3), inner, max_size=3),
    max_leaves=5,
)
FUZZ = settings(max_examples=300, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
frame_like = st.fixed_dictionaries(
    {"k": st.sampled_from(["f", "fb", "abort", "go", "rack", "zz"])},
    optional={
        "src": st.sampled_from(["a", "b", "rogue", 3]),
        "seq": st.integers(-2, 40) | json_values,
        "t": st.integers(-2, 10**12) | json_values,
        "next": st.integers(-2, 10**12) | json_values,
        "v": json_values,
        "m": json_values,
        "fin": json_values,
        "frames": json_values,
    },
)


@FUZZ
@given(st.binary(max_size=300))
def test_decode_raises_only_transport_error(payload: bytes) -> None:
    try:
        msg = decode(payload, "cosim/x/f/a/b")
    except TransportError:
        return
    assert isinstance(msg, dict) and isinstance(msg["k"], str)


@FUZZ
@given(frame_like)
def test_frame_parse_raises_only_transport_error(msg: dict[str, Any]) -> None:
    try:
        fr = Frame.parse(msg, "cosim/x/f/a/b")
    except TransportError:
        return
    assert isinstance(fr.seq, int) and fr.next >= fr.t and isinstance(fr.values, dict)
    assert all(isinstance(m, list) and len(m) == 3 for m in fr.messages)


def test_oversized_message_is_refused_by_decode() -> None:
    with pytest.raises(TransportError, match="bytes"):
        decode(b" " * (MAX_WIRE_BYTES + 1), "cosim/x/f/a/b")


def _planned_screen(role: str = "federate") -> Screen:
    """The screen of federate 'b' whose plan says 'a' publishes to it and, unless it is the recorder, that 'rec'
    records it."""
    screen = Screen("b", RUN, batches=role == "recorder", clock=lambda: 0)
    screen.expect("a")
    if role != "recorder":
        screen.recorder = "rec"
    return screen


@FUZZ
@given(
    key=st.sampled_from(
        [frame_key(RUN, s, "b") for s in ("a", "rec", "rogue", "_coord", "_local")] + ["weird", "a/b/c"]
    ),
    payload=st.binary(max_size=64) | frame_like.map(lambda m: json.dumps(m).encode()),
    role=st.sampled_from(["federate", "recorder"]),
    in_stream=st.booleans(),
)
def test_screen_drops_hostile_messages_without_raising(key: str, payload: bytes, role: str, in_stream: bool) -> None:
    screen = _planned_screen(role)
    try:
        got = screen.screen(key, payload, in_stream)
    except TransportError as exc:  # only a frame of a's own stream that it cannot explain: a gap (seq > 0)
        assert in_stream and "lost frame from a" in str(exc), exc
        return
    if got is None:
        assert screen.dropped == 1
        return
    msg, fr = got
    sender = key_sender(key)
    if msg["k"] in ("f", "fb"):
        assert sender == "a" and msg["src"] == "a"  # only the planned publisher, on its own key
        assert (fr is not None) == (msg["k"] == "f")
        assert fr is None or not in_stream or fr.seq == 0  # a frame counts only as the next of its stream
    elif msg["k"] == "rack":  # the recorder's acknowledgement: only from this federate's recorder
        assert sender == "rec" and role != "recorder" and fr is None
    else:
        assert sender in ("_coord", "_local") and fr is None


def _frame_of(seq: int, t: int, nxt: int, value: float = 1.0) -> bytes:
    return encode({"k": "f", "src": "a", "seq": seq, "t": t, "next": nxt, "v": {"x": {"value": value}}})


def test_screen_takes_a_stream_in_order_and_tells_replays_from_forgeries() -> None:
    """Crafted frames on a's key: the stream in order passes; an exact replay and a frame older than the window
    are security events (dropped, kept, passed on to the recorder); a gap, a conflicting duplicate and a promise
    taken back raise."""
    screen, on_a = _planned_screen(), frame_key(RUN, "a", "b")
    sent: list[str] = []
    screen.on_event = sent.append
    frames = [_frame_of(k, k * MS, (k + 1) * MS) for k in range(20)]
    for payload in frames:
        got = screen.screen(on_a, payload, True)
        assert got is not None and got[1] is not None
    assert screen.screen(on_a, frames[19], True) is None  # an exact replay of the last one
    assert screen.screen(on_a, frames[1], True) is None  # beyond the frames kept: cannot tell, stale
    assert [e["issue"] for e in screen.events] == ["replayed frame #19, expected #20", "stale (restarted or second "
                                                   "stream?) frame #1, expected #20"]  # fmt: skip
    assert [json.loads(e) for e in sent] == screen.events and screen.dropped == 2
    assert screen.screen(on_a, frames[3], False) is not None  # not in a stream: checked, not counted
    with pytest.raises(TransportError, match="two different frames #19"):
        screen.screen(on_a, _frame_of(19, 19 * MS, 20 * MS, 2.0), True)
    with pytest.raises(TransportError, match="lost frame from a"):
        screen.screen(on_a, _frame_of(21, 20 * MS, 21 * MS), True)
    with pytest.raises(TransportError, match="took back its time promise"):
        screen.screen(on_a, _frame_of(20, 19 * MS, 19 * MS), True)  # (promised 20 ms before)


def test_the_recorders_interrupt_passes_the_screen() -> None:
    screen = _planned_screen("recorder")
    assert screen.screen(frame_key(RUN, LOCAL, "b"), encode({"k": "interrupt"})) is not None
    # from anyone else on the bus it is a forgery: dropped and recorded
    assert screen.screen(frame_key(RUN, "a", "b"), encode({"k": "interrupt"})) is None
    assert [e["issue"] for e in screen.events] == ["a local 'interrupt' message not from this process"]


# ------------------------------------------------------------------ a federation under attack, in memory
Inject = Callable[[int, MemoryTransport, list[bytes]], None]


def run_pair(inject: Inject | None, stop_ms: int = 40) -> tuple[list[tuple[int, int, float]], Federate | None, str]:
    """Run a → b (b listens to a) for ``stop_ms``; ``inject(step, rogue, frames_a_sent_b)`` runs in a's loop.

    Returns what b saw per grant, b's Federate (for its counters) and the first error of any thread.
    """
    hub = MemoryHub()
    rogue = hub.transport()
    tap = rogue.inbox(frame_key(RUN, "a", "b"))  # the rogue listens to a's frames to b (no ACL: it can)
    captured: list[bytes] = []
    seen: list[tuple[int, int, float]] = []
    errors: list[str] = []
    feds: dict[str, Federate] = {}

    def fed_a() -> None:
        try:
            with Federate("a", run_id=RUN, transport=hub.transport(), timeout=10) as fed:
                pub = fed.publish("x", Scalar)
                fed.enter_initializing_mode()
                pub.publish(Scalar(value=-1.0))
                grant = fed.enter_executing_mode()
                k = 0
                while not grant.done:
                    pub.publish(Scalar(value=float(k)))
                    grant = fed.request_time(grant.time + MS)
                    while (got := tap.recv(0.0)) is not None:
                        captured.append(got[1])
                    if inject is not None:
                        inject(k, rogue, captured)
                    k += 1
        except BaseException as exc:
            errors.append(f"a: {exc}")

    def fed_b() -> None:
        try:
            with Federate("b", run_id=RUN, transport=hub.transport(), timeout=10) as fed:
                feds["b"] = fed
                inp = fed.subscribe("a/x", Scalar)
                fed.enter_initializing_mode()
                grant = fed.enter_executing_mode()
                while not grant.done:
                    if inp.updated:
                        seen.append((grant.time, inp.last_time or 0, inp.get().value))
                    grant = fed.request_time(grant.time + MS)
        except BaseException as exc:
            errors.append(f"b: {exc}")

    coord = Coordinator(run_id=RUN, transport=hub.transport(), expected=["a", "b"], stop_time=stop_ms * MS)
    outcome = coordinate_threads(coord, [fed_a, fed_b])
    rogue.close()
    return seen, feds.get("b"), (errors[0] if errors else ("" if outcome.ok else outcome.reason))


def _frame(src: str, seq: int, t: int, value: float) -> bytes:
    return encode({"k": "f", "src": src, "seq": seq, "t": t, "next": t + MS, "v": {"x": {"value": value}}})


HOSTILE = [
    b"\xff\xfe not json",
    b"[1, 2, 3]",
    b'{"k": 5}',
    b'{"k": "f", "src": "a", "seq": "zero", "t": 0, "next": 0}',  # wrong schema on a's own key
    b'{"k": "f", "src": "a", "seq": 1, "t": 5, "next": 1}',  # promise before its own time
    b'{"k": "f", "src": "a", "seq": 1, "t": 0, "next": 1, "m": [["ep"]]}',  # malformed targeted message
    b'{"k": "teleport"}',
]


def test_hostile_and_forged_messages_are_dropped_and_results_unchanged() -> None:
    clean, _, err = run_pair(None)
    assert not err and len(clean) == 41

    def inject(k: int, rogue: MemoryTransport, captured: list[bytes]) -> None:
        on_a = frame_key(RUN, "a", "b")
        if k == 3:
            for payload in HOSTILE:
                rogue.put(on_a, payload)
            rogue.put(on_a, b" " * (MAX_WIRE_BYTES + 1))  # oversized
        if k == 5:
            rogue.put(on_a, captured[2])  # an exact replay of a frame b already used
            rogue.put(frame_key(RUN, "rogue", "b"), _frame("rogue", 0, 5 * MS, 99.0))  # unknown sender
            rogue.put(frame_key(RUN, "rogue", "b"), _frame("a", 6, 5 * MS, 99.0))  # claims to be a
            rogue.put(on_a, encode({"k": "abort", "federate": "a", "reason": "forged"}))  # control, wrong key
        if k == 30:
            rogue.put(on_a, _frame("a", 0, 0, 99.0))  # restarted second stream, older than the window

    attacked, b, err = run_pair(inject)
    assert not err, err
    assert attacked == clean  # every forged value was dropped
    assert b is not None
    assert b.dropped == len(HOSTILE) + 1 + 5
    issues = [e["issue"] for e in b.security_events]
    assert len(issues) == 5, issues
    assert any("replayed frame #2" in i for i in issues)
    assert any("not one of this federate's publishers" in i for i in issues)
    assert any("claims sender 'a'" in i for i in issues)
    assert any("not from the coordinator" in i for i in issues)
    assert any("stale" in i for i in issues)


def test_gap_in_a_legitimate_stream_still_fails_loudly() -> None:
    def inject(k: int, rogue: MemoryTransport, captured: list[bytes]) -> None:
        if k == 3:
            rogue.put(frame_key(RUN, "a", "b"), _frame("a", 10**6, 3 * MS, 99.0))

    _, _, err = run_pair(inject)
    assert "lost frame from a" in err, err


def test_conflicting_duplicate_aborts_naming_the_forgery() -> None:
    """A forged frame that took a real frame's number: once the real one arrives the run cannot be trusted."""

    def inject(k: int, rogue: MemoryTransport, captured: list[bytes]) -> None:
        if k == 3:
            real = json.loads(captured[-1])
            rogue.put(frame_key(RUN, "a", "b"), _frame("a", real["seq"], real["t"], 12345.0))

    _, _, err = run_pair(inject)
    assert "two different frames" in err and "access control" in err, err


def run_with_recorder(
    inject: Callable[[int, MemoryTransport, list[bytes]], None] | None, monkeypatch: pytest.MonkeyPatch,
    every: int = 1, timeout: float = 10,
) -> tuple[list[tuple[str, int, Any]], str]:
    """a → b plus a recorder; ``inject(step, rogue, batches_a_sent_the_recorder)`` runs in a's loop; a publishes
    on every ``every``-th step; ``timeout`` bounds every wait of the federates (s)."""
    import federates.engine.recorder_link as link

    monkeypatch.setattr(link, "RECORDER_BATCH_FRAMES", 4)  # a batch every 4 frames: several per run
    hub = MemoryHub()
    rogue = hub.transport()
    tap = rogue.inbox(frame_key(RUN, "a", "rec"))
    captured: list[bytes] = []
    recorded: list[tuple[str, int, Any]] = []
    errors: list[str] = []

    def fed_a() -> None:
        try:
            with Federate("a", run_id=RUN, transport=hub.transport(), timeout=timeout) as fed:
                pub = fed.publish("x", Scalar)
                fed.enter_initializing_mode()
                grant = fed.enter_executing_mode()
                k = 0
                while not grant.done:
                    if k % every == 0:
                        pub.publish(Scalar(value=float(k)))
                    grant = fed.request_time(grant.time + MS)
                    while (got := tap.recv(0.0)) is not None:
                        captured.append(got[1])
                    if inject is not None:
                        inject(k, rogue, captured)
                    k += 1
        except BaseException as exc:
            errors.append(f"a: {exc}")

    def fed_rec() -> None:
        try:
            with Federate("rec", run_id=RUN, transport=hub.transport(), timeout=timeout, role="recorder") as fed:
                fed.enter_initializing_mode()
                recorded.extend((src, fr.t, fr.records()) for src, fr in fed.records())
        except BaseException as exc:
            errors.append(f"rec: {exc}")

    coord = Coordinator(run_id=RUN, transport=hub.transport(), expected=["a", "rec"], stop_time=40 * MS)
    outcome = coordinate_threads(coord, [fed_a, fed_rec])
    rogue.close()
    return recorded, (errors[0] if errors else ("" if outcome.ok else outcome.reason))


def test_recorder_drops_a_replayed_batch_and_records_everything(monkeypatch: pytest.MonkeyPatch) -> None:
    clean, err = run_with_recorder(None, monkeypatch)
    assert not err and len(clean) == 42  # the initialisation frame and 41 grants (0..40 ms)

    def inject(k: int, rogue: MemoryTransport, batches: list[bytes]) -> None:
        if k == 20:
            assert len(batches) >= 3
            rogue.put(frame_key(RUN, "a", "rec"), batches[1])  # exact replay
            rogue.put(frame_key(RUN, "a", "rec"), b'{"k":"fb","src":"a","seq":"x","frames":[]}')  # old JSON kind
            rogue.put(frame_key(RUN, "a", "rec"), batches[-1][:-3])  # truncated

    attacked, err = run_with_recorder(inject, monkeypatch)
    assert not err, err
    assert attacked == clean


def test_the_recorder_gets_each_value_in_the_frame_of_its_step(monkeypatch: pytest.MonkeyPatch) -> None:
    """A federate that publishes only on some steps: the frames kept by reference until the batch is sent
    (BatchWriter) must hold exactly that step's values (an empty step's dict is the federate's own and fills
    up again)."""
    recorded, err = run_with_recorder(None, monkeypatch, every=3)
    assert not err, err
    values = [(t, [d for ch, d in recs if ch == 1]) for _, t, recs in recorded]
    expected = [(k * MS, [b'{"value":%d.0}' % k] if k % 3 == 0 else []) for k in range(41)]
    assert values[0] == (-1, []) and values[1:] == expected  # (-1: initialisation, nothing published)


def test_recorder_aborts_on_a_conflicting_batch(monkeypatch: pytest.MonkeyPatch) -> None:
    def inject(k: int, rogue: MemoryTransport, batches: list[bytes]) -> None:
        if k == 20:
            forged = bytearray(batches[-1])  # same seq, one digit of its last record changed: still well-formed
            assert forged[-1:] == b"}" and forged[-2:-1].isdigit()
            forged[-2] = ord("7") if forged[-2] != ord("7") else ord("8")
            rogue.put(frame_key(RUN, "a", "rec"), bytes(forged))

    # (after the recorder's abort, a waits out its timeout for the recorder's acknowledgement: 2 s here)
    _, err = run_with_recorder(inject, monkeypatch, timeout=2)
    assert "two different batches" in err and "access control" in err, err


def _batch(frames: list[tuple[int, int, dict[str, str]]], *, seq: int = 0, src: str = "a") -> bytes:
    from federates.recording.batch import BatchWriter

    w = BatchWriter(src, IDS[src])
    for t, nxt, vals in frames:
        w.add(t, nxt, 123, vals)
    return w.encode(seq)


IDS = {"a": {"x": 1, "@time": 2, "@msg": 3, "@security": 4}, "b": {"y": 5, "@time": 6, "@msg": 7, "@security": 8}}


def test_recorder_batch_round_trip() -> None:
    """What a sender's BatchWriter encodes, decode_batch gives back: frames, records, counts, times."""
    from federates.recording.batch import burst_frames, decode_batch, sender_channels

    raw = _batch([(-1, 0, {"x": '{"value":1.0}'}), (0, 5, {}), (5, 10, {"x": '{"value":2.5}'})], seq=7)
    b = decode_batch(raw, sender_channels(IDS))
    assert not isinstance(b, str), b
    assert (b.src, b.seq, b.end, b.t, b.next, b.fin) == ("a", 7, False, [-1, 0, 5], [0, 5, 10], [False] * 3)
    assert b.counted == [1, 0, 1] and b.log_times.tolist() == [0, 0, 0, 5, 5]  # initialisation is logged at t = 0
    recs = [fr.records() for _, fr in burst_frames([("a", b, 0, len(b))])]
    assert recs == [
        [(1, b'{"value":1.0}'), (2, b'{"t_ns":-1,"next_ns":0}')],
        [(2, b'{"t_ns":0,"next_ns":5}')],
        [(1, b'{"value":2.5}'), (2, b'{"t_ns":5,"next_ns":10}')],
    ]


def test_recorder_batch_checks() -> None:
    """A recorder batch is trusted only when its sizes and counts add up, every message is on one of the sender's own
    channels, and its frames are in time order and promise no time before their own."""
    import struct

    from federates.recording.batch import decode_batch, sender_channels

    tables = sender_channels(IDS)
    good = _batch([(0, 1, {"x": '{"value":1.0}'}), (1, 2, {"x": '{"value":2.0}'})])
    assert not isinstance(decode_batch(good, tables), str)
    other = _batch([(0, 1, {})], src="b")
    chans_at = 28 + 1 + 2 * 29  # header, sender name, 2 frames: then the channel ids
    bad = {
        "truncated": good[:-1],
        "too short": good[:10],
        "no magic": b"{" + good[1:],
        "unknown sender": other[:28] + b"c" + other[29:],  # (the sender's name starts at byte 28)
        "a text too many": good + b"\x00{}",
        "other's channel": good[:chans_at] + struct.pack("<H", 5) + good[chans_at + 2 :],
        "unknown channel": good[:chans_at] + struct.pack("<H", 999) + good[chans_at + 2 :],
        "out of order": _batch([(1, 2, {}), (0, 1, {})]),
        "promise before its time": _batch([(3, 2, {})]),
    }
    for what, payload in bad.items():
        problem = decode_batch(payload, tables)
        assert isinstance(problem, str) and problem, what
