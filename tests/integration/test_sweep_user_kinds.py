"""`cosim sweep` over a scenario with a user's ``module:Class`` kind (issue 29, item 1).

Over the bus (``--mode auto`` picks it: only the grid and DAC agents can be stepped in-process) every point runs
the user's federate with that point's parameters, imported from the scenario's folder although the sweep runs
elsewhere and reads its points from the output folder. ``--mode inprocess`` is refused with one line, exit 2.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from federates.recording.mcaplog import iter_messages

pytestmark = pytest.mark.integration

BATTERY = (Path(__file__).resolve().parent / "test_user_kinds.py").read_text(encoding="utf-8")
BATTERY_SRC = BATTERY.split("BATTERY = '''", 1)[1].split("'''", 1)[0]
SCENARIO = """name: battery_sweep
stop_time: 1.5s
federates:
  area1: {kind: toy.area, period: 10ms, params: {neighbour: area2, load_step_pu: 0.1, load_step_at: 0.5s}}
  area2: {kind: toy.area, period: 10ms, params: {neighbour: area1}}
  battery: {kind: "battery:Battery", period: 10ms, params: {droop_kw_per_hz: 250.0}}
"""


def _folder(tmp_path: Path) -> Path:
    folder = tmp_path / "mymodels"
    folder.mkdir()
    (folder / "battery.py").write_text(BATTERY_SRC)
    (folder / "battery_sweep.yaml").write_text(SCENARIO)
    (tmp_path / "elsewhere").mkdir()
    return folder / "battery_sweep.yaml"


def test_a_sweep_over_a_user_kinds_parameter_runs_each_point_with_it(tmp_path: Path, cosim_cmd: list[str]) -> None:
    path = _folder(tmp_path)
    out = tmp_path / "sweep"
    proc = subprocess.run([*cosim_cmd, "sweep", str(path), "--param", "federates.battery.params.droop_kw_per_hz="
                           "100:200:100", "-o", str(out), "-q"], capture_output=True, text=True,
                          timeout=300, cwd=tmp_path / "elsewhere")
    assert proc.returncode == 0, proc.stderr
    assert "2 points (bus)" in proc.stdout
    p = {}
    for droop in (100, 200):
        log = out / f"droop_kw_per_hz={droop}-none" / "run.mcap"  # (no DAC agents: the one policy 'none')
        p[droop] = [m.data["value"] for m in iter_messages(log, ["battery/p_kw"])]
        f = [m.data["value"] for m in iter_messages(log, ["area1/f_hz"])]
        assert len(p[droop]) == len(f) + 1 > 100  # (its initial value, then one a step)
    # the battery answers the same frequency (it does not feed back) with its point's droop: twice the power
    assert max(p[100]) > 1.0
    assert p[200] == pytest.approx([2 * v for v in p[100]], rel=1e-12, abs=1e-9)


def test_an_in_process_sweep_of_a_user_kind_is_one_line_and_exit_2(tmp_path: Path, cosim_cmd: list[str]) -> None:
    path = _folder(tmp_path)
    proc = subprocess.run([*cosim_cmd, "sweep", str(path), "--param", "federates.battery.params.droop_kw_per_hz="
                           "100:200:100", "--mode", "inprocess", "-o", str(tmp_path / "sw"), "-q"],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path / "elsewhere")
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "cannot run in-process" in lines[0] and "--mode bus" in lines[0], proc.stderr
    assert not (tmp_path / "sw").exists()
