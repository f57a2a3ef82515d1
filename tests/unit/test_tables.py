"""A log as pandas DataFrames (`federates.open_log`), the wide export, and following a log while it is written."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import threading
from collections.abc import Callable
from pathlib import Path

import pytest
from foxglove_layout import layout_problems, parse_path

import federates
from federates.engine.messages import GfmMeasurement, Scalar, TripEvent, TripEvents
from federates.recording.follow import FollowedChannel, FollowedMessage, Thinning, follow_log
from federates.recording.mcaplog import McapLog, McapLogError, export_csv, schema_for
from federates.recording.tables import units_of, write_wide

pd = pytest.importorskip("pandas")
MS = 1_000_000


def _scalar(description: str) -> dict:
    return {**schema_for(Scalar), "description": description}


@pytest.fixture
def log_path(tmp_path: Path) -> Path:
    path = tmp_path / "run.mcap"
    with McapLog(path) as log:
        log.register_channel("area1/f_hz", "Scalar", _scalar("area frequency, Hz"))
        log.register_model("grid/gfm/gfm1", GfmMeasurement)
        log.register_model("grid/events/trip", TripEvents)
        log.register_channel("area1/@time", "TimeRecord", {"type": "object", "properties": {}})
        # the initial value and the step-0 value, both at log time 0 (as the recorder writes them)
        log.write("area1/f_hz", 0, 0, Scalar(value=59.0))
        log.write("area1/f_hz", 0, 0, Scalar(value=60.0))
        for k in (1, 2, 3):
            log.write("area1/f_hz", k * 10 * MS, 0, Scalar(value=60.0 - k / 100))
            log.write("area1/@time", k * 10 * MS, 0, {"t_ns": k * 10 * MS, "next_ns": (k + 1) * 10 * MS})
        log.write("grid/gfm/gfm1", 5 * MS, 0,
                  GfmMeasurement(f_hz=59.9, p_pu=0.5, q_pu=0.1, s_pu=0.51, v_pu=1.0, pset_pu=0.5))
        log.write("grid/events/trip", 20 * MS, 0,
                  TripEvents(trips=[TripEvent(device="pv1", kind="gfl", t_s=0.02, reason="UF2")]))
    return path


def test_a_topic_is_a_frame_indexed_by_seconds_with_exact_ns_and_units(log_path: Path) -> None:
    log = federates.open_log(log_path)
    assert log.topics == ["area1/@time", "area1/f_hz", "grid/events/trip", "grid/gfm/gfm1"]
    f = log.frame("area1/f_hz")
    assert f.index.name == "t_s" and list(f.index) == [0.0, 0.01, 0.02, 0.03]
    assert f["t_ns"].tolist() == [0, 10 * MS, 20 * MS, 30 * MS] and str(f["t_ns"].dtype) == "int64"
    assert f["value"].tolist() == [60.0, 59.99, 59.98, 59.97]  # the step-0 value replaces the initial one
    assert f.attrs["units"] == {"t_ns": "ns", "value": "Hz"}
    assert f.attrs["descriptions"] == {"value": "area frequency, Hz"}
    assert f.attrs["topic"] == "area1/f_hz" and f.attrs["schema"] == "Scalar"
    g = log.frame("grid/gfm/gfm1")
    assert g.attrs["units"]["f_hz"] == "Hz" and g.attrs["units"]["p_pu"] == "pu of rating"
    trips = log.frame("grid/events/trip")
    assert trips["trips.0.device"].tolist() == ["pv1"]


def test_wide_has_one_row_per_time_and_a_column_per_field(log_path: Path) -> None:
    w = federates.open_log(log_path).wide()
    assert "area1/@time.t_ns" not in w.columns  # the recorder's own channels are left out
    assert w["t_ns"].tolist() == [0, 5 * MS, 10 * MS, 20 * MS, 30 * MS]
    assert pd.isna(w["area1/f_hz.value"].iloc[1]) and w["grid/gfm/gfm1.f_hz"].iloc[1] == 59.9
    assert w.attrs["units"]["area1/f_hz.value"] == "Hz"
    filled = federates.open_log(log_path).wide(["area1/f_hz", "grid/gfm/gfm1"], fill=True)
    assert filled["area1/f_hz.value"].tolist() == [60.0, 60.0, 59.99, 59.98, 59.97]


def test_unknown_topic_names_what_the_log_has(log_path: Path) -> None:
    with pytest.raises(McapLogError, match=r"no channel 'area9/f_hz'; the log has area1/@time, area1/f_hz"):
        federates.open_log(log_path).frame("area9/f_hz")
    with pytest.raises(McapLogError, match="no such log"):
        federates.open_log(log_path.parent / "nothing.mcap")


def test_units_come_from_the_last_comma_of_a_description() -> None:
    assert units_of(schema_for(GfmMeasurement))["v_pu"] == "pu"
    assert units_of(schema_for(TripEvent)) == {"t_s": "s"}  # "device name" etc. have none
    assert units_of(_scalar("tie export, pu")) == {"value": "pu"}
    assert units_of(_scalar("a count")) == {}


def test_wide_csv_has_units_in_the_header_and_exact_times(log_path: Path, tmp_path: Path) -> None:
    out = write_wide(log_path, tmp_path / "wide.csv")
    rows = list(csv.reader(out.read_text().splitlines()))
    assert rows[0][:2] == ["t_s", "area1/f_hz.value [Hz]"] and "grid/gfm/gfm1.p_pu [pu of rating]" in rows[0]
    assert [r[0] for r in rows[1:]] == ["0", "0.005", "0.01", "0.02", "0.03"]
    assert rows[1][1] == "60.0" and rows[2][1] == ""
    with pytest.raises(McapLogError, match=r"\.csv or \.parquet"):
        write_wide(log_path, tmp_path / "wide.xlsx")


def test_parquet_without_pyarrow_says_how_to_get_it(log_path: Path, tmp_path: Path) -> None:
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        with pytest.raises(McapLogError, match="pip install pyarrow"):
            write_wide(log_path, tmp_path / "wide.parquet")
    else:
        back = pd.read_parquet(write_wide(log_path, tmp_path / "wide.parquet"))
        assert back["t_ns"].tolist() == [0, 5 * MS, 10 * MS, 20 * MS, 30 * MS]
        assert back.attrs["units"]["area1/f_hz.value"] == "Hz"


def test_per_topic_csv_keeps_one_row_at_t0_and_names_recorder_channels_plainly(
    log_path: Path, tmp_path: Path
) -> None:
    files = export_csv(log_path, tmp_path / "csv")
    assert [f.name for f in files] == ["area1__@time.csv", "area1__f_hz.csv", "grid__events__trip.csv",
                                       "grid__gfm__gfm1.csv"]
    rows = list(csv.reader(files[1].read_text().splitlines()))
    assert rows == [["t_s", "value"], ["0", "60.0"], ["0.01", "59.99"], ["0.02", "59.98"], ["0.03", "59.97"]]


def test_importing_federates_loads_no_pandas() -> None:
    code = "import sys, federates; federates.open_log; federates.run; print('pandas' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60)
    assert out.stdout.strip() == "False"


def test_follow_yields_each_chunk_as_it_is_written_and_ends_with_the_log(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    stop = threading.Event()
    got: list[FollowedChannel | FollowedMessage] = []
    arrived = threading.Condition()

    def follow() -> None:
        for item in follow_log(path, stop, poll_s=0.01):
            with arrived:
                got.append(item)
                arrived.notify_all()

    thread = threading.Thread(target=follow, daemon=True)
    thread.start()
    log = McapLog(path, flush_interval_s=None)
    log.register_channel("area1/f_hz", "Scalar", _scalar("area frequency, Hz"))
    log.write("area1/f_hz", 10 * MS, 0, Scalar(value=60.0))
    log.flush()  # the chunk is in the file: the follower sees it before the log is closed
    with arrived:
        assert arrived.wait_for(lambda: len(got) == 2, timeout=30)
    assert isinstance(got[0], FollowedChannel) and got[0].topic == "area1/f_hz" and got[0].schema_name == "Scalar"
    assert got[1] == FollowedMessage(got[0].id, 10 * MS, b'{"value":60.0}')
    log.write("area1/f_hz", 20 * MS, 0, Scalar(value=59.5))
    log.close()
    thread.join(30)  # ends at the log's end, without stop being set
    assert not thread.is_alive()
    assert [m.log_time_ns for m in got if isinstance(m, FollowedMessage)] == [10 * MS, 20 * MS]


def _written_log(path: Path) -> None:
    """A closed log: area1/f_hz every 1 ms for 30 ms; trip events at 1, 2, 3 ms; an @msg record at 7 ms
    written after one at 9 ms (file order is not log-time order within a window)."""
    with McapLog(path) as log:
        log.register_channel("area1/f_hz", "Scalar", _scalar("area frequency, Hz"))
        log.register_model("grid/events/trip", TripEvents)
        log.register_channel("area1/@msg", "MessageRecord", {"type": "object", "properties": {}})
        for k in range(30):
            log.write("area1/f_hz", k * MS, 0, Scalar(value=60.0 - k / 1000))
        for k in (1, 2, 3):
            log.write("grid/events/trip", k * MS, 0,
                      TripEvents(trips=[TripEvent(device=f"pv{k}", kind="gfl", t_s=k / 1000, reason="UF2")]))
        log.write("area1/@msg", 9 * MS, 0, {"n": 1})
        log.write("area1/@msg", 7 * MS, 0, {"n": 2})


def test_follow_thins_the_channels_it_is_told_to_and_yields_the_others_in_full(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    _written_log(path)
    thin = Thinning()
    kept: dict[str, list[int]] = {}
    topics: dict[int, str] = {}
    for item in follow_log(path, threading.Event(), thin=thin):
        if isinstance(item, FollowedChannel):
            topics[item.id] = item.topic
            if item.topic == "area1/f_hz":
                thin.set_every(item.id, 10 * MS)
        else:
            kept.setdefault(topics[item.channel_id], []).append(item.log_time_ns)
    assert kept == {
        "area1/f_hz": [0, 10 * MS, 20 * MS],  # one per 10 ms of log time
        "grid/events/trip": [MS, 2 * MS, 3 * MS],  # not told: every message
        "area1/@msg": [9 * MS, 7 * MS],  # in full, even back in log time
    }
    with pytest.raises(ValueError, match="give 0"):
        thin.set_every(0, -1)


def test_follow_without_thinning_yields_every_message_in_file_order(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    _written_log(path)
    times = [m.log_time_ns for m in follow_log(path, threading.Event()) if isinstance(m, FollowedMessage)]
    assert times == [k * MS for k in range(30)] + [MS, 2 * MS, 3 * MS, 9 * MS, 7 * MS]


def _layout_schemas() -> dict[str, tuple[str, dict]]:
    from federates.engine.messages import CollapseEvent, GridEvents, Setpoint

    return {
        "grid/gfm/gfm1": ("GfmMeasurement", schema_for(GfmMeasurement)),
        "grid/events/trip": ("TripEvents", schema_for(TripEvents)),
        "grid/events/collapse": ("CollapseEvent", schema_for(CollapseEvent)),
        "grid/events/scheduled": ("GridEvents", schema_for(GridEvents)),
        "dac-gfm1/pset": ("Setpoint", schema_for(Setpoint)),
        "area1/f_hz": ("Scalar", _scalar("area frequency, Hz")),
        "grid/@time": ("TimeRecord", {"type": "object", "properties": {"t_ns": {}}}),
    }


def test_a_layout_plots_frequencies_powers_and_set_points_and_tabs_the_events() -> None:
    from federates.study.layouts import layout_for

    schemas = _layout_schemas()
    counts = dict.fromkeys(schemas, 10) | {"grid/events/collapse": 0}
    layout = layout_for(schemas, counts)
    text = json.dumps(layout)
    config = layout["configById"]
    plots = {c["foxglovePanelTitle"]: [s["value"] for s in c["paths"]]
             for k, c in config.items() if k.startswith("Plot!")}
    assert plots == {
        "Frequency, Hz": ['"area1/f_hz".value', '"grid/gfm/gfm1".f_hz'],
        "Active power, pu of rating": ['"grid/gfm/gfm1".p_pu'],
        "Set-points, pu": ['"dac-gfm1/pset".p_pu'],
    }
    tabs = config["Tab!events"]["tabs"]
    raw = [config[t["layout"]]["topicPath"] for t in tabs]
    assert raw == ['"grid/events/scheduled"', '"grid/events/trip"']  # the empty collapse channel is left out
    assert "@time" not in text
    assert layout["layout"] == {
        "first": {"first": "Plot!frequency", "second": {"first": "Plot!power", "second": "Plot!setpoints",
                                                          "direction": "row", "splitPercentage": 50.0},
                  "direction": "row", "splitPercentage": 33.333},
        "second": "Tab!events", "direction": "column", "splitPercentage": 75,
    }
    assert layout_for(schemas, counts) == layout  # fixed panel ids: the same channels give the same file


def test_a_written_layout_has_the_app_format_and_names_recorded_fields_only() -> None:
    from federates.study.layouts import layout_for

    schemas = _layout_schemas()
    counts = dict.fromkeys(schemas, 10) | {"grid/events/collapse": 0}
    channels = {t: (s, counts[t]) for t, (_, s) in schemas.items()}
    assert layout_problems(layout_for(schemas, counts), channels) == []
    assert layout_problems(layout_for({}, {}), {}) == []  # nothing to plot: one empty raw-message panel


def test_the_layout_check_finds_each_kind_of_problem() -> None:
    from federates.study.layouts import layout_for

    schemas = _layout_schemas()
    counts = dict.fromkeys(schemas, 10)
    channels = {t: (s, counts[t]) for t, (_, s) in schemas.items()}
    good = layout_for(schemas, counts)

    def broken(change: Callable[[dict], object]) -> list[str]:
        layout = json.loads(json.dumps(good))
        change(layout)
        return layout_problems(layout, channels)

    def path(layout: dict, value: str) -> None:
        layout["configById"]["Plot!frequency"]["paths"][0]["value"] = value

    assert broken(lambda d: d.pop("playbackConfig")) == ["top level: 'playbackConfig' missing or not a <class 'dict'>"]
    assert broken(lambda d: d["configById"].pop("Plot!power")) == [
        "layout.first.second.first: panel 'Plot!power' has no entry in configById"]
    assert broken(lambda d: d["configById"].update({"Plot!extra": {"paths": []}})) == [
        "panel 'Plot!extra' is in configById but not in the layout", "Plot!extra: no paths"]
    assert broken(lambda d: d["layout"].update(direction="diagonal")) == [
        "layout: split direction 'diagonal' is not row or column"]
    assert broken(lambda d: path(d, '"area9/f_hz".value')) == [
        "Plot!frequency: \"area9/f_hz\".value: topic 'area9/f_hz' is not in the log"]
    assert broken(lambda d: path(d, '"area1/f_hz".f_hz')) == [
        "Plot!frequency: \"area1/f_hz\".f_hz: no field 'f_hz' (fields: value)"]
    assert broken(lambda d: path(d, '"area1/f_hz"')) == ['Plot!frequency: "area1/f_hz": names no field']
    assert broken(lambda d: path(d, '"area1/f_hz".value!')) == [
        "Plot!frequency: '\"area1/f_hz\".value!': cannot parse '!' (expected .field or .field[index])"]
    assert layout_problems(good, channels | {"area1/f_hz": (channels["area1/f_hz"][0], 0)}) == [
        "Plot!frequency: \"area1/f_hz\".value: topic 'area1/f_hz' has no messages"]


def test_message_paths_parse_as_foxglove_reads_them() -> None:
    assert parse_path('"grid/gfm/gfm1".f_hz') == ("grid/gfm/gfm1", ["f_hz"])
    assert parse_path('"dac-gfm1/pset".p_pu') == ("dac-gfm1/pset", ["p_pu"])
    assert parse_path("/grid/f_hz.f_hz[0]") == ("/grid/f_hz", ["f_hz", 0])
    assert parse_path('"a/b".events[2]."at_s"') == ("a/b", ["events", 2, "at_s"])
    with pytest.raises(ValueError, match="no topic"):
        parse_path(".f_hz")


def test_live_without_a_port_means_the_default_one() -> None:
    from federates.cli import _optional_port

    assert _optional_port(["run", "s.yaml", "--live"]) == ["run", "s.yaml", "--live", "8765"]
    assert _optional_port(["run", "s.yaml", "--live", "-q"]) == ["run", "s.yaml", "--live", "8765", "-q"]
    assert _optional_port(["run", "s.yaml", "--live", "9000"]) == ["run", "s.yaml", "--live", "9000"]
    assert _optional_port(["validate", "--live"]) == ["validate", "--live"]


@pytest.mark.parametrize("name", ["black_start", "cyber_attack", "transients"])
def test_the_shipped_layouts_have_the_app_format_and_name_only_federates_of_their_scenario(name: str) -> None:
    """scenarios/foxglove/<name>.json is the layout a run of scenarios/<name>.yaml writes (regenerate: run it and
    copy foxglove_layout.json; tests/integration/test_event_channels.py checks it against such a run)."""
    root = Path(__file__).resolve().parents[2]
    layout = json.loads((root / "scenarios" / "foxglove" / f"{name}.json").read_text())
    assert set(layout) == {"configById", "layout", "globalVariables", "userNodes", "linkedGlobalVariables",
                           "playbackConfig"}
    federates_of = set(federates.load_scenario(root / "scenarios" / f"{name}.yaml")["federates"])
    paths = [s["value"] for k, c in layout["configById"].items() if k.startswith("Plot!") for s in c["paths"]]
    paths += [c["topicPath"] for k, c in layout["configById"].items() if k.startswith("RawMessages!")]
    topics = {parse_path(p)[0] for p in paths}
    assert topics and {t.partition("/")[0] for t in topics} <= federates_of, topics
    assert "grid/events/scheduled" in topics
