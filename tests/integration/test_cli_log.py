"""``cosim inspect``, ``export``, ``plot`` (and ``replay``'s input checks) as a user runs them: subprocesses."""

from __future__ import annotations

import csv
import subprocess
from pathlib import Path

import pytest
from log_helpers import check_png, write_log

from federates.engine.messages import Scalar
from federates.recording.mcaplog import McapLog

TIMEOUT_S = 60.0


def cosim(cmd: list[str], *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=TIMEOUT_S)


@pytest.fixture
def small_log(tmp_path: Path) -> Path:
    path = tmp_path / "run.mcap"
    with McapLog(path) as log:
        log.register_model("area1/f_hz", Scalar)
        log.register_model("area1/@msg", Scalar)  # a channel without messages is still listed
        for k in range(5):
            log.write("area1/f_hz", k * 10_000_000, k, Scalar(value=60.0 - k / 100))
        log.add_metadata("run", {"run_id": "two-area-1234", "scenario": "two_area"})
        log.add_metadata("scenario", {"resolved_json": '{"name": "two_area", "x": "' + "y" * 500 + '"}'})
        log.add_metadata("end", {"status": "ok", "messages": "5"})
    return path


def test_inspect_lists_channels_counts_time_range_and_metadata(small_log: Path, cosim_cmd: list[str]) -> None:
    res = cosim(cosim_cmd, "inspect", str(small_log))
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    assert lines[0].endswith("finalized")
    assert lines[1] == "5 messages on 2 channels, t = 0 s .. 0.04 s"
    assert lines[2].split() == ["area1/@msg", "0", "Scalar"]
    assert lines[3].split() == ["area1/f_hz", "5", "Scalar"]
    assert "metadata run: run_id=two-area-1234, scenario=two_area" in lines
    assert "metadata end: status=ok, messages=5" in lines
    scenario_line = next(line for line in lines if line.startswith("metadata scenario:"))
    assert len(scenario_line) <= 200 and scenario_line.endswith("...")  # long JSON clipped


def test_export_writes_one_csv_per_channel(small_log: Path, tmp_path: Path, cosim_cmd: list[str]) -> None:
    out = tmp_path / "csv"
    res = cosim(cosim_cmd, "export", str(small_log), "--csv", str(out))
    assert res.returncode == 0, res.stderr
    assert sorted(p.name for p in out.iterdir()) == ["area1__f_hz.csv"]
    with (out / "area1__f_hz.csv").open(newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["t_s", "value"]
    assert rows[1:] == [[f"{k / 100:g}", repr(60.0 - k / 100)] for k in range(5)]


def test_plot_one_log_and_an_overlay(tmp_path: Path, cosim_cmd: list[str]) -> None:
    a, b = tmp_path / "dac" / "run.mcap", tmp_path / "nodac" / "run.mcap"
    a.parent.mkdir()
    b.parent.mkdir()
    write_log(a)
    write_log(b, dac=False)
    one = cosim(cosim_cmd, "plot", str(a), "-o", str(tmp_path / "one.png"), "--band", "59.5,60.5")
    assert one.returncode == 0, one.stderr
    check_png(tmp_path / "one.png")
    assert "4 panels" in one.stdout
    both = cosim(cosim_cmd, "plot", str(a), str(b), "-o", str(tmp_path / "both.png"), "--title", "DAC or not")
    assert both.returncode == 0, both.stderr
    check_png(tmp_path / "both.png")


@pytest.mark.parametrize(
    "args",
    [
        ["inspect", "{missing}"],
        ["inspect", "{text}"],
        ["export", "{missing}", "--csv", "{tmp}/x"],
        ["plot", "{text}", "-o", "{tmp}/f.png"],
        ["plot", "{log}", "-o", "{tmp}/f.png", "--band", "60.1,59.9"],
        ["plot", "{log}", "-o", "{tmp}/f.png", "--band", "59.9"],
        ["plot", "{log}", "-o", "{tmp}/f.png", "--band", "low,high"],
        ["replay", "{missing}"],
        ["replay", "{text}"],
        ["replay", "{log}", "--speed", "0"],
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    tmp_path: Path, small_log: Path, cosim_cmd: list[str], args: list[str]
) -> None:
    text = tmp_path / "notes.mcap"
    text.write_text("not a log\n")
    fill = {"missing": str(tmp_path / "nope.mcap"), "text": str(text), "tmp": str(tmp_path), "log": str(small_log)}
    res = cosim(cosim_cmd, *(a.format(**fill) for a in args))
    assert res.returncode == 2, res.stdout + res.stderr
    assert res.stderr.startswith("error: ") and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert not (tmp_path / "f.png").exists()
    assert not (tmp_path / "x").exists()


HELP_WORDS = {
    "inspect": ["channels", "metadata"],
    "export": ["--csv", "t_s"],
    "plot": ["--band", "56.5", "overlaid"],
    "replay": ["--speed", "--connect", "--federate", "--set", "--verify", "identical"],
}


@pytest.mark.parametrize("command", sorted(HELP_WORDS))
def test_help_explains(cosim_cmd: list[str], command: str) -> None:
    res = cosim(cosim_cmd, command, "--help")
    assert res.returncode == 0
    text = " ".join(res.stdout.split())  # rich wraps lines
    missing = [w for w in HELP_WORDS[command] if w not in text]
    assert not missing, (command, missing)


@pytest.mark.parametrize(("code", "status"), [(None, 0), (0, 0), (3, 3), ("error: why", 1)])
def test_fast_exit_keeps_the_status_exit_handlers_and_output(tmp_path: Path, code: object, status: int) -> None:
    """Federate and coordinator processes skip the interpreter's teardown (``federates.cli._fast_exit``)."""
    import sys

    mark = tmp_path / "atexit"
    script = (
        "import atexit, pathlib, sys\n"
        "from federates.cli import _fast_exit\n"
        f"atexit.register(lambda: pathlib.Path({str(mark)!r}).write_text('ran'))\n"
        "sys.stdout.write('buffered output')\n"
        f"_fast_exit({code!r})\n"
    )
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert res.returncode == status, res.stderr
    assert res.stdout == "buffered output"
    assert mark.read_text() == "ran"
    assert ("error: why" in res.stderr) == (status == 1)
