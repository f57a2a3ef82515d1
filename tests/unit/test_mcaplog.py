"""MCAP recording: round trip through mcap's own reader, schemas, validation, summary, CSV export, errors."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from pydantic import BaseModel, Field

from federates.engine.messages import AttackRecord, GflMeasurement, GfmMeasurement, Setpoint, TripEvent
from federates.recording.mcaplog import (
    LogMessage,
    LogWriteError,
    McapLog,
    McapLogError,
    TruncatedLogError,
    export_csv,
    iter_messages,
    iter_raw_messages,
    read_messages,
    schema_errors,
    schema_for,
    summarize,
    validate,
)

T0 = 1_765_000_000_123_456_789  # wall clock ns, deliberately not round


def gfm(i: int) -> GfmMeasurement:
    return GfmMeasurement(
        f_hz=60 - i / 1000, p_pu=0.5 + i / 7, q_pu=-i / 3, s_pu=i / 9, v_pu=1.0, pset_pu=0.25 * i
    )


def gfl(i: int) -> GflMeasurement:
    return GflMeasurement(f_hz=59.9, p_pu=i / 11, q_pu=0.0, v_pu=0.98, tripped=i % 5 == 4)


def attack(i: int) -> AttackRecord:
    return AttackRecord(
        target="secondary/pset/gfm1",
        mode="bias",
        original_pu=None if i == 0 else i / 10,
        forged_pu=None if i == 3 else i / 10 + 0.2,
    )


# odd, large, non-monotonic across channels: times must survive exactly as integers
def sim_ns(i: int) -> int:
    return 2**62 + 7 * i + (i % 3)


def write_run(path: Path, n: int, **options: Any) -> dict[str, list[BaseModel]]:
    """Write n messages on each of four channels, mixing bytes, dicts and models as input."""
    written: dict[str, list[BaseModel]] = {
        "grid/gfm/gfm1": [],
        "grid/gfl/pv1": [],
        "attacker/record": [],
        "secondary/pset/gfm1": [],
    }
    with McapLog(path, **options) as log:
        ids = {
            "grid/gfm/gfm1": log.register_model("grid/gfm/gfm1", GfmMeasurement),
            "grid/gfl/pv1": log.register_model("grid/gfl/pv1", GflMeasurement),
            "attacker/record": log.register_model("attacker/record", AttackRecord),
        }
        log.register_channel(
            "secondary/pset/gfm1", "Setpoint", schema_for(Setpoint), metadata={"rate_hz": "1"}
        )
        for i in range(n):
            a, b, c, d = gfm(i), gfl(i), attack(i), Setpoint(p_pu=i / 13)
            log.write(ids["grid/gfm/gfm1"], sim_ns(i), T0 + i, a.model_dump_json().encode())
            log.write("grid/gfl/pv1", sim_ns(i), T0 + i, b)
            log.write(ids["attacker/record"], sim_ns(i), T0 + i, c.model_dump(mode="json"))
            log.write("secondary/pset/gfm1", sim_ns(i), T0 + i, d, sequence=i)
            for topic, msg in zip(written, (a, b, c, d), strict=True):
                written[topic].append(msg)
        log.add_metadata("run", {"run_id": "r1", "seed": "42"})
        log.add_attachment("scenario.yaml", b"grid: ieee123\n", "application/yaml")
    return written


MODELS: dict[str, type[BaseModel]] = {
    "grid/gfm/gfm1": GfmMeasurement,
    "grid/gfl/pv1": GflMeasurement,
    "attacker/record": AttackRecord,
    "secondary/pset/gfm1": Setpoint,
}


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_round_trip_through_mcap_reader(tmp_path: Path, compression: str) -> None:
    path = tmp_path / "run.mcap"
    n = 700  # several 4 KiB chunks
    written = write_run(path, n, compression=compression, chunk_size=4096)

    got: dict[str, list[tuple[int, int, bytes]]] = {}
    with path.open("rb") as f:
        reader = make_reader(f, validate_crcs=True)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert channel.message_encoding == "json"
            assert schema is not None and schema.encoding == "jsonschema"
            assert json.loads(schema.data) == schema_for(MODELS[channel.topic])
            got.setdefault(channel.topic, []).append((message.log_time, message.publish_time, message.data))
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.chunk_count > 4
        assert [m.name for m in reader.iter_metadata()] == ["run"]
        assert [a.name for a in reader.iter_attachments()] == ["scenario.yaml"]

    assert {t: len(v) for t, v in got.items()} == {t: n for t in written}
    for topic, rows in got.items():
        assert [r[0] for r in rows] == [sim_ns(i) for i in range(n)]  # exact int ns
        assert [r[1] for r in rows] == [T0 + i for i in range(n)]
        decoded = [MODELS[topic].model_validate_json(r[2]) for r in rows]
        assert decoded == written[topic]
    assert validate(path) == []


@settings(max_examples=60, deadline=None)
@given(
    rows=st.lists(
        st.tuples(
            st.integers(0, 2), st.integers(0, 2**64 - 1), st.integers(0, 2**64 - 1), st.integers(0, 2**32 - 1)
        ),
        max_size=60,
    )
)
def test_times_round_trip_exactly(
    tmp_path_factory: pytest.TempPathFactory, rows: list[tuple[int, ...]]
) -> None:
    path = tmp_path_factory.mktemp("rt") / "run.mcap"
    with McapLog(path, chunk_size=256) as log:
        ids = [log.register_model(f"t{i}", Setpoint) for i in range(3)]
        for ch, t, pub, seq in rows:
            log.write(ids[ch], t, pub, Setpoint(p_pu=ch), sequence=seq)
    with path.open("rb") as f:
        got = [
            (int(c.topic[1:]), m.log_time, m.publish_time, m.sequence)
            for _, c, m in make_reader(f).iter_messages(log_time_order=False)
        ]
    assert got == rows
    assert summarize(path).message_count == len(rows)


def test_raw_messages_are_the_published_bytes(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    payloads = [b'{"p_pu":0.1}', b'{"p_pu": 1e-7 }', b'{"p_pu":-0.0}']  # odd spellings survive as bytes
    with McapLog(path) as log:
        log.register_model("secondary/pset/gfm1", Setpoint)
        for k, data in enumerate(payloads):
            log.write("secondary/pset/gfm1", k, T0, data, sequence=10 + k)
    raw = list(iter_raw_messages(path))
    assert [(r.data, r.sequence, r.schema_name) for r in raw] == [
        (d, 10 + k, "Setpoint") for k, d in enumerate(payloads)
    ]


def test_schema_is_object_typed_with_units_and_self_contained() -> None:
    class Inner(BaseModel):
        v_pu: float = Field(ge=0, description="voltage, pu")

    class Outer(BaseModel):
        inner: Inner = Field(description="nested")
        many: list[Inner]

    schema = schema_for(Outer)
    assert schema["type"] == "object"
    assert "$defs" not in json.dumps(schema) and "$ref" not in json.dumps(schema)
    assert schema["properties"]["inner"]["properties"]["v_pu"]["description"] == "voltage, pu"
    assert schema["properties"]["inner"]["description"] == "nested"
    assert schema["properties"]["many"]["items"]["required"] == ["v_pu"]
    assert "Hz" in schema_for(GfmMeasurement)["properties"]["f_hz"]["description"]
    assert schema_errors(schema, {"inner": {"v_pu": 1.0}, "many": [{"v_pu": 2}]}) == []
    errors = schema_errors(schema, {"inner": {"v_pu": -1.0}, "many": [{}]})
    assert len(errors) == 2
    assert errors[0].startswith("inner.v_pu: -1.0 is less than the minimum of 0")
    assert errors[1].startswith("many.0: 'v_pu' is a required property")


def test_recursive_model_is_rejected() -> None:
    class Node(BaseModel):
        child: Node | None = None

    with pytest.raises(McapLogError, match="recursive"):
        schema_for(Node)


def test_iter_messages_time_order_and_topic_filter(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    times = [50, 10, 30, 20, 40, 0, 60, 5]  # out of order across several chunks
    with McapLog(path, chunk_size=64) as log:
        a = log.register_model("a", Setpoint)
        b = log.register_model("b", Setpoint)
        for k, t in enumerate(times):
            log.write(a if k % 2 else b, t, T0, Setpoint(p_pu=k))
    msgs = read_messages(path)
    assert [m.log_time_ns for m in msgs] == sorted(times)
    assert msgs[0] == LogMessage("a", 0, T0, {"p_pu": 5.0})  # k = 5 is odd: channel a
    only_a = list(iter_messages(path, ["a"]))
    assert [m.log_time_ns for m in only_a] == sorted(times[1::2])
    assert {m.topic for m in only_a} == {"a"}


def test_validate_reports_each_bad_message(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with McapLog(path) as log:
        cid = log.register_model("grid/gfm/gfm1", GfmMeasurement)
        tid = log.register_model("grid/events/trip", TripEvent)
        log.write(cid, 1_000_000_000, T0, gfm(1))
        bad = gfm(2).model_dump() | {"f_hz": "60", "extra": 1}
        del bad["p_pu"]
        log.write(cid, 2_000_000_000, T0, json.dumps(bad).encode())
        log.write(tid, 2_500_000_000, T0, b"{not json")
        log.write(tid, 3_000_000_000, T0, {"device": "pv1", "kind": "gfl", "t_s": 3.0, "reason": None})
    problems = validate(path)
    assert len(problems) == 5, problems
    at2 = sorted(p for p in problems if p.startswith("grid/gfm/gfm1 @ 2 s: "))
    assert len(at2) == 3
    assert any("'p_pu' is a required property" in p for p in at2)
    assert any("f_hz: '60' is not of type 'number'" in p for p in at2)
    assert any("('extra' was unexpected)" in p for p in at2)
    assert any(p.startswith("grid/events/trip @ 2.5 s: not valid JSON") for p in problems)
    assert "grid/events/trip @ 3 s: reason: None is not of type 'string'" in problems
    assert validate(path, max_problems=2)[-1] == "... and 3 more problems"


def test_schema_errors_give_the_path_and_every_problem() -> None:
    """The `jsonschema` library checks; each problem is one line: where in the message, then what."""
    s = {
        "type": "object",
        "properties": {
            "mode": {"enum": ["bias", "drop"]},
            "xs": {"type": "array", "items": {"type": "boolean"}, "minItems": 1},
        },
        "required": ["mode"],
        "additionalProperties": {"type": "number"},
    }
    assert schema_errors(s, {"mode": "bias", "xs": [True], "z": 1}) == []
    errors = schema_errors(s, {"mode": True, "xs": [1], "z": "s"})
    assert [e.partition(":")[0] for e in errors] == ["mode", "xs.0", "z"]
    assert schema_errors(s, {"xs": []})[0] == "'mode' is a required property"
    assert schema_errors({"enum": [1]}, True) != []  # JSON: true is not 1


def test_validate_flags_invalid_schemas_and_foreign_encodings(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with McapLog(path) as log:
        log.register_channel("odd", "Odd", {"type": "object", "properties": {"a": {"type": "objekt"}}})
        log.write("odd", 0, 0, {"a": {}})
    (problem,) = validate(path)
    assert problem.startswith("odd: schema 'Odd' is not a valid JSON Schema (") and "not checked" in problem


def test_summarize_finalized(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    write_run(path, 25)
    s = summarize(path)
    assert s.finalized
    assert s.message_count == 100
    assert (s.start_ns, s.end_ns) == (sim_ns(0), max(sim_ns(i) for i in range(25)))
    assert [(c.topic, c.schema_name, c.message_count) for c in s.channels] == [
        ("attacker/record", "AttackRecord", 25),
        ("grid/gfl/pv1", "GflMeasurement", 25),
        ("grid/gfm/gfm1", "GfmMeasurement", 25),
        ("secondary/pset/gfm1", "Setpoint", 25),
    ]
    assert [dict(c.metadata) for c in s.channels] == [{}, {}, {}, {"rate_hz": "1"}]
    assert [(m.name, dict(m.data)) for m in s.metadata] == [("run", {"run_id": "r1", "seed": "42"})]
    assert [(a.name, a.media_type, a.size_bytes) for a in s.attachments] == [
        ("scenario.yaml", "application/yaml", 14)
    ]
    text = s.describe()
    assert "finalized" in text and "grid/gfm/gfm1" in text and "seed=42" in text


def test_empty_log(tmp_path: Path) -> None:
    path = tmp_path / "empty.mcap"
    with McapLog(path) as log:
        log.register_model("a", Setpoint)
    s = summarize(path)
    assert (s.message_count, s.start_ns, s.end_ns) == (0, None, None)
    assert [(c.topic, c.message_count) for c in s.channels] == [("a", 0)]
    assert read_messages(path) == [] and validate(path) == []
    assert "no messages" in s.describe()


def test_export_csv(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    nested = {
        "type": "object",
        "properties": {"p": {"type": "object"}, "ok": {"type": "boolean"}, "xs": {"type": "array"}},
    }
    with McapLog(path) as log:
        log.register_model("grid/gfl/pv1", GflMeasurement)
        log.register_channel("x/nested", "Nested", nested)
        log.write("grid/gfl/pv1", 1, T0, gfl(4))
        log.write("grid/gfl/pv1", 1_500_000_000, T0, gfl(2))
        log.write("x/nested", 2_000_000_000, T0, {"p": {"a": 1, "b": {"c": 0.1}}, "ok": False})
        log.write("x/nested", 3_000_000_000, T0, {"p": {"a": 2}, "xs": [1, None], "ok": True})
    files = export_csv(path, tmp_path / "csv")
    assert [f.name for f in files] == ["grid__gfl__pv1.csv", "x__nested.csv"]
    rows = list(csv.reader(files[0].read_text().splitlines()))
    assert rows == [
        ["t_s", "f_hz", "p_pu", "q_pu", "v_pu", "tripped"],
        ["0.000000001", "59.9", repr(4 / 11), "0.0", "0.98", "true"],
        ["1.5", "59.9", repr(2 / 11), "0.0", "0.98", "false"],
    ]
    rows = list(csv.reader(files[1].read_text().splitlines()))
    assert rows == [
        ["t_s", "p.a", "p.b.c", "ok", "xs.0", "xs.1"],
        ["2", "1", "0.1", "false", "", ""],
        ["3", "2", "", "true", "1", ""],
    ]


def test_writer_errors_name_the_file_and_the_fix(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with McapLog(path) as log:
        cid = log.register_model("a", Setpoint)
        assert log.register_model("a", Setpoint) == cid  # idempotent
        with pytest.raises(McapLogError, match="already registered with schema 'Setpoint'"):
            log.register_model("a", TripEvent)
        with pytest.raises(
            McapLogError, match=r"run\.mcap: topic 'b' is not registered; call register_channel"
        ):
            log.write("b", 0, 0, b"{}")
        with pytest.raises(McapLogError, match="channel id 99 is not registered"):
            log.write(99, 0, 0, b"{}")
        with pytest.raises(McapLogError, match=r"integer nanoseconds, got 0\.5 .*round\(t_s \* 1e9\)"):
            log.write(cid, 0.5, 0, b"{}")  # type: ignore[arg-type]
        with pytest.raises(McapLogError, match=r"\[0, 2\*\*64\)"):
            log.write(cid, -1, 0, b"{}")
        with pytest.raises(McapLogError, match=r"sequence in \[0, 2\*\*32\).*sequence=4294967296"):
            log.write(cid, 0, 0, b"{}", sequence=2**32)
        with pytest.raises(McapLogError, match="not JSON-serialisable"):
            log.write(cid, 0, 0, {"p_pu": float("nan")})
        with pytest.raises(McapLogError, match=r"must map str to str.*'seed': int"):
            log.add_metadata("run", {"seed": 42})  # type: ignore[dict-item]
        with pytest.raises(McapLogError, match="not object-typed"):
            log.register_channel("c", "Num", {"type": "number"})
        log.write(cid, 5, 6, Setpoint(p_pu=1.0))
    with pytest.raises(McapLogError, match="closed"):
        log.write(cid, 0, 0, b"{}")
    log.close()  # idempotent
    assert [m.log_time_ns for m in read_messages(path)] == [5]  # failed writes left no trace
    assert validate(path) == []
    with pytest.raises(FileExistsError, match="overwrite=True"):
        McapLog(path)
    with pytest.raises(McapLogError, match="compression must be one of"):
        McapLog(tmp_path / "x.mcap", compression="gzip")  # type: ignore[arg-type]


def test_reader_rejects_non_mcap(tmp_path: Path) -> None:
    path = tmp_path / "notes.mcap"
    path.write_bytes(b"hello, this is not an mcap file")
    with pytest.raises(McapLogError, match="not an MCAP file"):
        summarize(path)


def test_exception_inside_with_block_still_finalises(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with pytest.raises(KeyboardInterrupt), McapLog(path) as log:
        log.register_model("a", Setpoint)
        log.write("a", 1, 2, Setpoint(p_pu=0.5))
        raise KeyboardInterrupt  # SIGINT during a run
    assert summarize(path).finalized
    assert read_messages(path, tolerate_truncation=False) == [LogMessage("a", 1, 2, {"p_pu": 0.5})]


def test_flush_interval_bounds_time_in_open_chunk(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    now = [0]
    log = McapLog(path, chunk_size=10**9, flush_interval_s=1.0, clock=lambda: now[0])
    log.register_model("a", Setpoint)
    sizes = []
    for k in range(6):
        now[0] = k * 400_000_000  # 0.4 s per message
        log.write("a", k, 0, Setpoint(p_pu=k))
        sizes.append(path.stat().st_size)
    # chunk opened at t=0 closes with the message at 1.2 s; the next opens at 1.6 s and is still open at 2.0 s
    assert [s > sizes[0] for s in sizes] == [False, False, False, True, True, True]
    assert sizes[3] == sizes[4] == sizes[5]
    assert [m.data["p_pu"] for m in read_messages(path)] == [0, 1, 2, 3]
    with pytest.raises(TruncatedLogError, match="tolerate_truncation=True"):
        read_messages(path, tolerate_truncation=False)
    log.close()
    assert len(read_messages(path, tolerate_truncation=False)) == 6


def test_a_declared_time_order_is_streamed_and_checked(tmp_path: Path) -> None:
    """A log declaring `TIME_ORDERED` (the recorder's) is read in file order; a false claim is an error."""
    from federates.recording.mcaplog import TIME_ORDERED, McapLogError

    def write(path: Path, times: list[int]) -> Path:
        with McapLog(path, chunk_size=64) as log:
            log.add_metadata(*TIME_ORDERED)
            a = log.register_model("a", Setpoint)
            for k, t in enumerate(times):
                log.write(a, t, T0, Setpoint(p_pu=k))
        return path

    good = write(tmp_path / "good.mcap", [0, 0, 5, 10, 10, 30])
    assert [m.data["p_pu"] for m in iter_messages(good)] == [0, 1, 2, 3, 4, 5]  # file order kept at equal times
    bad = write(tmp_path / "bad.mcap", [0, 20, 10])
    with pytest.raises(McapLogError, match="declares its messages in log-time order"):
        list(iter_messages(bad))
    assert [m.log_time_ns for m in iter_raw_messages(bad, time_order=False)] == [0, 20, 10]


def test_a_log_in_time_windows_reads_in_time_order_and_is_checked(tmp_path: Path) -> None:
    """A log declaring `time_windows` (what the recorder writes: windows of simulated time, by sender
    within one) is read in log-time order, equal times in file order; a window may come in two parts (the
    recorder held an open window too long), but a window that comes back after a later one is an error."""
    from federates.recording.mcaplog import McapLogError, time_windows

    def write(path: Path, order: list[tuple[str, int]]) -> Path:
        with McapLog(path, chunk_size=64) as log:
            log.add_metadata(*time_windows(100))
            chans = {src: log.register_model(f"{src}/x", Setpoint) for src in ("a", "b")}
            for k, (src, t) in enumerate(order):
                log.write(chans[src], t, T0 + k, Setpoint(p_pu=k))
        return path

    # window 0 by sender, then window 1 in two parts, then window 3
    order = [("a", 0), ("a", 0), ("a", 50), ("b", 0), ("b", 50), ("a", 100), ("b", 100), ("a", 150),
             ("b", 150), ("a", 300), ("b", 300)]  # fmt: skip
    good = write(tmp_path / "good.mcap", order)
    got = [(m.topic[0], m.log_time_ns, m.data["p_pu"]) for m in iter_messages(good)]
    assert got == [("a", 0, 0), ("a", 0, 1), ("b", 0, 3), ("a", 50, 2), ("b", 50, 4), ("a", 100, 5),
                   ("b", 100, 6), ("a", 150, 7), ("b", 150, 8), ("a", 300, 9), ("b", 300, 10)]  # fmt: skip
    with good.open("rb") as f:  # the library's own merge agrees on the times
        assert [m.log_time for _, _, m in make_reader(f).iter_messages(log_time_order=True)] == [t for _, t, _ in got]
    assert [m.log_time_ns for m in iter_raw_messages(good, time_order=False)] == [t for _, t in order]
    bad = write(tmp_path / "bad.mcap", [("a", 0), ("a", 150), ("b", 50)])
    with pytest.raises(McapLogError, match="declares its messages in windows of 100 ns"):
        list(iter_messages(bad))


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_time_ordered_logs_read_as_the_mcap_library_reads_them(tmp_path: Path, compression: str) -> None:
    """The recorder's logs are read by splitting each chunk with `struct` (mcaplog._chunk_messages, ~5x faster
    than the library's record loop): every message, topic filter and damaged chunk as the library sees them."""
    from federates.recording.mcaplog import TIME_ORDERED, McapLogError

    path = tmp_path / "run.mcap"
    with McapLog(path, compression=compression, chunk_size=512) as log:  # type: ignore[arg-type]
        log.add_metadata(*TIME_ORDERED)
        chans = {t: log.register_model(t, m) for t, m in MODELS.items()}
        sp = chans["secondary/pset/gfm1"]
        for k in range(300):
            log.write(sp, sim_ns(k), T0 + k, Setpoint(p_pu=k / 7))
            if k % 3 == 0:  # a channel in only some chunks
                log.write(chans["grid/gfl/pv1"], sim_ns(k), T0 + k, GflMeasurement(
                    f_hz=60.0, p_pu=k / 300, q_pu=0.0, v_pu=1.0, tripped=k > 200))
    with path.open("rb") as f:
        lib = [(c.topic, m.log_time, m.publish_time, m.sequence, m.data)
               for _, c, m in make_reader(f, validate_crcs=True).iter_messages(log_time_order=False)]
    ours = [(m.topic, m.log_time_ns, m.publish_time_ns, m.sequence, m.data)
            for m in iter_raw_messages(path, time_order=True)]
    assert ours == lib and len(lib) == 400
    pv = [m for m in iter_raw_messages(path, ["grid/gfl/pv1"])]
    assert [(m.topic, m.log_time_ns, m.data) for m in pv] == [(t, lt, d) for t, lt, _, _, d in lib
                                                               if t == "grid/gfl/pv1"]
    # a flipped byte inside a chunk: the CRC (or the decompressor) says so, the file is not read silently
    raw = bytearray(path.read_bytes())
    with path.open("rb") as f:
        first = make_reader(f).get_summary().chunk_indexes[0]  # type: ignore[union-attr]
    raw[first.chunk_start_offset + first.chunk_length - 20] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(raw))
    with pytest.raises(McapLogError):
        list(iter_raw_messages(bad))


