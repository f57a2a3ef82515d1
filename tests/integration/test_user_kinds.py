"""A user's own federate, written outside the repository, runs in `cosim run` as ``kind: module:Class``
(imported from the scenario's folder in every process of the run); a kind that cannot be had is one clear
error line and exit 2, before anything starts."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from federates.recording.mcaplog import iter_messages

BATTERY = '''
from pydantic import BaseModel

from federates import App, Federate, Grant, Scalar


class Params(BaseModel):
    droop_kw_per_hz: float = 100.0


class Battery(App):
    """Answers the area frequency with power: p = -droop * (f - 60)."""

    Params = Params

    def setup(self, fed: Federate) -> None:
        self.f = fed.subscribe("area1/f_hz", Scalar, default=Scalar(value=60.0))
        self.out = fed.publish("p_kw", Scalar, description="battery output, kW")

    def initialize(self, fed: Federate) -> None:
        self.out.publish(Scalar(value=0.0))

    def step(self, fed: Federate, grant: Grant) -> None:
        self.out.publish(Scalar(value=-self.params.droop_kw_per_hz * (self.f.get().value - 60.0)))
'''

SCENARIO = '''name: battery_demo
stop_time: 3s
federates:
  area1: {kind: toy.area, period: 10ms, params: {neighbour: area2, load_step_pu: 0.1, load_step_at: 1s}}
  area2: {kind: toy.area, period: 10ms, params: {neighbour: area1}}
  battery: {kind: KIND, period: 10ms, params: {droop_kw_per_hz: 250.0}}
'''


def _write(folder: Path, kind: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "battery.py").write_text(BATTERY)
    path = folder / "battery_demo.yaml"
    path.write_text(SCENARIO.replace("KIND", kind))
    return path


@pytest.mark.integration
def test_a_module_class_kind_beside_the_scenario_runs(tmp_path: Path, cosim_cmd: list[str]) -> None:
    path = _write(tmp_path / "mymodels", "battery:Battery")
    out = tmp_path / "out"
    proc = subprocess.run([*cosim_cmd, "run", str(path), "--out", str(out), "-q"], capture_output=True, text=True,
                          timeout=180, cwd=tmp_path)  # (not the repository: the module is found beside the YAML)
    assert proc.returncode == 0, proc.stderr
    assert json.loads((out / "summary.json").read_text())["ok"]
    p = [m.data["value"] for m in iter_messages(out / "run.mcap", ["battery/p_kw"])]
    f = [m.data["value"] for m in iter_messages(out / "run.mcap", ["area1/f_hz"])]
    assert len(p) > 250 and max(p) > 1.0  # the load step at 1 s lowers f: the battery answers
    assert min(f) < 59.99


@pytest.mark.integration
@pytest.mark.parametrize(
    ("kind", "says"),
    [
        ("battery:Nope", "module 'battery'"),
        ("nomodule:Battery", "cannot import module 'nomodule' (ModuleNotFoundError"),
        ("batery", "unknown kind 'batery'"),
        ("battery:Params", "is not a federates.App subclass"),
    ],
)
def test_a_kind_that_cannot_be_had_is_one_line_and_exit_2(tmp_path: Path, cosim_cmd: list[str], kind: str,
                                                         says: str) -> None:
    path = _write(tmp_path / "mymodels", kind)
    for verb in (["validate", str(path)], ["run", str(path), "--out", str(tmp_path / "out")]):
        proc = subprocess.run([*cosim_cmd, *verb], capture_output=True, text=True, timeout=120, cwd=tmp_path)
        assert proc.returncode == 2, (verb, proc.stderr)
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("error:") and says in lines[0], proc.stderr
    assert not (tmp_path / "out").exists()


def test_the_installed_script_describes_a_kind_in_the_current_folder(tmp_path: Path) -> None:
    """`cosim kinds battery:Battery` beside battery.py, with the installed console script (whose sys.path, unlike
    ``python -m``'s, does not hold the current folder): the kind's parameters and I/O, exit 0."""
    import shutil
    import sys

    script = Path(sys.executable).parent / "cosim"
    if not script.is_file():
        found = shutil.which("cosim")
        if found is None:
            pytest.skip("no installed cosim script beside this interpreter or on PATH")
        script = Path(found)
    (tmp_path / "battery.py").write_text(BATTERY)
    proc = subprocess.run([str(script), "kinds", "battery:Battery"], capture_output=True, text=True, timeout=120,
                          cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "droop_kw_per_hz" in proc.stdout and "p_kw" in proc.stdout, proc.stdout


TALKER = '''
import sys

from federates import App, Federate, Grant, NoParams


class Talker(App):
    """Says one line on stdout and one on stderr at t = 0 and at the end."""

    Params = NoParams

    def setup(self, fed: Federate) -> None:
        pass

    def step(self, fed: Federate, grant: Grant) -> None:
        if grant.time == 0:
            print("talker: stdout at t = 0")
            print("talker: stderr at t = 0", file=sys.stderr)

    def finish(self, fed: Federate, ok: bool) -> None:
        print("talker: stdout at the end")
'''


@pytest.mark.integration
def test_each_federate_has_a_log_of_its_stdout_and_stderr(tmp_path: Path, cosim_cmd: list[str]) -> None:
    """``<out>/logs/<name>.log`` holds what a federate printed, stdout and stderr; the next run's folder holds
    only its own federates' logs."""
    (tmp_path / "talker.py").write_text(TALKER)
    doc = {"name": "talk", "stop_time": "50ms", "federates": {
        "area1": {"kind": "toy.area", "period": "10ms", "params": {"neighbour": "area2"}},
        "area2": {"kind": "toy.area", "period": "10ms", "params": {"neighbour": "area1"}},
        "talker": {"kind": "talker:Talker", "period": "10ms"}}}
    path = tmp_path / "talk.yaml"
    path.write_text(json.dumps(doc))
    out = tmp_path / "out"
    proc = subprocess.run([*cosim_cmd, "run", str(path), "--out", str(out), "-q"], capture_output=True, text=True,
                          timeout=180, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    logs = out / "logs"
    assert sorted(p.name for p in logs.iterdir()) == ["area1.log", "area2.log", "recorder.log", "talker.log"]
    said = (logs / "talker.log").read_text()
    for line in ("talker: stdout at t = 0", "talker: stderr at t = 0", "talker: stdout at the end"):
        assert line in said, said
    raiser = TALKER.replace('print("talker: stderr at t = 0", file=sys.stderr)',
                            'print("talker: stderr at t = 0", file=sys.stderr)\n            raise ValueError("no")')
    (tmp_path / "talker.py").write_text(raiser)
    proc = subprocess.run([*cosim_cmd, "run", str(path), "--out", str(out), "-q"], capture_output=True, text=True,
                          timeout=180, cwd=tmp_path)
    assert proc.returncode == 1 and f"all of its output: {logs / 'talker.log'}" in proc.stderr, proc.stderr
    assert "ValueError: no" in (logs / "talker.log").read_text()
    del doc["federates"]["talker"]
    path.write_text(json.dumps(doc))
    (logs / "notes.txt").write_text("mine")  # (not a log of a launch: left alone)
    proc = subprocess.run([*cosim_cmd, "run", str(path), "--out", str(out), "-q"], capture_output=True, text=True,
                          timeout=180, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in logs.iterdir()) == ["area1.log", "area2.log", "notes.txt", "recorder.log"]
