"""Grid params are range-checked before anything is built: every problem at once, one line each, with its path."""

from __future__ import annotations

import copy
import subprocess
from pathlib import Path
from typing import Any

import pytest

from federates.errors import ScenarioError
from federates.scenario import parse_scenario, read_document
from grid.checks import grid_problems

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
BLACK_START = SCENARIOS / "black_start.yaml"


def _grid_params(path: Path) -> dict[str, Any]:
    doc = read_document(path)
    return next(f["params"] for f in doc["federates"].values() if f.get("kind") == "grid")


@pytest.mark.parametrize("name", ["black_start", "black_start_stress", "cyber_attack", "transients",
                                  "inverter_size_sweep"])
def test_the_shipped_grids_are_physical(name: str) -> None:
    assert grid_problems(_grid_params(SCENARIOS / f"{name}.yaml")) == []


def _bad_doc() -> dict[str, Any]:
    doc = copy.deepcopy(read_document(BLACK_START))
    g = doc["federates"]["grid"]["params"]
    g["gfm"]["gfm2"]["rating_kva"] = 1e300  # a rating beyond any feeder source
    g["gfm"]["gfm2"]["v_set_pu"] = 100.0  # a set-point in % instead of pu
    g["gfm"]["gfm2"]["params"] = {"pmax": 1.0, "rfilter": -0.01, "tp": 0.0}  # negative impedance, zero lag
    g["diesel"]["dg2"]["params"] = {**g["diesel"]["dg2"]["params"], "h": 0.0, "tdop": 4450.75}  # ms as s
    g["diesel"]["dg3"]["protection"] = {"uf": [[57.0, -1.0], [20.0, 1.0]], "ov": [[1.2, 0.16]]}
    g["gfl"]["gfl1"]["p_ref_pu"] = 95.0  # percent given as pu
    g["f_limits_hz"] = [61.0, 75.0]  # the band does not hold the nominal frequency
    g["events"][1]["f_ref_hz"] = 600.0
    return doc


BAD_PATHS = (
    "gfm.gfm2.rating_kva", "gfm.gfm2.v_set_pu", "gfm.gfm2.params.rfilter", "gfm.gfm2.params.tp",
    "diesel.dg2.params.h", "diesel.dg2.params.tdop", "diesel.dg3.protection.uf[0] delay",
    "diesel.dg3.protection.uf[1] pickup", "gfl.gfl1.p_ref_pu", "f_limits_hz", "events.1.f_ref_hz",
)


def test_non_physical_grid_params_are_all_reported_in_one_pass() -> None:
    """Each bad value once, with its path, its range and the fix; nothing is built (the build would stop at
    the first device's pydantic report)."""
    with pytest.raises(ScenarioError) as info:
        parse_scenario(_bad_doc())
    problems = [p for p in info.value.problems if p.startswith("federates.grid:")]
    for where in BAD_PATHS:
        hits = [p for p in problems if p.startswith(f"federates.grid: params.{where}:")]
        assert len(hits) == 1, (where, problems)
    assert len(problems) == len(BAD_PATHS), problems
    assert all("\n" not in p for p in problems)
    assert all("correct" in p or "e.g." in p for p in problems)


def test_cosim_validate_exits_2_with_one_line_per_grid_problem(tmp_path: Path, cosim_cmd: list[str]) -> None:
    import yaml

    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(_bad_doc()))
    res = subprocess.run([*cosim_cmd, "validate", str(path)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    grid_lines = [ln for ln in lines if ln.startswith("  - federates.grid: params.")]
    assert len(grid_lines) == len(BAD_PATHS), res.stderr
    assert "Traceback" not in res.stderr and "pydantic" not in res.stderr
