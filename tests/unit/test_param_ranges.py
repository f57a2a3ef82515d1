"""Every built-in kind's params are bounded before a run: NaN, infinity, 1e308 and non-physical values are each
reported by ``cosim validate`` and ``cosim run`` with exit 2, one line per problem, all in one pass.

Each case sets one bad value per parameter in a shipped scenario and expects exactly one problem line naming
that parameter (no other line, no traceback, nothing built or started).
"""

from __future__ import annotations

import copy
import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml

from federates.errors import ScenarioError
from federates.scenario import parse_scenario, read_document

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
NAN, INF, HUGE = float("nan"), float("inf"), 1e308


def _cyber_attack() -> tuple[dict[str, Any], list[str]]:
    """grid, secondary, attacker and dac: each bad value and the path its problem line starts with."""
    doc = copy.deepcopy(read_document(SCENARIOS / "cyber_attack.yaml"))
    f = doc["federates"]
    g = f["grid"]["params"]
    g["gfm"]["gfm2"]["rating_kva"] = HUGE
    g["diesel"]["dg2"]["params"] = {**g["diesel"]["dg2"]["params"], "tc": HUGE, "ropen": HUGE, "rclose": -HUGE}
    g["gfm"]["gfm3"]["params"] = {"qmax": HUGE, "w_lim": HUGE}
    sec = f["secondary"]["params"]
    sec["agents"][1]["rating_kva"] = HUGE
    sec["agents"][2]["p_max"] = HUGE
    sec["leaders"] = {"gfm1": HUGE}
    sec["c_f"] = INF
    f["attacker"]["params"].update(mode="bias", bias_pu=NAN)
    f["dac-gfm1"]["params"] = {**f["dac-gfm1"]["params"], "p_star0": HUGE, "f_max": HUGE, "alpha": NAN}
    f["dac-gfm2"]["params"] = {**f["dac-gfm2"]["params"], "p_star0": -HUGE, "f_min": -HUGE}
    return doc, [
        "federates.grid: params.gfm.gfm2.rating_kva:",
        "federates.grid: params.diesel.dg2.params.tc:",
        "federates.grid: params.diesel.dg2.params.ropen:",
        "federates.grid: params.diesel.dg2.params.rclose:",
        "federates.grid: params.gfm.gfm3.params.qmax:",
        "federates.grid: params.gfm.gfm3.params.w_lim:",
        "federates.secondary.params.agents.1.rating_kva:",
        "federates.secondary.params.agents.2.p_max:",
        "federates.secondary.params.leaders.gfm1:",
        "federates.secondary.params.c_f:",
        "federates.attacker.params.bias_pu:",
        "federates.dac-gfm1.params.p_star0:",
        "federates.dac-gfm1.params.f_max:",
        "federates.dac-gfm1.params.alpha:",
        "federates.dac-gfm2.params.p_star0:",
        "federates.dac-gfm2.params.f_min:",
    ]


def _dac_demo() -> tuple[dict[str, Any], list[str]]:
    """toy.plant (named grid in the demo)."""
    doc = copy.deepcopy(read_document(SCENARIOS / "dac_demo.yaml"))
    p = doc["federates"]["grid"]["params"]
    p["gfms"][0]["rating_kva"] = HUGE
    p["gfms"][1]["mp_hz_per_pu"] = HUGE
    p["gfms"][2]["pset0_pu"] = -HUGE
    p["f0_hz"] = HUGE
    p["tp_s"] = INF
    return doc, [
        "federates.grid.params.gfms.0.rating_kva:",
        "federates.grid.params.gfms.1.mp_hz_per_pu:",
        "federates.grid.params.gfms.2.pset0_pu:",
        "federates.grid.params.f0_hz:",
        "federates.grid.params.tp_s:",
    ]


def _two_area() -> tuple[dict[str, Any], list[str]]:
    """toy.area (the issue's load_step_pu and ki_agc)."""
    doc = copy.deepcopy(read_document(SCENARIOS / "two_area.yaml"))
    doc["federates"]["area1"]["params"].update(load_step_pu=NAN, ki_agc=INF)
    doc["federates"]["area2"]["params"].update(ki_agc=HUGE, h_s=0.0)
    return doc, [
        "federates.area1.params.load_step_pu:",
        "federates.area1.params.ki_agc:",
        "federates.area2.params.ki_agc:",
        "federates.area2.params.h_s:",
    ]


CASES = {"cyber_attack": _cyber_attack, "dac_demo": _dac_demo, "two_area": _two_area}


def _matching(problems: list[str], expected: list[str]) -> None:
    for where in expected:
        hits = [p for p in problems if p.startswith(where)]
        assert len(hits) == 1, (where, problems)
    assert len(problems) == len(expected), problems
    assert all("\n" not in p and "pydantic" not in p for p in problems), problems


@pytest.mark.parametrize("case", sorted(CASES))
def test_every_bad_param_of_every_kind_is_one_problem_in_one_pass(case: str) -> None:
    doc, expected = CASES[case]()
    with pytest.raises(ScenarioError) as info:
        parse_scenario(doc)
    _matching(info.value.problems, expected)


@pytest.mark.parametrize("case", sorted(CASES))
def test_the_shipped_values_pass(case: str) -> None:
    """The checks are not so tight that the shipped scenario itself fails (the cases above differ from it only
    in the values they set)."""
    name = {"cyber_attack": "cyber_attack", "dac_demo": "dac_demo", "two_area": "two_area"}[case]
    parse_scenario(read_document(SCENARIOS / f"{name}.yaml"))


@pytest.mark.parametrize("command", ["validate", "run"])
def test_cosim_validate_and_run_exit_2_with_one_line_per_problem(
    tmp_path: Path, cosim_cmd: list[str], command: str
) -> None:
    doc, expected = _cyber_attack()
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(doc))  # (YAML writes .nan, .inf and 1e+308, read back as floats)
    out = tmp_path / "out"
    args = [*cosim_cmd, command, str(path), *(["--out", str(out), "-q"] if command == "run" else [])]
    res = subprocess.run(args, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr, res.stderr
    lines = [ln.removeprefix("  - ") for ln in res.stderr.strip().splitlines() if ln.startswith("  - ")]
    _matching(lines, expected)
    if command == "run":
        assert not out.exists(), "a refused run created its output folder"
