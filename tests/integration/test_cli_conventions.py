"""CLI conventions (issue 30): help without type labels and with examples, --version, kinds KIND, every shipped
tool on a scenario without the paper's channels (two_area), and progress bars that say which run they show."""

from __future__ import annotations

import csv
import json
import os
import pty
import re
import select
import subprocess
import sys
import time
from pathlib import Path

import pytest
from log_helpers import check_png
from typer.testing import CliRunner

from federates.cli import app

ROOT = Path(__file__).resolve().parents[2]
TWO_AREA = ROOT / "scenarios" / "two_area.yaml"
COMMANDS = ["run", "federate", "coordinator", "router", "compose", "sweep", "validate", "kinds", "replay",
            "inspect", "export", "plot", "powerflow"]


def _help(*args: str) -> str:
    res = CliRunner().invoke(app, [*args, "--help"], env={"COLUMNS": "160", "NO_COLOR": "1"})
    assert res.exit_code == 0, res.output
    return res.output


@pytest.mark.parametrize("command", COMMANDS)
def test_help_has_examples_and_no_type_labels(command: str) -> None:
    text = _help(command)
    assert "Examples:" in text and f"cosim {command} " in text
    # typer's type labels: <bool>, <path>, <list[str]>, <float,float>; {scenario} in the usage line
    labels = re.findall(r"<(?:bool|int|float|str|path|list\[[^>]*\]|[a-z]+(?:,[a-z]+)+)>|\{[a-z_]+\}", text)
    assert not labels, labels


def test_top_level_help_and_version() -> None:
    text = _help()
    assert "--version" in text and "<bool>" not in text and "Examples:" in text
    res = CliRunner().invoke(app, ["--version"])
    assert res.exit_code == 0 and res.output.strip() == "cosim 0.1.0"


def test_every_flag_is_one_word() -> None:
    """A flag is ``--compare``; no ``--compare/--no-compare`` pair (the negative is the default)."""
    for command in COMMANDS:
        assert "--no-compare" not in _help(command) and "--no-check" not in _help(command), command


def test_kinds_describes_a_kind() -> None:
    res = CliRunner().invoke(app, ["kinds", "dac"])
    assert res.exit_code == 0, res.output
    out = res.output
    assert re.search(r"f_min\s+float, default 59\.9\n\s+lower safe-frequency limit, Hz", out)  # default and unit
    assert re.search(r"gfm\s+str, required", out)
    inputs, outputs = out.split("\ninputs:")[1].split("\noutputs:")
    assert "declared by a federate 'dac' with params {\"gfm\": \"gfm1\"}:" in out  # the kind's example_params
    assert "grid/gfm/gfm1  [GfmMeasurement]" in inputs
    assert "dac/pset  [Setpoint]" in outputs and "dac/status  [DacStatus]" in outputs
    listing = CliRunner().invoke(app, ["kinds"])
    assert listing.exit_code == 0 and "toy.area" in listing.output


