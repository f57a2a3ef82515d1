"""`cosim compose` for models from other tools (docs/interop.md): ``kind: fmu`` (fmpy in the image, the FMU in
the container where the scenario names it) and ``kind: helics`` (helics in the image, the bridge in the host's
network, as HELICS's TCP core needs). Docker is not available here: the generated YAML, its mounts and
commands are checked, and the services' commands pass ``--check`` from a copy of the mounted folder."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from federates.launch.compose import ROUTER_PORT, compose_yaml

ROOT = Path(__file__).resolve().parents[2]
FMU_EXAMPLE = ROOT / "examples" / "fmu" / "two_area_fmu.yaml"
HELICS_EXAMPLE = ROOT / "examples" / "helics" / "helics_bridge.yaml"


def _compose(path: Path) -> dict[str, Any]:
    return dict(yaml.safe_load(compose_yaml(path)))


@pytest.fixture
def fmu_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """examples/fmu's scenario and its FMU (built with gcc) in ``work/study``, compose run from ``work``."""
    pytest.importorskip("fmpy")
    if shutil.which("gcc") is None:
        pytest.skip("gcc is needed to build the test FMU")
    from tests.fmu_helpers import AREA_INIT, AREA_STEP, AREA_VARS, build_fmu

    folder = tmp_path / "work" / "study"
    build_fmu(folder, "area", AREA_VARS, AREA_STEP, init_c=AREA_INIT, version=2)
    shutil.copy(FMU_EXAMPLE, folder / "two_area_fmu.yaml")
    monkeypatch.chdir(tmp_path / "work")
    return folder


def _with_fmu_at(folder: Path, fmu: str) -> Path:
    doc = yaml.safe_load((folder / "two_area_fmu.yaml").read_text())
    doc["federates"]["area1"]["params"]["fmu"] = fmu
    path = folder / "moved.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def _build_args(doc: dict[str, Any]) -> set[str]:
    return {yaml.safe_dump(svc["build"]) for svc in doc["services"].values()}


def test_the_image_gets_the_extras_the_kinds_need_and_the_dockerfile_uses_them(fmu_folder: Path) -> None:
    fmu = _compose(Path("study/two_area_fmu.yaml"))
    helics = _compose(HELICS_EXAMPLE)
    assert [s["build"] for s in fmu["services"].values()] == [{"context": ".", "args": {"EXTRAS": "[fmu]"}}] * \
        len(fmu["services"])  # (every service: one image, one build)
    assert _build_args(helics) == {yaml.safe_dump({"context": ".", "args": {"EXTRAS": "[helics]"}})}
    assert _compose(ROOT / "scenarios" / "two_area.yaml")["services"]["area1"]["build"] == "."  # (none needed)
    dockerfile = (ROOT / "Dockerfile").read_text()
    assert re.search(r'^ARG EXTRAS=""$', dockerfile, re.M)
    assert re.search(r'^RUN pip install "\.\$\{EXTRAS\}"', dockerfile, re.M)


def test_an_fmu_beside_the_scenario_is_in_the_folder_mount_and_its_command_passes_check(
    fmu_folder: Path, tmp_path: Path
) -> None:
    doc = _compose(Path("study/two_area_fmu.yaml"))
    area1 = doc["services"]["area1"]
    assert area1["volumes"] == ["./study:/scenarios:ro", "runs:/runs"]  # (area.fmu is in ./study)
    container = tmp_path / "container" / "scenarios"  # the mount, elsewhere than the user's folder
    shutil.copytree(fmu_folder, container)
    elsewhere = tmp_path / "container" / "app"
    elsewhere.mkdir()
    cmd = [a.replace("/scenarios/", f"{container}/").replace("/runs/", f"{tmp_path}/runs/")
           for a in area1["command"][1:]]
    proc = subprocess.run([sys.executable, "-m", "federates.cli", *cmd, "--check"], capture_output=True, text=True,
                          timeout=120, cwd=elsewhere)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("ok:"), proc.stdout


