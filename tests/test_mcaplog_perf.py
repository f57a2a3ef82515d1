"""A long write through McapLog reads back completely (throughput is measured in bench/recorder_write.py, not
asserted here: speed lives in benchmarks)."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from mcap.writer import CompressionType, Writer

from federates.mcaplog import McapLog, read_messages
from federates.messages import GfmMeasurement

N = 200_000
PAYLOAD = GfmMeasurement(
    f_hz=59.98123, p_pu=0.51234, q_pu=0.1, s_pu=0.52, v_pu=1.01, pset_pu=0.5
).model_dump_json()


def _ours(path: Path) -> float:
    with McapLog(path, compression="zstd") as log:
        ids = [log.register_model(f"grid/gfm/gfm{i}", GfmMeasurement) for i in range(10)]
        data = PAYLOAD.encode()
        t0 = time.perf_counter()
        for k in range(N):
            log.write(ids[k % 10], k * 1000, k, data)
        log.flush()
        return N / (time.perf_counter() - t0)


def _bare(path: Path) -> float:
    """The mcap library alone, same data: the floor our wrapper is measured against."""
    with path.open("wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD, chunk_size=64 * 1024)
        w.start()
        sid = w.register_schema("GfmMeasurement", "jsonschema", b"{}")
        ids = [w.register_channel(f"grid/gfm/gfm{i}", "json", sid) for i in range(10)]
        data = PAYLOAD.encode()
        t0 = time.perf_counter()
        for k in range(N):
            w.add_message(ids[k % 10], k * 1000, data, k)
        w.flush()
        rate = N / (time.perf_counter() - t0)
        w.finish()
    return rate


@pytest.mark.slow
def test_long_write_reads_back(tmp_path: Path) -> None:
    ours = _ours(tmp_path / "ours.mcap")
    bare = _bare(tmp_path / "bare.mcap")
    print(f"\ncosim McapLog {ours / 1e3:.0f} k msg/s, bare mcap Writer {bare / 1e3:.0f} k msg/s (informational)")
    msgs = read_messages(tmp_path / "ours.mcap")
    assert len(msgs) == N
    assert [m.log_time_ns for m in msgs[:3]] == [0, 1000, 2000]
