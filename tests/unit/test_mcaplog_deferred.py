"""Deferred channels: registered with their planned ids, written into the file only with their first message."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from federates.recording.mcaplog import (
    EMPTY_CHANNELS,
    McapLog,
    channel_schemas,
    iter_messages,
    summarize,
    validate,
)
from federates.recording.records import scan_message_records

SCHEMA_A = {"type": "object", "title": "A", "properties": {"x": {"type": "number"}}}
SCHEMA_B = {"type": "object", "title": "B", "properties": {"y": {"type": "string"}}}


def _plan(log: McapLog) -> list[int]:
    return [
        log.register_channel("f/a", "A", SCHEMA_A, deferred=True),
        log.register_channel("f/b", "B", SCHEMA_B, deferred=True),  # stays empty
        log.register_channel("g/a", "A", SCHEMA_A, deferred=True),
        log.register_channel("g/b", "B", SCHEMA_B, deferred=True),
    ]


def _records(channel: int, t: int, data: bytes) -> bytes:
    return struct.pack("<BQHIQQ", 5, 22 + len(data), channel, 0, t, 7) + data


@pytest.mark.parametrize("path_kind", ["write", "write_many", "append_records"])
def test_a_channel_without_messages_is_not_in_the_file(tmp_path: Path, path_kind: str) -> None:
    path = tmp_path / "log.mcap"
    with McapLog(path, compression="none") as log:
        ids = _plan(log)
        assert ids == [1, 2, 3, 4]  # planned in registration order, whatever is written later
        # the first message is on the third channel: its id stays 3 (not the writer's next id, 1)
        if path_kind == "write":
            log.write(3, 0, 7, b'{"x":1}')
            log.write(1, 5, 7, b'{"x":2}')
            log.write(4, 5, 7, b'{"y":"s"}')
        elif path_kind == "write_many":
            log.write_many(0, 7, [(3, b'{"x":1}')])
            log.write_many(5, 7, [(1, b'{"x":2}'), (4, b'{"y":"s"}')])
        else:
            for batch in ([(3, 0, b'{"x":1}')], [(1, 5, b'{"x":2}'), (4, 5, b'{"y":"s"}')]):
                recs = [_records(c, t, d) for c, t, d in batch]
                scan = scan_message_records(b"".join(recs), np.array([len(r) for r in recs]))
                assert not isinstance(scan, str), scan
                log.append_records(b"".join(recs), scan)
    assert validate(path) == []
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    assert {c.id: c.topic for c in summary.channels.values()} == {1: "f/a", 3: "g/a", 4: "g/b"}
    assert list(summary.channels) == [1, 3, 4]  # the summary in id order, not in order of first message
    assert {s.id: s.name for s in summary.schemas.values()} == {1: "A", 2: "B"}
    assert [(m.topic, m.log_time_ns, m.data) for m in iter_messages(path)] == [
        ("g/a", 0, {"x": 1}), ("f/a", 5, {"x": 2}), ("g/b", 5, {"y": "s"})]  # fmt: skip
    assert set(channel_schemas(path)) == {"f/a", "g/a", "g/b"}
    s = summarize(path)
    meta = {m.name: m.data for m in s.metadata}
    assert {k: json.loads(v) for k, v in meta[EMPTY_CHANNELS].items()} == {"f/b": ["B", SCHEMA_B]}
    assert "planned, no messages (not in the file): f/b" in s.describe()


def test_an_unfinalised_log_declares_each_channel_before_its_first_message(tmp_path: Path) -> None:
    """Streaming readers (a crash, the live view) meet the Channel record before the messages on it."""
    path = tmp_path / "log.mcap"
    log = McapLog(path, compression="none", chunk_size=64)
    _plan(log)
    for t in range(4):
        log.write(1 + 2 * (t % 2), t, 7, b'{"x":%d}' % t)
    log.flush()
    # (not closed: the file has no summary and is read by streaming)
    assert [(m.topic, m.log_time_ns) for m in iter_messages(path)] == [("f/a", 0), ("g/a", 1), ("f/a", 2), ("g/a", 3)]
    assert set(channel_schemas(path)) == {"f/a", "g/a"}
    log.close()


def test_channels_not_deferred_are_declared_at_once(tmp_path: Path) -> None:
    path = tmp_path / "log.mcap"
    with McapLog(path) as log:
        log.register_channel("f/a", "A", SCHEMA_A)
        log.register_channel("f/b", "B", SCHEMA_B, deferred=True)
    assert set(channel_schemas(path)) == {"f/a"}
    assert np.array_equal(sorted(c.topic for c in summarize(path).channels), ["f/a"])
