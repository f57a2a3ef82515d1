"""The README's ways in run as printed (issue 29, item 7): the ``module:Class`` example (battery.py beside
battery_demo.yaml) and the ``kind: exec`` example (examples/probe_demo.yaml). tests/unit/test_public_api.py
checks what the README's Python imports; this runs it."""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import pytest

from federates.recording.mcaplog import iter_messages

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]
README = (ROOT / "README.md").read_text(encoding="utf-8")


def block(lang: str, first_line: str) -> str:
    """The README's ``lang`` code block whose first line starts with ``first_line``."""
    found = [b for b in re.findall(rf"```{lang}\n(.*?)```", README, flags=re.S) if b.startswith(first_line)]
    assert len(found) == 1, f"README has {len(found)} {lang} blocks starting {first_line!r}"
    return found[0]


def test_the_readme_python_class_example_runs_as_printed(tmp_path: Path, cosim_cmd: list[str]) -> None:
    (tmp_path / "battery.py").write_text(block("python", "# battery.py"))
    yaml_text = block("yaml", "# battery_demo.yaml")
    command = yaml_text.splitlines()[0].split(": ", 1)[1]
    assert command == "cosim run battery_demo.yaml"
    (tmp_path / "battery_demo.yaml").write_text(yaml_text)
    proc = subprocess.run([*cosim_cmd, *command.split()[1:], "--out", "out", "-q"], capture_output=True, text=True,
                          timeout=180, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["ok"]
    p = [m.data["value"] for m in iter_messages(tmp_path / "out" / "run.mcap", ["battery/p_kw"])]
    assert len(p) > 250 and max(p) > 1.0  # the battery answers the load step


def test_the_readme_executable_example_runs_as_printed(tmp_path: Path, cosim_cmd: list[str]) -> None:
    yaml_text = block("yaml", "# examples/probe_demo.yaml")
    assert (ROOT / "examples" / "probe_demo.yaml").read_text(encoding="utf-8") == yaml_text
    command = yaml_text.splitlines()[0].split(": ", 1)[1]
    assert command == "cosim run examples/probe_demo.yaml"
    out = tmp_path / "out"
    proc = subprocess.run([*cosim_cmd, *command.split()[1:], "--out", str(out), "-q"], capture_output=True, text=True,
                          timeout=180, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    seen = json.loads((out / "probe.seen.json").read_text())
    assert len(seen["grants"]) == 201 and len(seen["seen"]) == 200
    echo = [m.data["value"] for m in iter_messages(out / "run.mcap", ["probe/echo"])]
    assert len(echo) == 202 and max(echo) > 2 * 59.99  # (gain 2 x the area frequency it saw)


def test_the_readme_player_example_runs_as_printed(tmp_path: Path, cosim_cmd: list[str]) -> None:
    """examples/player/profile_demo.yaml: the player part the README prints is in the file, and the run steps
    the block's demand at 1 and 2 s and opens Sw4 at 3 s, each seen by the grid one step later."""
    yaml_text = block("yaml", "# examples/player/profile_demo.yaml")
    scenario = (ROOT / "examples" / "player" / "profile_demo.yaml").read_text(encoding="utf-8")
    printed = [ln for ln in yaml_text.splitlines() if not ln.startswith("#")]
    assert "\n".join(ln.split("  #")[0].rstrip() for ln in printed) in scenario
    out = tmp_path / "out"
    proc = subprocess.run([*cosim_cmd, "run", "examples/player/profile_demo.yaml", "--out", str(out), "-q"],
                          capture_output=True, text=True, timeout=180, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    played = [(m.log_time_ns, m.data["p_scale"]) for m in iter_messages(out / "run.mcap", ["profile/block"])]
    assert played == [(0, 1.0), (1_000_000_000, 1.2), (2_000_000_000, 1.4), (3_000_000_000, 1.4)]
    p = {m.log_time_ns: m.data["p_pu"] for m in iter_messages(out / "run.mcap", ["grid/diesel/dg1"])}
    assert p[1_001_000_000] - p[1_000_000_000] > 0.01 > abs(p[1_000_000_000] - p[999_000_000])  # at 1.001 s
