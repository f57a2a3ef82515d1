"""Faults injected into real runs of ``cosim run`` (issue 28): signals to the launch, a shared output folder,
a federate dying while it joins, the coordinator stopped or killed, a launch killed with SIGKILL.

Each test starts ``cosim run`` in a session of its own (so that whatever it leaves can be found and killed),
waits on conditions with timeouts, and checks the promise: no process left running, the culprit named, a
summary of this run or none, the log finalised.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from federates.recording.mcaplog import summarize
from tests.process_helpers import group_gone, pids_of

pytestmark = pytest.mark.integration

#: generous bounds for a loaded 2-core machine; the times measured are in docs/distributed.md ("Hardening")
EXIT_BOUND_S = 10.0


def toy_doc(stop: str = "600s", **federates: Any) -> dict[str, Any]:
    """The two-area toy (two federates and the recorder), long enough to be interrupted."""
    return {
        "name": "faults",
        "stop_time": stop,
        "timeout": "30s",
        "federates": {
            "area1": {"kind": "toy.area", "period": "10ms",
                      "params": {"neighbour": "area2", "load_step_pu": 0.1, "ki_agc": 0.3}},
            "area2": {"kind": "toy.area", "period": "10ms", "params": {"neighbour": "area1", "ki_agc": 0.3}},
            **federates,
        },
    }


def write_doc(tmp_path: Path, doc: dict[str, Any]) -> Path:
    path = tmp_path / "s.json"
    path.write_text(json.dumps(doc))
    return path


def kill_and_expect_named(proc: subprocess.Popen[str], out: Path, name: str) -> str:
    """SIGKILL federate ``name`` of the ``cosim run`` in ``proc`` (its output folder ``out``): the run exits 1
    naming it and the signal within `EXIT_BOUND_S`, and every child of the launch is gone. Its stderr."""
    t0 = time.monotonic()
    os.kill(pids_of(out)[name], signal.SIGKILL)
    _, err = proc.communicate(timeout=60)
    took = time.monotonic() - t0
    assert proc.returncode == 1, err
    assert f"federate '{name}' failed" in err and "killed by SIGKILL" in err, err
    assert took < EXIT_BOUND_S, (took, err)
    wait_until(lambda: group_gone(proc.pid), 5, "every child of the launch exited")
    return err


def wait_until(cond: Callable[[], object], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {timeout} s: {what}")
        time.sleep(0.02)  # (polling a condition, bounded by the deadline)


@contextlib.contextmanager
def cosim_run(cosim_cmd: list[str], *args: str, env: dict[str, str] | None = None) -> Iterator[subprocess.Popen[str]]:
    """``cosim run ARGS`` in a session of its own; whatever is left of it is killed at the end."""
    proc = subprocess.Popen([*cosim_cmd, "run", *args, "-q"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True, env=env)
    try:
        yield proc
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.communicate(timeout=10)


def started(out: Path) -> Callable[[], bool]:
    """The run is executing: the recorder has the plan and has written the head of its log."""
    log = out / "run.mcap"
    return lambda: log.exists() and log.stat().st_size > 0


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_to_cosim_run_stops_every_process_and_leaves_this_runs_summary(
    tmp_path: Path, cosim_cmd: list[str], sig: signal.Signals
) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.json").write_text(json.dumps({"ok": True, "run_id": "a-previous-run"}))
    with cosim_run(cosim_cmd, str(write_doc(tmp_path, toy_doc())), "--out", str(out)) as proc:
        wait_until(started(out), 60, "the run started")
        assert not (out / "summary.json").exists(), "the previous run's summary stays beside the new log"
        wait_until(lambda: len(pids_of(out)) == 4, 30, "coordinator, area1, area2 and recorder running")
        t0 = time.monotonic()
        os.kill(proc.pid, sig)
        _, err = proc.communicate(timeout=60)
        took = time.monotonic() - t0
        assert proc.returncode == 130, (proc.returncode, err)
        assert took < EXIT_BOUND_S, took
        wait_until(lambda: group_gone(proc.pid), 5, "every child of the launch exited")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ok"] is False and summary["run_id"] != "a-previous-run", summary
    assert summary["interrupted"] is True and f"interrupted by {sig.name}" in summary["failure"], summary
    assert f"interrupted by {sig.name}" in err and err.count("\n") <= 3, err
    end = {m.name: m.data for m in summarize(out / "run.mcap").metadata}["end"]
    assert end["status"].startswith(("interrupted", "aborted")), end  # (finalised: the metadata is written)


def test_an_output_folder_is_claimed_by_one_run_at_a_time(tmp_path: Path, cosim_cmd: list[str]) -> None:
    out = tmp_path / "out"
    scenario = str(write_doc(tmp_path, toy_doc()))
    with cosim_run(cosim_cmd, scenario, "--out", str(out)) as first:
        wait_until(started(out), 60, "the first run started")
        second = subprocess.run([*cosim_cmd, "run", scenario, "--out", str(out), "-q"], capture_output=True,
                                text=True, timeout=60)
        assert second.returncode == 2, second.stderr
        assert second.stderr.count("\n") == 1 and str(out) in second.stderr, second.stderr
        assert "another cosim run" in second.stderr and "--out" in second.stderr, second.stderr
        assert first.poll() is None, "the first run goes on"
        os.kill(first.pid, signal.SIGTERM)
        first.communicate(timeout=60)
    summarize(out / "run.mcap")  # the first run's log is whole: nobody else wrote into it


@pytest.mark.parametrize("where", ["file", "proc"])
def test_an_output_folder_that_cannot_be_made_is_bad_input(tmp_path: Path, cosim_cmd: list[str], where: str) -> None:
    out = tmp_path / "a-file" if where == "file" else Path("/proc/self/cosim-out")  # (unwritable, even for root)
    if where == "file":
        out.write_text("not a folder")
    got = subprocess.run([*cosim_cmd, "run", str(write_doc(tmp_path, toy_doc("1s"))), "--out", str(out), "-q"],
                         capture_output=True, text=True, timeout=60)
    assert got.returncode == 2, got.stderr
    assert got.stderr.startswith("error: --out ") and got.stderr.count("\n") == 1, got.stderr
    assert "Traceback" not in got.stderr


def test_a_federate_killed_while_joining_is_named_at_once(tmp_path: Path, cosim_cmd: list[str]) -> None:
    out = tmp_path / "out"
    with cosim_run(cosim_cmd, str(write_doc(tmp_path, toy_doc())), "--out", str(out)) as proc:
        wait_until(lambda: "area2" in pids_of(out), 30, "area2's process started")
        kill_and_expect_named(proc, out, "area2")  # (while it imports or joins: the run has not started)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ok"] is False and "area2" in summary["failure"], summary


@pytest.mark.parametrize("sig", [signal.SIGSTOP, signal.SIGKILL])
def test_the_coordinator_stopped_or_killed_is_named_and_every_process_ends(
    tmp_path: Path, cosim_cmd: list[str], sig: signal.Signals
) -> None:
    out = tmp_path / "out"
    with cosim_run(cosim_cmd, str(write_doc(tmp_path, toy_doc())), "--out", str(out)) as proc:
        wait_until(started(out), 60, "the run started")
        pids = pids_of(out)
        t0 = time.monotonic()
        os.kill(pids["coordinator"], sig)
        _, err = proc.communicate(timeout=60)
        took = time.monotonic() - t0
        assert proc.returncode == 1, err
        how = "was killed by SIGKILL" if sig == signal.SIGKILL else "process is stopped"
        assert f"federate 'coordinator' failed: the coordinator {how}" in err, err
        assert "recorder" not in err.splitlines()[0], err
        assert took < EXIT_BOUND_S, (took, err)
        wait_until(lambda: group_gone(proc.pid), 5, "every child of the launch exited")
    end = {m.name: m.data for m in summarize(out / "run.mcap").metadata}["end"]
    assert end["status"].startswith(("aborted", "interrupted")), end
    assert "forged" not in end["status"] and "lost frames" not in end["status"], end


def test_a_launch_killed_with_sigkill_leaves_its_link_folder_to_the_next_one(
    tmp_path: Path, cosim_cmd: list[str]
) -> None:
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = {**os.environ, "TMPDIR": str(tmp)}
    links = lambda: [p for p in tmp.iterdir() if p.name.startswith("cosim-") and p.is_dir()]  # noqa: E731
    out = tmp_path / "one"
    with cosim_run(cosim_cmd, str(write_doc(tmp_path, toy_doc())), "--out", str(out), env=env) as proc:
        wait_until(started(out), 60, "the first run started")
        assert len(links()) == 1, links()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    wait_until(lambda: group_gone(proc.pid), 15, "the children of the killed launch exited")
    assert len(links()) == 1, "the killed launch could not remove its folder"
    live = tmp / f"cosim-{os.getpid()}-alive"  # a folder of a process that is still running stays
    live.mkdir()
    got = subprocess.run([*cosim_cmd, "run", str(write_doc(tmp_path, toy_doc("200ms"))), "--out",
                          str(tmp_path / "two"), "-q"], capture_output=True, text=True, timeout=120, env=env)
    assert got.returncode == 0, got.stderr
    assert links() == [live], links()


SPIKE = '''
from pydantic import BaseModel

from federates import MS, App, Federate, Grant, Scalar


class Params(BaseModel):
    gain: float = 1.0
    nan_at_ms: int = 50


class Spike(App):
    """Publishes ``count`` = gain * step, NaN from ``nan_at_ms`` on."""

    Params = Params

    def setup(self, fed: Federate) -> None:
        self.out = fed.publish("count", Scalar)

    def step(self, fed: Federate, grant: Grant) -> None:
        nan = fed.time >= self.params.nan_at_ms * MS
        self.out.publish(Scalar(value=float("nan") if nan else self.params.gain * fed.time / MS))
'''


def spike_scenario(tmp_path: Path, gain: str = "1.0") -> Path:
    (tmp_path / "spike.py").write_text(SPIKE)
    path = tmp_path / "spike.yaml"
    path.write_text(f"""name: spike