def test_a_full_disk_leaves_the_chunks_written_before_and_says_so(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import errno
    import os

    import federates.recording.mcaplog as mcaplog

    path = tmp_path / "run.mcap"
    log = McapLog(path, chunk_size=512, flush_interval_s=None)
    log.register_model("a", Setpoint)
    real_write, room = os.write, [0]

    def full_disk(fd: int, data: Any) -> int:  # (the file system takes `room` more bytes, then ENOSPC)
        if room[0] <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        n = real_write(fd, bytes(data)[: room[0]])
        room[0] -= n
        return n

    for k in range(40):
        log.write("a", k, 0, Setpoint(p_pu=k))
    whole = path.stat().st_size
    room[0] = 700  # part of the next chunk fits, not all of it
    monkeypatch.setattr(mcaplog.os, "write", full_disk)
    with pytest.raises(LogWriteError, match=r"no space left on the file system of .* while writing run\.mcap"):
        for k in range(40, 400):
            log.write("a", k, 0, Setpoint(p_pu=k))
    # the chunks that fit stay; the one the disk took only part of is taken back (else the file is whole + 700)
    assert whole < path.stat().st_size < whole + 700, (whole, path.stat().st_size)
    with pytest.raises(LogWriteError):  # and nothing more is tried
        log.add_metadata("end", {"status": "x"})
    log.close()  # (quietly: the failure was raised already)
    monkeypatch.undo()
    got = [m.data["p_pu"] for m in read_messages(path)]
    assert got == list(range(len(got))) and len(got) >= 30, got  # every chunk before the failure reads