def test_kinds_of_an_unknown_kind_is_one_line_and_exit_2(cosim_cmd: list[str]) -> None:
    res = subprocess.run([*cosim_cmd, "kinds", "dca"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    assert res.stderr.startswith("error: unknown kind 'dca'; known kinds: ") and len(res.stderr.splitlines()) == 1


def test_compare_without_dac_refuses_before_running(tmp_path: Path, cosim_cmd: list[str]) -> None:
    out = tmp_path / "cmp"
    res = subprocess.run([*cosim_cmd, "run", str(TWO_AREA), "--compare", "-o", str(out)], capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 2, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert "has no federate of kind 'dac'" in res.stderr and "cosim plot" in res.stderr
    assert not out.exists()  # nothing ran


def test_run_and_plot_a_scenario_without_the_paper_channels(tmp_path: Path, cosim_cmd: list[str]) -> None:
    out = tmp_path / "two_area"
    res = subprocess.run([*cosim_cmd, "run", str(TWO_AREA), "-o", str(out), "-q"], capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["figure"] == str(out / "figure.png") and f"figure: {out / 'figure.png'}" in res.stdout
    check_png(out / "figure.png")
    svg = tmp_path / "two_area.svg"
    plotted = subprocess.run([*cosim_cmd, "plot", str(out / "run.mcap"), "-o", str(svg)], capture_output=True,
                             text=True, timeout=120)
    assert plotted.returncode == 0, plotted.stderr
    assert "3 panels: f_hz, delta_rad, p_tie_pu" in plotted.stdout
    assert svg.read_bytes().lstrip().startswith(b"<?xml")


def _run_in_pty(args: list[str], timeout_s: float) -> tuple[int, str]:
    """Run a command with stderr and stdout on a pseudo-terminal (the progress bar is drawn only there)."""
    leader, follower = pty.openpty()
    env = {**os.environ, "COLUMNS": "160", "TERM": "xterm"}
    proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=follower, stderr=follower, env=env)
    os.close(follower)
    chunks, deadline = [], time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        ready, _, _ = select.select([leader], [], [], 1.0)
        if ready:
            try:
                data = os.read(leader, 65536)
            except OSError:  # the child closed the terminal
                break
            if not data:
                break
            chunks.append(data)
        elif proc.poll() is not None:
            break
    else:
        proc.kill()
        raise AssertionError(f"{args} did not finish within {timeout_s} s")
    os.close(leader)
    code = proc.wait(timeout=30)
    return code, re.sub(r"\x1b\[[0-9;?]*[a-zA-Z]", "", b"".join(chunks).decode(errors="replace"))


def test_progress_bar_ends_at_the_summary_realtime_factor(tmp_path: Path) -> None:
    out = tmp_path / "two_area"
    code, text = _run_in_pty([sys.executable, "-m", "federates.cli", "run", str(TWO_AREA), "-o", str(out)], 300)
    assert code == 0, text
    rtf = json.loads((out / "summary.json").read_text())["realtime_factor"]
    bars = re.findall(r"two_area .*?5\.000 / 5\.0 s sim\s+([0-9.]+)× real time", text)
    assert bars, text
    assert float(bars[-1]) == pytest.approx(rtf, abs=0.01)


def test_sweep_a_scenario_without_dac_or_analysis(tmp_path: Path, cosim_cmd: list[str]) -> None:
    out = tmp_path / "sweep"
    res = subprocess.run([*cosim_cmd, "sweep", str(TWO_AREA), "--param", "federates.area1.params.ki_agc=0.1:0.5:0.4",
                          "-j", "2", "-o", str(out), "-q"], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    assert "outcomes: none:ok 2" in res.stdout
    with (out / "sweep.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["policy"] for r in rows] == ["none", "none"]
    assert all(58 < float(r["area1/f_hz:min"]) < 60 <= float(r["area1/f_hz:max"]) for r in rows)
    assert float(rows[1]["area1/f_hz:final"]) > float(rows[0]["area1/f_hz:final"])  # more AGC: closer to 60 Hz
    check_png(out / "sweep.png")
    bad = subprocess.run([*cosim_cmd, "sweep", str(TWO_AREA), "--param", "federates.area1.params.ki_agc=0.1:0.5:0.4",
                          "--policy", "nodac", "-o", str(tmp_path / "bad")], capture_output=True, text=True,
                         timeout=60)
    assert bad.returncode == 2 and "its one policy is 'none'" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1 and not (tmp_path / "bad").exists()


def test_compare_bars_name_their_run(tmp_path: Path) -> None:
    out = tmp_path / "cmp"
    code, text = _run_in_pty([sys.executable, "-m", "federates.cli", "run", str(ROOT / "scenarios" / "dac_demo.yaml"),
                              "--compare", "--set", "stop_time=300ms", "--set", "federates.attacker.params.start=100ms",
                              "-o", str(out)], 600)
    assert code == 0, text
    assert re.search(r"dac_demo \(DAC\) .*0\.300 / 0\.3 s sim", text), text
    assert re.search(r"dac_demo \(no DAC\) .*0\.300 / 0\.3 s sim", text), text
    assert (out / "compare.png").exists() and (out / "dac" / "run.mcap").exists()


CHECKABLE = {"validate": [], "kinds": [], "federate": ["--check"], "coordinator": ["--check"], "router": ["--check"]}


@pytest.mark.parametrize("command", sorted(CHECKABLE))
def test_help_examples_that_change_nothing_run(command: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """The examples of the commands that only check (or check with --check) succeed as written."""
    import shlex

    monkeypatch.chdir(ROOT)
    (info,) = [c for c in app.registered_commands if (c.name or c.callback.__name__) == command]  # type: ignore[union-attr]
    examples = [line.strip() for line in (info.callback.__doc__ or "").splitlines()  # type: ignore[union-attr]
                if line.strip().startswith(f"cosim {command}")]
    assert examples
    for example in examples:
        args = shlex.split(example)[1:]
        args += [a for a in CHECKABLE[command] if a not in args]
        res = CliRunner().invoke(app, args)
        assert res.exit_code == 0, (example, res.output)
