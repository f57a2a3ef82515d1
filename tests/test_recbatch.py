"""Recorder batches (federates.recbatch): the vectorised ordering of a burst is the plain (time, sender) sort,
and a frame interrupted while being added never reaches the recorder half-built."""

from __future__ import annotations

from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from federates.mcaprecords import scan_message_records
from federates.recbatch import BatchWriter, assemble, burst_frames, decode_batch, sender_channels

IDS = {
    src: {"x": 4 * k + 1, "@time": 4 * k + 2, "@msg": 4 * k + 3, "@security": 4 * k + 4}
    for k, src in enumerate(["a", "b", "c"])
}
TABLES = sender_channels(IDS)

# per sender: time steps (added up to times, so in order) and whether a frame carries a value
stream = st.lists(st.tuples(st.integers(0, 3), st.booleans()), min_size=1, max_size=30)


def _batches(src: str, steps: list[tuple[int, bool]], cuts: list[int]) -> list[Any]:
    w = BatchWriter(src, IDS[src])
    out, t = [], 0
    for k, (dt, has_value) in enumerate(steps):
        t += dt
        w.add(t, t + 1, 1000 + k, {"x": f'{{"value":{k}}}'} if has_value else None)
        if k in cuts or k == len(steps) - 1:
            b = decode_batch(w.encode(len(out)), TABLES)
            assert not isinstance(b, str), b
            out.append(b)
            w.clear()
    return out


@settings(max_examples=150, deadline=None)
@given(streams=st.dictionaries(st.sampled_from(["a", "b", "c"]), stream, min_size=1),
       data=st.data())  # fmt: skip
def test_assemble_orders_frames_like_a_plain_sort(streams: dict[str, list[Any]], data: Any) -> None:
    segments = []
    for src, steps in streams.items():
        cuts = data.draw(st.sets(st.integers(0, len(steps) - 1), max_size=4))
        for b in _batches(src, steps, sorted(cuts)):
            lo = data.draw(st.integers(0, len(b) - 1))
            segments.append((src, b, lo, data.draw(st.integers(lo + 1, len(b)))))
    records, where, count = assemble(segments)
    frames = burst_frames(segments)
    keys = [(fr.t, src) for src, fr in frames]
    assert keys == sorted(keys)  # (burst_frames is the reference: a stable sort by (time, sender))
    expected = b"".join(bytes(fr.batch.blob[fr.batch.start[fr.i] : fr.batch.start[fr.i + 1]]) for _, fr in frames)
    assert records == expected
    assert count == sum(fr.counted for _, fr in frames)
    scan = scan_message_records(records, where.lengths)
    assert not isinstance(scan, str), scan
    assert np.array_equal(scan.offsets, where.offsets) and np.array_equal(scan.channels, where.channels)
    assert np.array_equal(scan.log_times, where.log_times)


def test_a_frame_interrupted_while_added_is_left_out() -> None:
    """SIGINT raises in the federate's loop, possibly inside `BatchWriter.add`: the batch sent at the end
    must still be well-formed, with every whole frame and without the partial one."""
    w = BatchWriter("a", IDS["a"])
    w.add(0, 1, 5, {"x": '{"value":0}'})
    w.add(1, 2, 6, {"x": '{"value":1}'})
    w.parts += (b"\x05" + bytes(30), b"{}")  # a third frame's first record, as far as add got
    w.lens.append(33)
    w.ts.append(2)
    assert len(w) == 2
    b = decode_batch(w.encode(0, end=True), TABLES)
    assert not isinstance(b, str), b
    assert (b.t, b.end, b.counted) == ([0, 1], True, [1, 1])
