"""``kind: fmu``: the scenario's mapping of an FMU's variables is checked against its modelDescription before
anything runs (exit 2, every problem with its fix), and `cosim fmu-info` lists the variables."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from federates.errors import ScenarioError
from federates.scenario import parse_scenario
from federates.scenario.kinds import add_search_path
from tests.fmu_helpers import AREA_INIT, AREA_STEP, AREA_VARS, LAG_STEP, LAG_VARS, build_fmu


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("fmus")
    build_fmu(folder, "area", AREA_VARS, AREA_STEP, init_c=AREA_INIT, version=2)
    build_fmu(folder, "lag", LAG_VARS, LAG_STEP, version=3)
    build_fmu(folder, "me_only", LAG_VARS, LAG_STEP, version=2, cosim=False)
    return folder


def _doc(**area1: Any) -> dict[str, Any]:
    params = {"fmu": "area.fmu", "publish": {"f_hz": {"variable": "f_hz", "unit": "Hz"}, "delta_rad": "delta"},
              "subscribe": {"delta_other": "area2/delta_rad"}, "parameters": {"load_step_pu": 0.1}, **area1}
    return {"name": "fmu_check", "stop_time": "1s", "federates": {
        "area1": {"kind": "fmu", "period": "10ms", "params": params},
        "area2": {"kind": "toy.area", "period": "10ms", "params": {"neighbour": "area1"}}}}


def _problems(models: Path, doc: dict[str, Any]) -> list[str]:
    add_search_path(models)  # (as reading a scenario file from that folder does)
    with pytest.raises(ScenarioError) as err:
        parse_scenario(doc)
    return err.value.problems


def test_a_correct_mapping_validates(models: Path) -> None:
    add_search_path(models)
    assert parse_scenario(_doc()).federates["area1"].kind == "fmu"


def test_an_unknown_variable_lists_the_ones_the_fmu_has(models: Path) -> None:
    [p] = _problems(models, _doc(publish={"f": "freq"}))
    assert "area.fmu has no variable 'freq'; its outputs: f_hz, delta, p_tie" in p
    [p] = _problems(models, _doc(subscribe={"delta_neighbour": "area2/delta_rad"}))
    assert "has no variable 'delta_neighbour'; its inputs: delta_other" in p


def test_a_causality_mismatch_is_named(models: Path) -> None:
    problems = _problems(models, _doc(publish={"x": "delta_other"}, subscribe={"f_hz": "area2/f_hz"},
                                      parameters={"delta": 1.0}))
    assert any("'delta_other' is an input of area.fmu, not an output" in p for p in problems)
    assert any("'f_hz' is an output of area.fmu, not an input" in p for p in problems)
    assert any("'delta' is an output of area.fmu, not a parameter" in p for p in problems)
    assert len(problems) == 3  # (every problem at once)


def test_a_unit_mismatch_is_refused(models: Path) -> None:
    [p] = _problems(models, _doc(publish={"f_hz": {"variable": "f_hz", "unit": "mHz"}}))
    assert "unit 'mHz', but 'f_hz' is in 'Hz'" in p
    [p] = _problems(models, _doc(subscribe={"delta_other": {"key": "area2/delta_rad", "unit": "deg"}}))
    assert "unit 'deg', but 'delta_other' is in 'rad'" in p


def test_a_subscription_to_another_fmu_must_carry_the_unit_of_the_input(models: Path) -> None:
    doc = _doc()
    doc["federates"]["lag"] = {"kind": "fmu", "period": "10ms",
                               "params": {"fmu": "lag.fmu", "subscribe": {"u": "area1/f_hz"}, "publish": {"y": "y"}}}
    [p] = _problems(models, doc)
    assert p.startswith("federates.lag: params.subscribe.u: area1/f_hz is in 'Hz' but 'u' is in 'kW'")


def test_an_fmu_without_co_simulation_is_refused(models: Path) -> None:
    [p] = _problems(models, _doc(fmu="me_only.fmu", publish={}, subscribe={}, parameters={}))
    assert "me_only.fmu has no co-simulation interface (it is model exchange only)" in p


def test_a_missing_fmu_says_where_it_looked(models: Path) -> None:
    [p] = _problems(models, _doc(fmu="nope.fmu"))
    assert "FMU nope.fmu not found beside the scenario" in p and str(models) in p


def test_validate_exits_2_with_the_problem(models: Path, tmp_path: Path) -> None:
    scenario = models / "bad_unit.yaml"
    scenario.write_text(yaml.safe_dump(_doc(publish={"f_hz": {"variable": "f_hz", "unit": "mHz"}})))
    proc = subprocess.run([sys.executable, "-m", "federates.cli", "validate", str(scenario)], capture_output=True,
                          text=True, timeout=60, cwd=tmp_path)
    assert proc.returncode == 2
    assert "federates.area1: params.publish.f_hz: unit 'mHz', but 'f_hz' is in 'Hz'; write unit: Hz" in proc.stderr


def test_fmu_info_lists_causality_type_and_unit(models: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "federates.cli", "fmu-info", str(models / "lag.fmu")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0] == "lag: FMI 3.0, co-simulation"
    rows = {line.split()[0]: line.split()[1:5] for line in lines[2:]}
    assert rows["u"] == ["input", "continuous", "Float64", "kW"]
    assert rows["y"] == ["output", "continuous", "Float64", "kW"]
    assert rows["gain"] == ["parameter", "fixed", "Float64", "1"]
    bad = subprocess.run([sys.executable, "-m", "federates.cli", "fmu-info", str(models / "absent.fmu")],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "does not exist" in bad.stderr
