"""Figures from recorded runs: built from synthetic logs that use the topic conventions of the federates."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
from log_helpers import PNG_MAGIC, check_png, write_log

from federates.engine.messages import GfmMeasurement, Scalar
from federates.recording.mcaplog import McapLog, schema_for
from federates.study.plotting import PlotError, plot_compare, plot_run, plot_sweep


def test_full_run_has_four_panels(tmp_path: Path) -> None:
    log = tmp_path / "attack" / "run.mcap"
    log.parent.mkdir()
    write_log(log, dac=False)
    result = plot_run(log, tmp_path / "fig.png", band_hz=(59.9, 60.1))
    check_png(result.path)
    assert result.n_axes == 4
    assert result.panels == ("frequency", "gfm", "gfl", "attack")
    assert result.runs == ("attack",)  # run.mcap is labelled by its run directory
    freq_legend, gfm_legend, gfl_legend, attack_legend = result.legends
    assert {
        "GFM gfm1, gfm2",  # one colour per source family
        "diesel dg1",
        "bus b57",
        "safe band 59.9–60.1 Hz",
        "UF2 trip 56.5 Hz (IEEE 1547)",  # the dip reaches 56 Hz: the threshold is on the axis
        "collapse",
    } <= set(freq_legend)
    assert {"gfm1 P output", "gfm2 P_set applied"} <= set(gfm_legend)
    assert "gfm1 P* from secondary" not in gfm_legend  # under attack, panel (d) has it beside the forged one
    assert gfl_legend == ("GFL pv1", "GFL pv2", "trip (IEEE 1547)")
    assert set(attack_legend) == {
        "gfm1 original P*",
        "gfm1 forged P*",
        "gfm2 original P*",
        "gfm2 forged P*",
    }


def test_panels_follow_topics(tmp_path: Path) -> None:
    log = tmp_path / "dac.mcap"
    write_log(log, dac=True, attack=False)
    result = plot_run(log, tmp_path / "fig.png")
    check_png(result.path)
    assert (result.n_axes, result.panels) == (3, ("frequency", "gfm", "gfl"))
    assert {"gfm1 P* from secondary", "gfm1 P_set from DAC"} <= set(result.legends[1])
    assert "gfm1 P_set applied" not in result.legends[1]  # the DAC output is the applied set-point
    assert "trip (IEEE 1547)" not in result.legends[2]  # nothing tripped with the DAC


def test_trip_markers_from_tripped_flag_without_event_channel(tmp_path: Path) -> None:
    log = tmp_path / "nodac.mcap"
    write_log(log, dac=False, attack=False, trips=False, events=False)
    result = plot_run(log, tmp_path / "fig.png")
    assert result.panels == ("frequency", "gfm", "gfl")
    assert "trip (IEEE 1547)" in result.legends[2]
    assert "collapse" not in result.legends[0]


def test_compare_overlays_both_runs(tmp_path: Path) -> None:
    with_dac, without_dac = tmp_path / "with.mcap", tmp_path / "without.mcap"
    write_log(with_dac, dac=True, attack=False)
    write_log(without_dac, dac=False, attack=False)
    result = plot_compare(with_dac, without_dac, tmp_path / "compare.png")
    check_png(result.path)
    assert result.n_axes == 3
    assert result.runs == ("with DAC", "without DAC")
    assert result.title == "With and without DAC"
    freq_legend = result.legends[0]
    # a colour per family shared by both runs, a line style per run keyed at the end of every legend
    assert {"GFM gfm1, gfm2", "without DAC · collapse"} <= set(freq_legend)
    assert freq_legend[-2:] == ("with DAC (solid)", "without DAC (dashed)")
    assert all(legend[-2:] == ("with DAC (solid)", "without DAC (dashed)") for legend in result.legends)
    assert "without DAC · trip (IEEE 1547)" in result.legends[2]
    assert "with DAC · trip (IEEE 1547)" not in result.legends[2]


def test_gfl_panel_in_kw_with_total_when_rated(tmp_path: Path) -> None:
    log = tmp_path / "rated.mcap"
    write_log(log, dac=False, attack=False, ratings_kva={"pv1": "30", "pv2": "20.5"})
    result = plot_run(log, tmp_path / "fig.png")
    assert result.legends[2] == ("GFL pv1", "GFL pv2", "GFL total", "trip (IEEE 1547)")


def test_gfl_panel_in_pu_unless_every_gfl_is_rated(tmp_path: Path) -> None:
    log = tmp_path / "half.mcap"
    write_log(log, dac=False, attack=False, ratings_kva={"pv1": "30"})
    assert "GFL total" not in plot_run(log, tmp_path / "fig.png").legends[2]
    bad = tmp_path / "bad.mcap"
    write_log(bad, attack=False, ratings_kva={"pv1": "30 kVA", "pv2": "1"})
    with pytest.raises(
        PlotError, match=r"grid/gfl/pv1 has rating_kva='30 kVA'; record the rating as kVA > 0"
    ):
        plot_run(bad, tmp_path / "fig.png")


def test_incomplete_recording_is_flagged(tmp_path: Path) -> None:
    log = tmp_path / "crashed.mcap"
    write_log(log, close=False)  # as if SIGKILLed: only complete chunks are in the file
    result = plot_run(log, tmp_path / "fig.png", title="Crashed run")
    check_png(result.path)
    assert result.title == "Crashed run  [recording incomplete: crashed]"


def test_nothing_to_plot(tmp_path: Path) -> None:
    log = tmp_path / "toy.mcap"
    with McapLog(log) as w:
        w.register_channel("toy/name", "Name", {"type": "object", "properties": {"name": {"type": "string"}}})
        w.write("toy/name", 0, 0, b'{"name": "a"}')
        w.register_model("toy/@time", Scalar)  # bookkeeping channels (@time, @msg, @security) are not data
        w.write("toy/@time", 0, 0, Scalar(value=1.0))
    with pytest.raises(PlotError, match=r"nothing to plot in toy: no numeric channel; expected grid/gfm/\*"):
        plot_run(log, tmp_path / "fig.png")
    assert not (tmp_path / "fig.png").exists()


def _scalar_log(path: Path, topics: dict[str, str], *, steps: int = 200) -> None:
    """A toy run: one Scalar channel per topic (described as "<what>, <unit>" like the toy federates')."""
    with McapLog(path) as w:
        for topic, desc in topics.items():
            w.register_channel(topic, "Scalar", {**schema_for(Scalar), "description": desc})
        for k in range(steps):
            for j, topic in enumerate(topics):
                w.write(topic, k * 10_000_000, k, Scalar(value=60.0 - 0.1 * j * math.sin(k / 20)))


def test_generic_panels_from_the_schemas(tmp_path: Path) -> None:
    log = tmp_path / "two_area" / "run.mcap"
    log.parent.mkdir()
    _scalar_log(log, {"area1/p_tie_pu": "tie export, pu", "area1/f_hz": "area frequency, Hz",
                      "area2/f_hz": "area frequency, Hz", "area2/p_tie_pu": "tie export, pu"})
    result = plot_run(log, tmp_path / "fig.png")
    check_png(result.path)
    assert result.panels == ("f_hz", "p_tie_pu")  # one per quantity, frequency first
    assert result.legends == (("area1", "area2"), ("area1", "area2"))
    both = plot_run([log, log], tmp_path / "both.png", labels=["a", "b"])
    assert both.legends[0] == ("area1", "area2", "a (solid)", "b (dashed)")


def test_frequency_axis_zooms_to_the_band_and_the_data(tmp_path: Path) -> None:
    log = tmp_path / "small.mcap"
    with McapLog(log) as w:
        w.register_model("grid/gfm/g1", GfmMeasurement)
        for k in range(500):
            f = 60.0 + 0.15 * math.sin(k / 50)  # 59.85-60.15 Hz: the UF2 line would flatten it
            w.write("grid/gfm/g1", k * 10_000_000, k, GfmMeasurement(
                f_hz=f, p_pu=0.5, q_pu=0.0, s_pu=0.5, v_pu=1.0, pset_pu=0.5))
    result = plot_run(log, tmp_path / "fig.png", band_hz=(59.9, 60.1))
    lo, hi = result.ylims[0]
    assert 59.8 < lo < 59.85 and 60.15 < hi < 60.2
    assert "UF2 trip 56.5 Hz (IEEE 1547)" not in result.legends[0]  # off-scale: written on the panel instead
    deep = tmp_path / "deep.mcap"
    write_log(deep, dac=False, attack=False)  # dips to 56.5 Hz: the threshold is part of the axis
    assert plot_run(deep, tmp_path / "deep.png").ylims[0][0] < 56.5


@pytest.mark.parametrize(("enabled", "label"), [(True, "gfm1 P_set from DAC"),
                                                (False, "gfm1 P_set, DAC off (= P*)")])
def test_dac_set_point_label_follows_the_recorded_scenario(tmp_path: Path, enabled: bool, label: str) -> None:
    log = tmp_path / "run.mcap"
    write_log(log, dac=True, attack=True, scenario=_SCENARIO(enabled))
    result = plot_run(log, tmp_path / "fig.png")
    other = "gfm1 P_set, DAC off (= P*)" if enabled else "gfm1 P_set from DAC"
    assert label in result.legends[1] and other not in result.legends[1]
    assert result.events == ("islanding (1 s)", "load_kw 1200 (3 s)", "attack (bias) on gfm1 (5–15 s)",
                             "Sw7 closes (12 s)")


def _SCENARIO(dac_enabled: bool) -> dict[str, Any]:
    return {"name": "synthetic", "federates": {
        "grid": {"kind": "grid", "params": {"events": [
            {"at": "1s", "switch": "Sw4", "closed": False, "note": "islanding - the microgrids lose a block"},
            {"at": "12s", "switch": "Sw7", "closed": True}]}},
        "plant": {"kind": "toy.plant", "params": {"load_steps": [{"at": "3s", "load_kw": 1200}]}},
        "off": {"kind": "toy.plant", "enabled": False, "params": {"load_steps": [{"at": "4s", "load_kw": 1}]}},
        "attacker": {"kind": "attacker", "params": {"targets": ["gfm1"], "mode": "bias", "start": "5s",
                                                    "end": "15s"}},
        "dac-gfm1": {"kind": "dac", "params": {"gfm": "gfm1", "enabled": dac_enabled}},
        "dac-gfm2": {"kind": "dac", "params": {"gfm": "gfm2", "enabled": dac_enabled}},
    }}


@pytest.mark.parametrize(("suffix", "magic"), [(".svg", b"<?xml"), (".pdf", b"%PDF-"), (".png", PNG_MAGIC)])
def test_format_follows_the_suffix(tmp_path: Path, suffix: str, magic: bytes) -> None:
    log = tmp_path / "run.mcap"
    write_log(log, attack=False)
    result = plot_run(log, tmp_path / f"fig{suffix}")
    assert result.path.read_bytes().lstrip()[: len(magic)] == magic
    if suffix == ".svg":
        assert b"<path" in result.path.read_bytes()  # curves as vector paths, not an embedded raster
        assert b"<image" not in result.path.read_bytes()


def test_unknown_suffix_is_refused_before_drawing(tmp_path: Path) -> None:
    log = tmp_path / "run.mcap"
    write_log(log, attack=False)
    with pytest.raises(PlotError, match=r"fig\.jpg: cannot write \.jpg; name the figure \.png or \.svg or \.pdf"):
        plot_run(log, tmp_path / "fig.jpg")
    assert not (tmp_path / "fig.jpg").exists()


def test_bad_band(tmp_path: Path) -> None:
    log = tmp_path / "run.mcap"
    write_log(log, attack=False)
    with pytest.raises(PlotError, match="low < high"):
        plot_run(log, tmp_path / "fig.png", band_hz=(60.1, 59.9))


HEADER = "rating_kva,policy,ok,outcome,nadir_hz,uf2_violation_s,collapsed"


def _outcome(viol: float, collapsed: bool) -> str:
    return "collapse" if collapsed else "gfl_trip" if viol > 0.1 else "uf2_violation" if viol > 0 else "ok"


def test_sweep_one_parameter(tmp_path: Path) -> None:
    csv_path = tmp_path / "sweep.csv"
    lines = [HEADER]
    for r in range(55, 80, 3):
        for pol, edge, slope in (("dac", 70, 0.03), ("nodac", 73, 0.04), ("ideal", 66, 0.02)):
            viol = max(0.0, (edge - r) * slope)
            lines.append(f"{r},{pol},true,{_outcome(viol, r < edge - 8)},{56.5 - viol / 2 + 0.3:.4f},{viol:.3f},"
                         f"{str(r < edge - 8).lower()}")
    csv_path.write_text("\n".join(lines) + "\n")
    result = plot_sweep(csv_path, tmp_path / "sweep.png")
    assert result.path.read_bytes()[:8] == PNG_MAGIC and result.path.stat().st_size > 15_000
    assert result.n_axes == 2
    nadir_legend, violation_legend = result.legends
    assert violation_legend == ("with DAC", "with DAC: GFLs trip", "with DAC: collapsed", "without DAC",
                                "without DAC: GFLs trip", "without DAC: collapsed", "ideal policy (bound)",
                                "ideal policy (bound): GFLs trip", "ideal policy (bound): collapsed")
    assert "UF2 56.5 Hz" in nadir_legend  # the threshold lies within 1 Hz of the data: drawn


def test_sweep_without_time_below_uf2_draws_the_nadir_alone(tmp_path: Path) -> None:
    csv_path = tmp_path / "sweep.csv"
    rows = [f"{r},{pol},true,ok,{58.77 - r * 1e-4 - (0.002 if pol == 'nodac' else 0):.4f},0.0,false"
            for r in range(55, 90, 5) for pol in ("dac", "nodac")]
    csv_path.write_text("\n".join([HEADER, *rows]) + "\n")
    result = plot_sweep(csv_path, tmp_path / "sweep.png")
    assert result.n_axes == 1  # no panel of zeros for the time below UF2
    assert result.legends == (("with DAC", "without DAC"),)


def test_sweep_two_parameters_draws_outcome_maps_and_margins(tmp_path: Path) -> None:
    csv_path = tmp_path / "sweep.csv"
    lines = [HEADER.replace("rating_kva,", "rating_kva,alpha,")]
    for r in (55, 65, 75):
        for a in (10, 50):
            for pol, gain in (("dac", 0.02), ("nodac", 0.0)):
                nadir = 56.0 + (r - 55) * 0.03 + gain
                lines.append(f"{r},{a},{pol},true,{_outcome(0.1 if nadir < 56.5 else 0.0, False)},{nadir:.4f},"
                             f"{0.1 if nadir < 56.5 else 0.0},false")
    csv_path.write_text("\n".join(lines) + "\n")
    svg = plot_sweep(csv_path, tmp_path / "sweep.svg", params=("rating_kva", "alpha"))
    assert svg.path.read_bytes().lstrip().startswith(b"<?xml")  # vector output for .svg
    png = plot_sweep(csv_path, tmp_path / "sweep.png", params=("rating_kva", "alpha"))
    # two outcome maps, one margin map with its colour bar (the ideal policy is absent)
    assert png.n_axes == 4 and png.path.read_bytes()[:8] == PNG_MAGIC


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("rating_kva,policy,nadir_hz,uf2_violation_s\n70,dac,58,0.1\n", r"missing columns \['outcome'\]"),
        (f"{HEADER}\n70,maybe,true,ok,58,0.1,false\n", r"sweep\.csv:2: policy 'maybe' is not one of"),
        (f"{HEADER}\n70,dac,true,fine,58,0.1,false\n", r"sweep\.csv:2: outcome 'fine' is not one of"),
        (f"{HEADER}\n70,dac,true,ok,58,0.1,false\nx,dac,true,ok,58,0,false\n", r":3: 'x' is not a number"),
        (f"{HEADER}\n", "no sweep rows"),
    ],
)
def test_sweep_errors(tmp_path: Path, text: str, match: str) -> None:
    csv_path = tmp_path / "sweep.csv"
    csv_path.write_text(text)
    with pytest.raises(PlotError, match=match):
        plot_sweep(csv_path, tmp_path / "sweep.png")