stop_time: 2s
timeout: 30s
federates:
  spike: {{kind: "spike:Spike", period: 10ms, params: {{gain: {gain}}}}}
  b: {{kind: toy.counter, period: 10ms, params: {{listen: [spike/count], log: false}}}}
""")
    return path


@pytest.mark.parametrize("gain", [".nan", ".inf", "-.inf"])
def test_a_non_finite_parameter_of_any_kind_is_bad_input(tmp_path: Path, cosim_cmd: list[str], gain: str) -> None:
    path = spike_scenario(tmp_path, gain)
    for cmd in (["validate", str(path)], ["run", str(path), "--out", str(tmp_path / "out"), "-q"]):
        got = subprocess.run([*cosim_cmd, *cmd], capture_output=True, text=True, timeout=60)
        assert got.returncode == 2, (cmd, got.stdout, got.stderr)
        assert "federates.spike.params.gain" in got.stderr and "finite" in got.stderr, got.stderr
        assert got.stderr.count("\n") == 1, got.stderr
    assert not (tmp_path / "out").exists()


def test_a_non_finite_value_is_blamed_on_its_publisher(tmp_path: Path, cosim_cmd: list[str]) -> None:
    got = subprocess.run([*cosim_cmd, "run", str(spike_scenario(tmp_path)), "--out", str(tmp_path / "out"), "-q"],
                         capture_output=True, text=True, timeout=120)
    assert got.returncode == 1, got.stderr
    first = got.stderr.splitlines()[0]
    assert first.startswith("error: federate 'spike' failed") and "non-finite" in first, got.stderr
    assert "spike/count" in first and "Traceback" not in got.stderr, got.stderr


def test_a_huge_stop_time_is_warned_about_with_the_estimated_cost(tmp_path: Path, cosim_cmd: list[str]) -> None:
    scenario = str(write_doc(tmp_path, toy_doc("1000000000s")))
    got = subprocess.run([*cosim_cmd, "validate", scenario], capture_output=True, text=True, timeout=60)
    assert got.returncode == 0 and got.stdout.startswith("ok:"), got.stderr
    assert got.stderr.startswith("warning: stop_time 1e+09 s") and "days of wall time" in got.stderr, got.stderr
    assert "TB of log" in got.stderr and "SIGTERM" in got.stderr, got.stderr
    (tmp_path / "short").mkdir()
    short = subprocess.run([*cosim_cmd, "validate", str(write_doc(tmp_path / "short", toy_doc("60s")))],
                           capture_output=True, text=True, timeout=60)
    assert short.returncode == 0 and short.stderr == "", short.stderr
    out = tmp_path / "out"
    with cosim_run(cosim_cmd, scenario, "--out", str(out)) as proc:
        wait_until(started(out), 60, "the run started")
        os.kill(proc.pid, signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    assert err.startswith("warning: stop_time 1e+09 s"), err


def test_a_log_that_cannot_grow_fails_the_run_saying_so_and_keeps_its_chunks(tmp_path: Path) -> None:
    """The recorder's file system refuses writes past 256 KiB (the file size limit of its process: the same
    failed ``write`` as a full disk, errno EFBIG instead of ENOSPC)."""
    import sys

    from conftest import launch_doc

    from federates.recording.mcaplog import iter_messages
    from federates.scenario import parse_scenario
    from federates.study.session import summarize_run

    wrapper = tmp_path / "python"
    limit = 256 * 1024
    wrapper.write_text(
        f"#!{sys.executable}\n"
        "import os, resource, sys\n"
        "if 'federate' in sys.argv and sys.argv[sys.argv.index('federate') + 1] == 'recorder':\n"
        f"    resource.setrlimit(resource.RLIMIT_FSIZE, ({limit}, resource.RLIM_INFINITY))\n"
        "os.execv(sys.executable, [sys.executable, *sys.argv[1:]])\n"
    )
    wrapper.chmod(0o755)
    doc = toy_doc("60s")
    out = tmp_path / "out"
    t0 = time.monotonic()
    res = launch_doc(doc, out, python=str(wrapper))
    assert not res.ok and res.federate == "recorder", (res.reason, res.federate, res.stderr)
    assert "the file size limit (ulimit -f) was reached while writing run.mcap" in res.reason, res.reason
    assert time.monotonic() - t0 < 120
    log = out / "run.mcap"
    assert 0 < log.stat().st_size <= limit, log.stat().st_size
    times = [m.log_time_ns for m in iter_messages(log) if m.topic == "area1/f_hz"]
    assert len(times) > 10 and times == sorted(times), len(times)  # the chunks written before the failure read
    summary = summarize_run(res, parse_scenario(doc))  # (a summary can be made of what the log holds)
    assert summary["ok"] is False and "file size limit" in summary["failure"], summary


def _damaged_log(tmp_path: Path, how: str) -> tuple[Path, str]:
    """A log of 3+ chunks with its second chunk damaged ``how``; returns it and the words naming the chunk."""
    import random

    from mcap.reader import make_reader

    from federates.engine.messages import Setpoint
    from federates.recording.mcaplog import McapLog

    path = tmp_path / f"{how}.mcap"
    with McapLog(path, chunk_size=4096, flush_interval_s=None, compression="lz4") as log:
        log.register_model("a/pset", Setpoint)
        for k in range(2000):
            log.write("a/pset", k * 1_000_000, 0, Setpoint(p_pu=k / 2000))
    data = bytearray(path.read_bytes())
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 3
    second = chunks[1]
    rnd = random.Random(7)
    if how == "random-bytes":  # the compressed records overwritten, the chunk's framing intact
        for i in range(second.chunk_start_offset + 80, second.chunk_start_offset + 400):
            data[i] = rnd.randrange(256)
        words = f"chunk 2 of {len(chunks)} at byte {second.chunk_start_offset}"
    elif how == "interleaved":  # another writer's bytes where the index says the chunk starts
        other = bytes(rnd.randrange(256) for _ in range(64))
        data[second.chunk_start_offset : second.chunk_start_offset + 64] = other
        words = f"chunk 2 of {len(chunks)} at byte {second.chunk_start_offset}"
    else:  # "unfinalised": the writer died after the third chunk, the second is damaged
        for i in range(second.chunk_start_offset + 80, second.chunk_start_offset + 400):
            data[i] = rnd.randrange(256)
        data = data[: chunks[2].chunk_start_offset + chunks[2].chunk_length]
        words = "chunk 2 (ending at byte"
    path.write_bytes(bytes(data))
    return path, words


@pytest.mark.parametrize("how", ["random-bytes", "interleaved", "unfinalised"])
def test_a_damaged_chunk_is_named_by_every_reader(tmp_path: Path, cosim_cmd: list[str], how: str) -> None:
    log, words = _damaged_log(tmp_path, how)
    for cmd in (["inspect", str(log)], ["export", str(log), "--csv", str(tmp_path / "csv")],
                ["plot", str(log), "-o", str(tmp_path / "fig.png")], ["replay", str(log)]):
        got = subprocess.run([*cosim_cmd, *cmd], capture_output=True, text=True, timeout=60)
        assert got.returncode == 2, (cmd, got.stdout, got.stderr)
        assert got.stderr.count("\n") == 1 and words in got.stderr and "damaged" in got.stderr, (cmd, got.stderr)
        assert "Traceback" not in got.stderr
    assert not (tmp_path / "fig.png").exists()
