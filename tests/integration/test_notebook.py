"""The Python API as a notebook uses it: the README's example, executed, and what a run leaves for Foxglove."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from foxglove_layout import layout_problems, log_channels

import federates

pytestmark = pytest.mark.integration
ROOT = Path(__file__).resolve().parents[2]


def test_the_readme_notebook_example_runs(tmp_path: Path) -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    blocks = [b for b in re.findall(r"```python\n(.*?)```", readme, flags=re.S) if "federates.run(" in b]
    assert len(blocks) == 1, "README: one python example runs a scenario"
    (tmp_path / "scenarios").mkdir()
    shutil.copy(ROOT / "scenarios" / "two_area.yaml", tmp_path / "scenarios")
    res = subprocess.run([sys.executable, "-c", blocks[0]], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    nadir, unit = res.stdout.splitlines()[0].split()
    assert unit == "Hz" and 59.0 < float(nadir) < 60.0  # a 0.2 pu load step in area 1 pulls it below 60 Hz
    out = tmp_path / "runs" / "two_area_nb"
    assert {"run.mcap", "summary.json", "foxglove_layout.json"} <= {p.name for p in out.iterdir()}


def test_a_run_from_code_gives_frames_a_layout_and_the_time_note(tmp_path: Path) -> None:
    doc = federates.load_scenario(ROOT / "scenarios" / "two_area.yaml", set=["stop_time=1s"])
    result = federates.run(doc, out=tmp_path / "run")
    assert result.ok and result.summary["sim_s"] == 1.0
    log = result.log
    f = log.frame("area2/f_hz")
    assert f["t_ns"].tolist() == [k * 10_000_000 for k in range(101)]  # one row per step, t = 0 once
    assert log.metadata["time"]["log_time"].startswith("simulated time, integer ns since t = 0")
    layout = json.loads((tmp_path / "run" / "foxglove_layout.json").read_text())
    plot = layout["configById"]["Plot!frequency"]
    assert '"area2/f_hz".value' in [s["value"] for s in plot["paths"]]
    assert layout_problems(layout, log_channels(tmp_path / "run" / "run.mcap")) == []
    assert result.summary["foxglove_layout"] == str(tmp_path / "run" / "foxglove_layout.json")


def test_a_bad_document_is_a_scenario_error_listing_the_problem(tmp_path: Path) -> None:
    doc = federates.load_scenario(ROOT / "scenarios" / "two_area.yaml")
    doc["stop_time"] = "-1s"
    with pytest.raises(federates.ScenarioError, match="stop_time"):
        federates.run(doc, out=tmp_path / "bad")
    with pytest.raises(federates.ScenarioError, match="does not exist"):
        federates.load_scenario(tmp_path / "missing.yaml")