def test_sweep_without_frequency_metrics_draws_the_channels(tmp_path: Path) -> None:
    """A scenario without meta.analysis (two_area): the sweep's channel metrics, one panel per quantity."""
    csv_path = tmp_path / "sweep.csv"
    head = "ki_agc,policy,ok,outcome,nadir_hz,uf2_violation_s,collapsed"
    metrics = [f"{a}/{q}:{s}" for a in ("area1", "area2") for q in ("f_hz", "p_tie_pu") for s in ("final", "max",
                                                                                                  "min")]
    lines = [",".join([head, *metrics])]
    for ki in (0.1, 0.3, 0.5):
        values = [str(60 - 0.1 / ki if m.endswith((":final", ":min")) and "f_hz" in m else 0.01 * ki) for m in metrics]
        lines.append(",".join([f"{ki},none,true,ok,,,false", *values]))
    csv_path.write_text("\n".join(lines) + "\n")
    result = plot_sweep(csv_path, tmp_path / "sweep.pdf", params=("ki_agc",))
    assert result.path.read_bytes()[:5] == b"%PDF-"
    assert result.panels == ("f_hz (Hz)", "p_tie_pu (pu)")  # frequency first
    assert result.legends[0] == ("area1 final", "area1 min", "area1 max", "area2 final", "area2 min", "area2 max")
    two = tmp_path / "two.csv"  # a grid of two parameters: the CSV is the result, no figure
    two.write_text("\n".join(line.replace(",", ",alpha,", 1) if k == 0 else line.replace(",", ",1,", 1)
                             for k, line in enumerate(lines)) + "\n")
    with pytest.raises(PlotError, match="drawn for one parameter"):
        plot_sweep(two, tmp_path / "two.png", params=("ki_agc", "alpha"))


def test_a_failed_write_leaves_no_figure(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from matplotlib.figure import Figure

    log = tmp_path / "run.mcap"
    write_log(log, attack=False)

    def broken(self: Figure, fname: Any, **kwargs: Any) -> None:
        Path(fname).write_bytes(PNG_MAGIC + b"half")  # as a full disk would leave it
        raise OSError("No space left on device")

    monkeypatch.setattr(Figure, "savefig", broken)
    with pytest.raises(OSError, match="No space left"):
        plot_run(log, tmp_path / "fig.png")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.mcap"]  # no fig.png, no temporary file
