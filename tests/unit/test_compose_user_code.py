"""`cosim compose` for a scenario that brings its own code (issue 29, item 1): a ``module:Class`` kind and a
``kind: exec`` program beside the scenario reach every container (the scenario's folder mounted at
/scenarios, ``PYTHONPATH=/scenarios``), and each service's command, run as the container would run it (the
folder copied elsewhere, the service's environment, another working folder), passes ``--check``."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from federates.launch.compose import compose_yaml

ROOT = Path(__file__).resolve().parents[2]
BATTERY = (ROOT / "tests" / "integration" / "test_user_kinds.py").read_text(encoding="utf-8")
BATTERY_SRC = BATTERY.split("BATTERY = '''", 1)[1].split("'''", 1)[0]

SCENARIO = """name: battery_demo
stop_time: 3s
federates:
  area1: {kind: toy.area, period: 10ms, params: {neighbour: area2}}
  area2: {kind: toy.area, period: 10ms, params: {neighbour: area1}}
  battery: {kind: "battery:Battery", period: 10ms}
  probe: {kind: exec, period: 10ms, params: {command: ["{python}", probe.py], cwd: tools}}
"""


@pytest.fixture
def user_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    folder = tmp_path / "work" / "mymodels"
    (folder / "tools").mkdir(parents=True)
    (folder / "battery.py").write_text(BATTERY_SRC)
    (folder / "tools" / "probe.py").write_text("print('a program')\n")
    (folder / "battery_demo.yaml").write_text(SCENARIO)
    monkeypatch.chdir(tmp_path / "work")  # where `cosim compose ... > docker-compose.yml` is run
    return folder


def test_compose_mounts_the_scenarios_folder_with_its_code(user_folder: Path) -> None:
    doc = yaml.safe_load(compose_yaml(Path("mymodels/battery_demo.yaml")))
    services = doc["services"]
    assert set(services) == {"router", "coordinator", "area1", "area2", "battery", "probe", "recorder"}
    for name, svc in services.items():
        if name == "router":
            continue
        assert "./mymodels:/scenarios:ro" in svc["volumes"], svc
        assert svc["environment"] == {"PYTHONPATH": "/scenarios"}
        assert "/scenarios/battery_demo.yaml" in svc["command"]


def test_each_service_command_passes_check_as_the_container_runs_it(user_folder: Path, tmp_path: Path) -> None:
    doc = yaml.safe_load(compose_yaml(Path("mymodels/battery_demo.yaml")))
    container = tmp_path / "container" / "scenarios"  # the mount, somewhere else than the user's folder
    shutil.copytree(user_folder, container)
    elsewhere = tmp_path / "container" / "app"
    elsewhere.mkdir()
    for name in ("battery", "probe", "coordinator"):
        svc = doc["services"][name]
        cmd = [a.replace("/scenarios/", f"{container}/").replace("/runs/", f"{tmp_path}/runs/")
               for a in svc["command"][1:]]
        env = {**os.environ, **{k: v.replace("/scenarios", str(container)) for k, v in svc["environment"].items()}}
        proc = subprocess.run([sys.executable, "-m", "federates.cli", *cmd, "--check"], capture_output=True,
                              text=True, timeout=120, cwd=elsewhere, env=env)
        assert proc.returncode == 0, (name, proc.stderr)
        assert proc.stdout.startswith("ok:"), proc.stdout


def test_a_scenario_without_code_of_its_own_gets_no_pythonpath(tmp_path: Path, monkeypatch: pytest.MonkeyPatch
                                                               ) -> None:  # fmt: skip
    monkeypatch.chdir(ROOT)
    doc = yaml.safe_load(compose_yaml(Path("scenarios/two_area.yaml")))
    assert all("environment" not in svc for svc in doc["services"].values())
    assert "./scenarios:/scenarios:ro" in doc["services"]["area1"]["volumes"]
