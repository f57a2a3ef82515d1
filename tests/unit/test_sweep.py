"""``cosim sweep``'s engine (`federates.study.sweep`): the grid of points, the policies, the CSV it writes,
in-process where the scenario allows, deterministic, every bad input refused before anything runs."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml
from scenario_helpers import RATING, short_black_start

from federates.errors import ScenarioError
from federates.study import sweep as sw
from federates.study.experiments import apply_policy, inprocess_problem

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"






def test_outcome_categories() -> None:
    assert sw.outcome_of({"collapsed": True, "gfl_trips": 3}) == "collapse"
    assert sw.outcome_of({"collapsed": False, "gfl_trips": 1, "uf2_violation_s": 0.2}) == "gfl_trip"
    assert sw.outcome_of({"collapsed": False, "gfl_trips": 0, "uf2_violation_s": 0.001}) == "uf2_violation"
    assert sw.outcome_of({"collapsed": False, "gfl_trips": 0, "uf2_violation_s": 0.0}) == "ok"


def test_bus_only_scenarios_say_why_and_refuse_inprocess(tmp_path: Path) -> None:
    doc = yaml.safe_load((SCENARIOS / "cyber_attack.yaml").read_text(encoding="utf-8"))
    assert "not DAC agents" in (inprocess_problem(doc) or "")
    with pytest.raises(ScenarioError, match=r"cannot run in-process.*use --mode bus"):
        sw.run_sweep(SCENARIOS / "cyber_attack.yaml", [sw.parse_sweep("federates.dac-gfm1.params.alpha=10:20:10")],
                     tmp_path, mode="inprocess")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"policies": ("dac", "best")}, r"--policy \['best'\]"),
        ({"jobs": 0}, "--jobs must be >= 1"),
        ({"specs": []}, "at least one --param"),
        ({"specs": [sw.SweepSpec(RATING, (60.0,)), sw.SweepSpec(RATING, (70.0,))]}, "given twice"),
        ({"specs": [sw.SweepSpec("federates.grid.params.gfm.gfm9.rating_kva", (60.0,))]}, "gfm9"),
        ({"specs": [sw.SweepSpec(RATING, (-5.0,))]}, "rating_kva"),
    ],
)
def test_bad_input_is_refused_before_anything_runs(tmp_path: Path, kwargs: dict[str, Any], match: str) -> None:
    path = short_black_start(tmp_path)
    args: dict[str, Any] = {"specs": [sw.parse_sweep(f"{RATING}=60:70:10")], **kwargs}
    with pytest.raises(ScenarioError, match=match):
        sw.run_sweep(path, args.pop("specs"), tmp_path / "out", **args)
    assert not (tmp_path / "out").exists()


def test_policy_needs_dac_agents() -> None:
    doc = yaml.safe_load((SCENARIOS / "two_area.yaml").read_text(encoding="utf-8"))
    with pytest.raises(ScenarioError, match="no federate of kind 'dac'"):
        apply_policy(doc, "nodac")


@pytest.mark.parametrize("text", ["a.b=1:2", "a.b=1:2:0", "a.b=x:2:1", "a.b=0:inf:1", "=1:2:1"])
def test_parse_sweep_errors(text: str) -> None:
    with pytest.raises(ScenarioError, match="--param"):
        sw.parse_sweep(text)


def test_channel_metrics_of_a_toy_log(tmp_path: Path) -> None:
    from federates.engine.messages import Scalar, Setpoint
    from federates.recording.mcaplog import McapLog
    from federates.study.metrics import channel_metrics

    log = tmp_path / "run.mcap"
    with McapLog(log) as w:
        w.register_model("area1/f_hz", Scalar)
        w.register_model("area1/@time", Scalar)
        w.register_model("ctl/pset", Setpoint)
        for k, f in enumerate((60.0, 59.8, 59.9)):
            w.write("area1/f_hz", k, k, Scalar(value=f))
            w.write("area1/@time", k, k, Scalar(value=k))
        w.write("ctl/pset", 0, 0, Setpoint(p_pu=0.5))
    m = channel_metrics(log)
    assert m["area1/f_hz:min"] == 59.8 and m["area1/f_hz:max"] == 60.0 and m["area1/f_hz:final"] == 59.9
    assert not any("@time" in k for k in m)
    assert {k.rsplit(":", 1)[0] for k in m} >= {"area1/f_hz"}
