"""The paper's scenarios (Section IV): they validate, the analysis measures what it claims, and shortened runs
over the real processes show the qualitative outcome our model gives (where it disagrees with the paper, a
strict xfail records the paper's claim; see docs/results.md)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from federates.errors import ScenarioError
from federates.recording.mcaplog import iter_messages
from federates.scenario import load_scenario, read_document
from federates.study.experiments import simulate_inprocess
from federates.study.metrics import AnalysisConfig, frequency_metrics
from federates.study.session import run_scenario
from federates.study.sweep import parse_sweep

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "scenarios"
PAPER = ["transients", "black_start", "cyber_attack", "inverter_size_sweep"]


@pytest.mark.parametrize("name", PAPER)
def test_scenario_validates(name: str) -> None:
    sc, _ = load_scenario(SCENARIOS / f"{name}.yaml", [])
    assert sc.name == name
    assert sc.meta["analysis"]["band_hz"][0] < 60.0 < sc.meta["analysis"]["band_hz"][1]
    assert any(f.kind == "dac" for f in sc.federates.values())


def _doc(name: str) -> dict[str, Any]:
    return read_document(SCENARIOS / f"{name}.yaml")


def test_sweep_matches_black_start() -> None:
    """The Fig. 9 file is the black-start case plus meta.sweep: nothing else may drift."""
    bs, sw = _doc("black_start"), _doc("inverter_size_sweep")
    assert sw["federates"] == bs["federates"]
    assert sw["meta"]["analysis"] == bs["meta"]["analysis"]
    assert sw["stop_time"] == bs["stop_time"]
    spec = parse_sweep("{param}={start}:{stop}:{step}".format(**sw["meta"]["sweep"]))
    assert spec.column == "rating_kva"
    load_scenario(SCENARIOS / "inverter_size_sweep.yaml", [f"{spec.path}={spec.values[0]}"])


def test_resource_mix_matches_table_i() -> None:
    """Table I of the paper: 2 DGs / 3 GFMs / 2 GFLs (IV-B, IV-D), 3 DGs / 1 GFM / 3 GFLs (IV-C)."""
    for name, counts in (("transients", (2, 3, 2)), ("cyber_attack", (2, 3, 2)), ("black_start", (3, 1, 3))):
        g = _doc(name)["federates"]["grid"]["params"]
        assert (len(g["diesel"]), len(g["gfm"]), len(g["gfl"])) == counts, name
    g = _doc("transients")["federates"]["grid"]["params"]
    assert sum(d["rating_kva"] for d in g["diesel"].values()) == 2000
    assert sum(d["rating_kva"] for d in g["gfm"].values()) == 1300
    assert sum(d["rating_kva"] for d in g["gfl"].values()) == 220
    assert _doc("black_start")["federates"]["grid"]["params"]["gfm"]["gfm2"]["rating_kva"] == 75


def test_parse_sweep() -> None:
    s = parse_sweep("federates.grid.params.gfm.gfm2.rating_kva=55:85:10")
    assert s.values == (55, 65, 75, 85)
    assert parse_sweep("a.b=0.1:0.3:0.1").values == (0.1, 0.2, 0.3)
    with pytest.raises(ScenarioError, match="start:stop:step"):
        parse_sweep("a.b=1:2")
    with pytest.raises(ScenarioError, match="step > 0"):
        parse_sweep("a.b=1:2:0")


def test_frequency_metrics_on_a_known_trace() -> None:
    """1 ms samples: 0.5 s at 60.2 Hz after the event, 0.2 s below 56.5 Hz: the counts must be exact."""
    t = np.arange(0, 2000) * 1e-3
    f = np.full_like(t, 60.0)
    f[100:600] = 60.2  # 0.1-0.6 s: above the band, but 0.1-0.3 s is before the first event
    f[1000:1200] = 56.0  # 0.2 s below UF2
    f[1500:1550] = 56.4  # a separate 50 ms excursion
    cfg = AnalysisConfig(band_hz=(59.9, 60.1), first_event_s=0.3, uf2_hz=56.5)
    m = frequency_metrics(t, f, f, cfg)
    assert m["freq_min_hz"] == 56.0 and m["freq_max_hz"] == 60.2
    assert m["band_violation_above_s"] == pytest.approx(0.3)
    assert m["band_violation_below_s"] == pytest.approx(0.25)
    assert m["band_violation_s"] == pytest.approx(0.55)
    assert m["uf2_violation_s"] == pytest.approx(0.25)
    assert m["uf2_longest_s"] == pytest.approx(0.2)
    assert m["band_violation_tol_s"] == pytest.approx(0.55)  # every excursion is > 10 mHz beyond
    near = f.copy()
    near[100:600] = 60.105  # within the 10 mHz tolerance of the edge
    assert frequency_metrics(t, near, near, cfg)["band_violation_tol_s"] == pytest.approx(0.25)


def test_analysis_config_rejects_bad_meta() -> None:
    with pytest.raises(ValueError, match="lo < hi"):
        AnalysisConfig.from_meta({"band_hz": [60.1, 59.9]})
    with pytest.raises(ValueError, match="freq_sources"):
        AnalysisConfig.from_meta({"freq_sources": ["pmu"]})


# ------------------------------------------------------------------------- shortened runs over the bus


def _short(tmp: Path, name: str, stop: str, events: list[dict[str, Any]], first_event_s: float) -> Path:
    """The scenario with a compressed timeline (same network, resources and controllers)."""
    doc = _doc(name)
    doc["stop_time"] = stop
    doc["federates"]["grid"]["params"]["events"] = events
    doc["meta"]["analysis"]["first_event_s"] = first_event_s
    if "attacker" in doc["federates"]:
        doc["federates"]["attacker"]["params"].update(start="0.5s", end="2s")
    path = tmp / f"{name}_short.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return path


def _both(path: Path, tmp: Path) -> dict[str, dict[str, Any]]:
    out = {}
    for label, no_dac in (("dac", False), ("nodac", True)):
        res, summary = run_scenario(path, tmp / label, [], no_dac=no_dac, progress=False)
        if not res.ok:  # not an AssertionError: the xfail(raises=AssertionError) tests must not absorb it
            raise RuntimeError(f"the {label} run failed: {summary.get('failure')}")
        on_disk = json.loads((tmp / label / "summary.json").read_text())
        assert on_disk["dac"] is (not no_dac)
        assert Path(on_disk["figure"]).exists()
        for key in ("sim_s", "wall_s", "freq_min_hz", "freq_max_hz", "band_hz", "band_violation_s",
                    "uf2_violation_s", "gfl_trips", "collapsed", "collapse_t_s"):
            assert key in on_disk, key
        # CPU per federate while executing (from each one's "done"): every federate of the run, the recorder
        # included; a process's CPU includes its main thread's, and the grid did real work
        cpu = on_disk["cpu_s"]
        assert set(cpu) == {n for n, f in yaml.safe_load(path.read_text())["federates"].items()
                            if f.get("enabled", True)} | {"recorder"}
        assert all(0.0 <= c["main_thread"] <= c["process"] + 0.01 for c in cpu.values()), cpu
        assert cpu["grid"]["main_thread"] > 0.05, cpu
        out[label] = on_disk
    return out


def _dac_acted(log: Path) -> bool:
    return any(m.data["acted"] for m in iter_messages(log) if m.topic.endswith("/status")
               and m.topic.startswith("dac-"))


@pytest.fixture(scope="module")
def transients_short(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, dict[str, Any]]]:
    tmp = tmp_path_factory.mktemp("transients")
    path = _short(tmp, "transients", "2s", [{"at": "0.3s", "switch": "Sw4", "closed": False}], 0.3)
    return tmp, _both(path, tmp)


@pytest.mark.integration
def test_bus_run_matches_inprocess_physics(transients_short: tuple[Path, dict[str, dict[str, Any]]]) -> None:
    """Without DAC the bus only relays constant set-points: the recorded run must equal the in-process one."""
    tmp, s = transients_short
    ip = simulate_inprocess(yaml.safe_load((tmp / "transients_short.yaml").read_text()), policy="nodac")
    for key in ("freq_min_hz", "freq_max_hz", "freq_final_hz", "band_violation_s"):
        assert s["nodac"][key] == pytest.approx(ip[key], abs=2e-3), key


@pytest.mark.integration
def test_transients_islanding_overfrequency(transients_short: tuple[Path, dict[str, dict[str, Any]]]) -> None:
    """Losing the exported load pushes the frequency above 60.1 Hz without DAC; the DAC acts and lowers it."""
    tmp, s = transients_short
    assert s["nodac"]["freq_max_hz"] > 60.1
    assert s["nodac"]["band_violation_above_s"] > 1.0
    assert not _dac_acted(tmp / "nodac" / "run.mcap")
    assert _dac_acted(tmp / "dac" / "run.mcap")
    assert s["dac"]["freq_final_hz"] < s["nodac"]["freq_final_hz"]


@pytest.mark.integration
def test_transients_dac_holds_band(transients_short: tuple[Path, dict[str, dict[str, Any]]]) -> None:
    _, s = transients_short
    # the q = 3 barrier approaches the edge from outside, so "holds" = within 10 mHz of 60.1 Hz by the end
    assert s["dac"]["freq_final_hz"] < s["dac"]["band_hz"][1] + s["dac"]["band_tol_hz"]


@pytest.fixture(scope="module")
def black_start_short(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, dict[str, Any]]]:
    """Compressed IV-C: islanding 0.3 s, re-dispatch 0.8 s, Region 4 pick-up 1.2 s."""
    tmp = tmp_path_factory.mktemp("black_start")
    events = [{"at": "0.3s", "switch": "Sw4", "closed": False},
              *({"at": "0.8s", "redispatch": d, "f_ref_hz": 60.0} for d in ("dg1", "dg2", "dg3")),
              {"at": "1.2s", "switch": "Sw7", "closed": True}]
    return tmp, _both(_short(tmp, "black_start", "2s", events, 0.3), tmp)


@pytest.mark.integration
def test_black_start_short(black_start_short: tuple[Path, dict[str, dict[str, Any]]]) -> None:
    """With DAC no GFL trips (the paper's claim); the pick-up leaves the safe band and the DAC acts on it."""
    tmp, s = black_start_short
    assert s["dac"]["gfl_trips"] == []
    assert not s["dac"]["collapsed"]
    assert s["nodac"]["freq_min_hz"] < 59.5  # the pick-up drives it out of the safe band
    assert _dac_acted(tmp / "dac" / "run.mcap")
    assert not _dac_acted(tmp / "nodac" / "run.mcap")


@pytest.mark.integration
@pytest.mark.xfail(
    strict=True, raises=AssertionError,
    reason="paper IV-C: the DAC minimally improves the nadir; in our compressed run it does not, with either "
    "form of its bounds (the 75 kVA GFM saturates at Pmax against 2.1 MVA of diesels; the whole run with "
    "bounds: violated does, test_black_start_violated_side_bounds_raise_the_nadir; docs/results.md point 2)")
def test_black_start_dac_raises_the_nadir(black_start_short: tuple[Path, dict[str, dict[str, Any]]]) -> None:
    _, s = black_start_short
    assert s["dac"]["freq_min_hz"] > s["nodac"]["freq_min_hz"]


@pytest.mark.integration
def test_black_start_violated_side_bounds_raise_the_nadir(tmp_path: Path) -> None:
    """The whole IV-C run: with the GFM at a power limit while the band is violated, eq. 12 as printed lets the
    other side's bound bind (it raises the set-point above the band and lowers it below; dac.DacParams), and
    the nadir is the no-DAC one (58.766 Hz, docs/results.md point 2). With ``bounds: violated`` the barrier does
    not bind, the capacity limit (eq. 13) trims the set-point during the pick-up's reactive surge, and the nadir
    rises a little, the paper's "minimal" improvement: 58.780 against 58.766 Hz when measured. The runs are
    deterministic; 5 mHz is well below the measured gain and far above the runs' numerical noise."""
    path = SCENARIOS / "black_start.yaml"
    out = {}
    violated = ["federates.dac-gfm2.params.bounds=violated"]
    for label, sets, no_dac in (("nodac", [], True), ("violated", violated, False)):
        res, summary = run_scenario(path, tmp_path / label, sets, no_dac=no_dac, progress=False)
        assert res.ok, summary.get("failure")
        out[label] = summary
    assert _dac_acted(tmp_path / "violated" / "run.mcap")
    assert out["violated"]["freq_min_hz"] > out["nodac"]["freq_min_hz"] + 0.005, out


@pytest.mark.integration
def test_cyber_attack_short(tmp_path: Path) -> None:
    """Compressed IV-D: islanding 0.3 s, mask 0.5-2 s. The attacker's forged values reach the DAC agents."""
    s = _both(_short(tmp_path, "cyber_attack", "2s", [{"at": "0.3s", "switch": "Sw4", "closed": False}], 0.3),
              tmp_path)
    assert s["nodac"]["freq_max_hz"] > 60.1
    assert _dac_acted(tmp_path / "dac" / "run.mcap")
    assert not _dac_acted(tmp_path / "nodac" / "run.mcap")


@pytest.mark.slow
@pytest.mark.integration
@pytest.mark.xfail(
    strict=True, raises=AssertionError,
    reason="paper IV-C: without DAC the GFLs trip; in our model the pick-up nadir "
    "(~58.8 Hz) stays far above 56.5 Hz (docs/results.md)")
def test_black_start_full_gfl_trips_without_dac(tmp_path: Path) -> None:
    _, s = run_scenario(SCENARIOS / "black_start.yaml", tmp_path, [], no_dac=True, progress=False)
    assert len(s["gfl_trips"]) >= 1


def test_sweep_cli_rejects_bad_input() -> None:
    """`cosim sweep` validates before launching anything: exit 2 with a one-line reason."""
    from typer.testing import CliRunner

    from federates.cli import app

    runner = CliRunner()
    bad = runner.invoke(app, ["sweep", str(SCENARIOS / "black_start.yaml"), "--param", "a.b=1:2"])
    assert bad.exit_code == 2 and "start:stop:step" in bad.output
    none = runner.invoke(app, ["sweep", str(SCENARIOS / "black_start.yaml")])
    assert none.exit_code == 2 and "meta.sweep" in none.output
    jobs = runner.invoke(app, ["sweep", str(SCENARIOS / "inverter_size_sweep.yaml"), "--jobs", "0"])
    assert jobs.exit_code == 2 and "--jobs" in jobs.output


@pytest.mark.integration
def test_one_pass_analysis_equals_the_separate_reads(
    black_start_short: tuple[Path, dict[str, dict[str, Any]]],
) -> None:
    """`analyse` reads the log once for metrics and figure; the metrics equal those read channel by channel."""
    from federates.study.metrics import analyse

    tmp, s = black_start_short
    scenario = load_scenario(tmp / "black_start_short.yaml")[0]
    separate = analyse(tmp / "nodac" / "run.mcap", scenario, figure=False)
    one_pass = {k: v for k, v in s["nodac"].items() if k in separate}
    assert one_pass == separate
    assert separate["freq_min_hz"] < 59.5 and separate["band_violation_s"] > 0  # not vacuous


@pytest.mark.parametrize("jobs", [1, 2])
def test_parallel_sweeps_turn_cpu_pinning_off(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, jobs: int) -> None:
    """`own_core` claims the first CPU: runs launched side by side (``--jobs`` > 1) must not all pin to it."""
    from federates.launch.runner import LaunchResult
    from federates.study import session, sweep

    seen: list[bool] = []

    def fake_run(path: Path, out: Path, sets: list[str], **kw: Any) -> tuple[LaunchResult, dict[str, Any]]:
        seen.append(kw["cpu_pinning"])
        return LaunchResult(True, "r", out), {"uf2_violation_s": 0.0, "collapsed": False, "collapse_t_s": None,
                                               "freq_min_hz": 59.0, "freq_max_hz": 60.1, "band_violation_s": 0.5,
                                               "uf2_longest_s": 0.0, "gfl_trips": [], "wall_s": 1.0}

    monkeypatch.setattr(session, "run_scenario", fake_run)
    spec = sweep.SweepSpec("federates.grid.params.gfm.gfm2.rating_kva", (60.0, 70.0))
    sweep.run_sweep(SCENARIOS / "inverter_size_sweep.yaml", [spec], tmp_path, jobs=jobs, policies=("dac",),
                    mode="bus")
    assert seen == [jobs == 1] * 2


@pytest.mark.integration
def test_diesel_protection_trips_collapse_and_end_the_run(tmp_path: Path, cosim_cmd: list[str]) -> None:
    """The compressed black start with an under-frequency relay on every diesel (59.7 Hz for 0.16 s, far above
    a real setting so that the pick-up reaches it): the diesels trip, the islands lose their voltage sources,
    the grid declares the collapse and stops stepping, and summary.json and the end-of-run line say so."""
    import subprocess

    events = [{"at": "0.3s", "switch": "Sw4", "closed": False}, {"at": "0.6s", "switch": "Sw7", "closed": True}]
    path = _short(tmp_path, "black_start", "3s", events, 0.3)
    doc = yaml.safe_load(path.read_text())
    grid = doc["federates"]["grid"]["params"]
    for d in grid["diesel"].values():
        d["protection"] = {"uf": [[59.7, 0.16]]}
    grid["stop_on_collapse"] = True
    path.write_text(yaml.safe_dump(doc))
    proc = subprocess.run([*cosim_cmd, "run", str(path), "--out", str(tmp_path / "out"), "-q"],
                          capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["collapsed"] and s["collapse_cause"] in ("all_sources_tripped", "voltage_out_of_range",
                                                       "frequency_out_of_range"), s
    tripped = [t for t in s["dg_trips"] if t["kind"] == "diesel"]
    assert tripped and all(t["reason"].startswith("UF1") for t in tripped), s["dg_trips"]
    assert all(t["t_s"] <= s["collapse_t_s"] for t in tripped)
    assert "COLLAPSED at" in proc.stdout and s["collapse_cause"] in proc.stdout
    # nothing of the grid after the collapse but the stop: its last measurement is no later than the collapse
    last = max(m.log_time_ns for m in iter_messages(tmp_path / "out" / "run.mcap", ["grid/diesel/dg1"]))
    assert last <= s["collapse_t_s"] * 1e9 + 1e6


def test_stress_variant_differs_in_the_valve_rate_only() -> None:
    """black_start_stress.yaml is the baseline with one calibrated value (its header gives the reason)."""
    bs, st = _doc("black_start"), _doc("black_start_stress")
    for d in st["federates"]["grid"]["params"]["diesel"].values():
        assert d["params"].pop("ropen") == 0.141
    for d in bs["federates"]["grid"]["params"]["diesel"].values():
        assert d["params"].pop("ropen") == 50.0
    assert st["federates"] == bs["federates"]
    assert {k: v for k, v in st.items() if k not in ("name", "description")} == \
        {k: v for k, v in bs.items() if k not in ("name", "description")}


def test_degov1_variant_differs_in_the_governor_only() -> None:
    """black_start_degov1.yaml is the baseline with every diesel on DEGOV1, each of its values GridLAB-D's
    default (grid's own ``Degov1Params`` defaults, checked against GridLAB-D traces in tests/reference)."""
    from grid.devices.governor import Degov1Params

    bs, dg = _doc("black_start"), _doc("black_start_degov1")
    for d in dg["federates"]["grid"]["params"]["diesel"].values():
        assert d["params"].pop("governor_type") == "degov1"
        assert d["params"].pop("degov1") == Degov1Params().model_dump()
        assert d["params"] == {}
    for d in bs["federates"]["grid"]["params"]["diesel"].values():
        d["params"] = {}  # (the GGOV1 gains, which DEGOV1 does not use)
    assert dg["federates"] == bs["federates"]
    assert {k: v for k, v in dg.items() if k not in ("name", "description")} == \
        {k: v for k, v in bs.items() if k not in ("name", "description")}


def test_degov1_black_start_loses_synchronism_after_the_pick_up() -> None:
    """The black start at GridLAB-D's DEGOV1 defaults (black_start_degov1.yaml; bench/grid_step.py --governor
    degov1): the slow governor lets the islanding trip the GFLs on over-frequency and the diesels sag after the
    Region 4 pick-up while the current-limited GFM holds its droop frequency, so the two slip a pole within a
    second of the pick-up, and the run collapses with that cause (docs/physics.md §9), GFM and diesel named."""
    res = simulate_inprocess(_doc("black_start_degov1"), policy="nodac")
    assert {t["name"] for t in res["gfl_trips"]} == {"gfl1", "gfl2", "gfl3"}
    assert all(t["reason"].startswith("OF2") and 2.0 < t["t_s"] < 3.0 for t in res["gfl_trips"]), res["gfl_trips"]
    assert res["collapsed"] and res["collapse_cause"] == "loss_of_synchronism", res
    assert 12.0 < res["collapse_t_s"] < 13.0
    assert "gfm2" in res["collapse_reason"] and "dg" in res["collapse_reason"]