def test_an_fmu_outside_the_folder_is_mounted_where_the_scenario_names_it(fmu_folder: Path, tmp_path: Path) -> None:
    models = tmp_path / "work" / "models"
    models.mkdir()
    shutil.move(fmu_folder / "area.fmu", models / "area.fmu")
    doc = _compose(_with_fmu_at(fmu_folder, "../models/area.fmu"))
    # /scenarios/../models/area.fmu is /models/area.fmu in the container; only area1's service gets it
    assert doc["services"]["area1"]["volumes"] == ["./study:/scenarios:ro", "runs:/runs",
                                                   "./models/area.fmu:/models/area.fmu:ro"]
    assert all(len(s.get("volumes", [])) <= 2 for n, s in doc["services"].items() if n != "area1")
    absolute = _compose(_with_fmu_at(fmu_folder, str(models / "area.fmu")))
    assert f"{models / 'area.fmu'}:{models / 'area.fmu'}:ro" in absolute["services"]["area1"]["volumes"]


def test_a_missing_fmu_is_exit_2_in_one_line(fmu_folder: Path) -> None:
    path = _with_fmu_at(fmu_folder, "nowhere.fmu")
    proc = subprocess.run([sys.executable, "-m", "federates.cli", "compose", str(path)], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "nowhere.fmu" in lines[0], proc.stderr
    assert proc.stdout == ""  # (no half a compose file)


def test_a_helics_bridge_runs_in_the_host_network_joining_the_router_on_its_published_port(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("helics")
    monkeypatch.chdir(ROOT)
    doc = _compose(Path("examples/helics/helics_bridge.yaml"))
    bridge, counter, router = (doc["services"][n] for n in ("bridge", "counter", "router"))
    assert bridge["network_mode"] == "host"
    assert bridge["command"][bridge["command"].index("--connect") + 1] == f"tcp/127.0.0.1:{ROUTER_PORT}"
    assert router["ports"] == [f"{ROUTER_PORT}:{ROUTER_PORT}"]  # (what the bridge reaches from the host)
    assert "network_mode" not in counter
    assert counter["command"][counter["command"].index("--connect") + 1] == f"tcp/router:{ROUTER_PORT}"
    # the bridge's command passes --check from a copy of the mounted folder
    container = tmp_path / "scenarios"
    shutil.copytree(ROOT / "examples" / "helics", container)
    cmd = [a.replace("/scenarios/", f"{container}/").replace("/runs/", f"{tmp_path}/runs/")
           for a in bridge["command"][1:]]
    proc = subprocess.run([sys.executable, "-m", "federates.cli", *cmd, "--check"], capture_output=True, text=True,
                          timeout=120, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr


def test_a_player_file_outside_the_folder_is_mounted_where_the_scenario_names_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``kind: player`` reads a file the scenario names, as ``kind: fmu`` does: one outside the scenario's folder
    is mounted into the player's service, one inside is in the folder's mount."""
    work = tmp_path / "work"
    (work / "study").mkdir(parents=True)
    (work / "profiles").mkdir()
    (work / "profiles" / "load.csv").write_text("t_s,v\n0,1\n")
    (work / "study" / "inside.csv").write_text("t_s,v\n0,1\n")
    doc = yaml.safe_load((ROOT / "scenarios" / "two_area.yaml").read_text())
    doc["federates"]["prof"] = {"kind": "player", "period": "10ms", "params": {"file": "../profiles/load.csv"}}
    doc["federates"]["near"] = {"kind": "player", "period": "10ms", "params": {"file": "inside.csv"}}
    (work / "study" / "p.yaml").write_text(yaml.safe_dump(doc))
    monkeypatch.chdir(work)
    out = _compose(Path("study/p.yaml"))
    assert out["services"]["prof"]["volumes"] == ["./study:/scenarios:ro", "runs:/runs",
                                                  "./profiles/load.csv:/profiles/load.csv:ro"]
    assert out["services"]["near"]["volumes"] == ["./study:/scenarios:ro", "runs:/runs"]
