"""The recorder over real processes: exactly-once per channel, schema-valid, and crash-safe (issue 5).

Exactly-once is checked against what each federate says it published (toy.counter's ``published``) and the
known schedule of toy.area; crash safety by interrupting ``cosim run`` with SIGINT (file finalised, status
says so) and by SIGKILLing the recorder itself (file not finalised, but its complete chunks read back).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from conftest import launch_doc

from federates.engine.timing import MS
from federates.recording.mcaplog import iter_messages, read_messages, summarize, validate

pytestmark = pytest.mark.integration

WAIT_S = 60.0  # generous bound for a loaded CI machine; every wait below polls against a deadline


def _mixed_doc(stop: str) -> dict[str, Any]:
    """Counters of every flavour (lockstep, same-time, slower, next-event) and the two-area toy."""
    return {
        "name": "rec",
        "stop_time": stop,
        "timeout": "20s",
        "federates": {
            "a": {"kind": "toy.counter", "period": "1ms"},
            "b": {"kind": "toy.counter", "period": "1ms", "params": {"listen": ["a/count"]}},
            "c": {"kind": "toy.counter", "period": "1ms", "same_time": True, "params": {"listen": ["a/count"]}},
            "d": {"kind": "toy.counter", "period": "3ms", "params": {"listen": ["a/count", "b/count"]}},
            "e": {
                "kind": "toy.counter",
                "period": "1ms",
                "params": {"listen": ["d/count"], "interruptible": True, "request_every": "7ms"},
            },
            "area1": {
                "kind": "toy.area",
                "period": "10ms",
                "params": {"neighbour": "area2", "load_step_pu": 0.1, "load_step_at": "20ms", "ki_agc": 0.3},
            },
            "area2": {"kind": "toy.area", "period": "10ms", "params": {"neighbour": "area1", "ki_agc": 0.3}},
        },
    }


def _published(out: Path, name: str) -> int:
    return int(json.loads((out / f"{name}.seen.json").read_text())["published"])


def _metadata(path: Path) -> dict[str, dict[str, str]]:
    return {m.name: dict(m.data) for m in summarize(path).metadata}


def test_every_published_message_is_recorded_exactly_once_and_valid(tmp_path: Path) -> None:
    stop_ms = 60
    res = launch_doc(_mixed_doc(f"{stop_ms}ms"), tmp_path)
    assert res.ok, res.reason + str(res.stderr)
    log = tmp_path / "run.mcap"
    s = summarize(log)
    assert s.finalized
    counts = {c.topic: c.message_count for c in s.channels}
    for name in "abcde":
        assert counts[f"{name}/count"] == _published(tmp_path, name), name
        assert f"{name}/@msg" not in counts  # sends no targeted message: planned, never declared
    assert _published(tmp_path, "a") == 1 + stop_ms + 1  # init + grants 0..60 ms (the count is not vacuous)
    assert _published(tmp_path, "d") == 1 + stop_ms // 3 + 1
    for name in "abcd":  # lockstep: one frame while initialising and one per grant
        assert counts[f"{name}/@time"] == _published(tmp_path, name)
    grants = stop_ms // 10 + 1  # toy.area: delta at init, then f, delta and tie at every grant
    for area in ("area1", "area2"):
        assert counts[f"{area}/delta_rad"] == 1 + grants
        assert counts[f"{area}/f_hz"] == counts[f"{area}/p_tie_pu"] == grants
        assert counts[f"{area}/@time"] == 1 + grants
    # values in order, none duplicated or missing
    assert [m.data["value"] for m in iter_messages(log, ["a/count"])] == [-1.0, *map(float, range(stop_ms + 1))]
    assert validate(log) == []
    meta = _metadata(log)
    assert meta["end"]["status"] == "ok"
    assert {f"{name}/@msg" for name in "abcde"} <= set(meta["empty_channels"])
    # readers stream it, sorting one window at a time; iter_messages checks the claim
    assert meta["order"] == {"messages": "log_time windows", "window_ns": str(100 * MS)}
    assert int(meta["end"]["messages"]) == sum(n for t, n in counts.items() if not t.endswith("/@time"))
    assert json.loads(meta["scenario"]["resolved_json"])["federates"]["area1"]["period"] == 10 * MS


# ------------------------------------------------------------------------------------------------ crashes


def _long_scenario(tmp_path: Path) -> Path:
    """Runs for minutes unless stopped: the crash tests cut it short once the log has data."""
    doc = {
        "name": "longrun",
        "stop_time": "1000s",
        "timeout": "20s",
        "federates": {
            "a": {"kind": "toy.counter", "period": "1ms"},
            "b": {"kind": "toy.counter", "period": "1ms", "params": {"listen": ["a/count"]}},
        },
    }
    path = tmp_path / "longrun.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def _start_run(cosim_cmd: list[str], scenario: Path, out: Path) -> subprocess.Popen[bytes]:
    # own process group: SIGINT to the group is what Ctrl-C in a terminal does
    return subprocess.Popen(
        [*cosim_cmd, "run", str(scenario), "--out", str(out), "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )


def _wait_for_messages(path: Path, topic: str, at_least: int, proc: subprocess.Popen[bytes]) -> int:
    """Poll the growing log (read by streaming, as after a crash) until ``topic`` has messages."""
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()
        if path.exists():
            try:
                n = {c.topic: c.message_count for c in summarize(path).channels}.get(topic, 0)
            except ValueError:  # header not written yet
                n = 0
            if n >= at_least:
                return n
        time.sleep(0.05)  # polling a file that another process writes, bounded by the deadline
    raise AssertionError(f"{path} did not get {at_least} messages on {topic} within {WAIT_S} s")


def _finish(proc: subprocess.Popen[bytes]) -> tuple[int, str]:
    try:
        _, err = proc.communicate(timeout=WAIT_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        raise AssertionError("cosim run did not exit after the signal") from None
    return proc.returncode, err.decode()


def _assert_consecutive(path: Path, topic: str) -> list[float]:
    values = [m.data["value"] for m in iter_messages(path, [topic])]
    # an empty log is a valid prefix (a federate killed before its first recorder batch left)
    assert values == [-1.0, *map(float, range(len(values) - 1))][: len(values)], f"{topic}: gap or duplicate"
    return values


def test_sigint_to_cosim_run_finalises_the_log_with_everything(tmp_path: Path, cosim_cmd: list[str]) -> None:
    out = tmp_path / "out"
    proc = _start_run(cosim_cmd, _long_scenario(tmp_path), out)
    log = out / "run.mcap"
    _wait_for_messages(log, "a/count", 200, proc)
    os.killpg(proc.pid, signal.SIGINT)
    code, err = _finish(proc)
    assert code != 0, err
    s = summarize(log)
    assert s.finalized, "SIGINT must leave a finalised file (summary and index)"
    meta = _metadata(log)
    assert meta["end"]["status"] == "interrupted" or meta["end"]["status"].startswith("aborted"), meta["end"]
    counts = {c.topic: c.message_count for c in s.channels}
    assert int(meta["end"]["messages"]) == sum(n for t, n in counts.items() if not t.endswith("/@time"))
    assert validate(log) == []
    for name in "ab":
        values = _assert_consecutive(log, f"{name}/count")
        # everything up to the abort: every step the counter finished reached the file (its frame of the
        # step it was interrupted in may not have been sent)
        published = _published(out, name)
        assert published - 1 <= len(values) <= published, (name, published, len(values))


def _recorder_pid(out: Path) -> int | None:
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            args = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"federate" in args and b"recorder" in args and str(out).encode() in args:
            return int(entry.name)
    return None


def test_sigkill_of_the_recorder_leaves_a_readable_log(tmp_path: Path, cosim_cmd: list[str]) -> None:
    out = tmp_path / "out"
    proc = _start_run(cosim_cmd, _long_scenario(tmp_path), out)
    log = out / "run.mcap"
    _wait_for_messages(log, "a/count", 200, proc)
    pid = _recorder_pid(out)
    assert pid is not None, "recorder process not found"
    t_kill = time.monotonic()
    os.kill(pid, signal.SIGKILL)
    code, err = _finish(proc)
    assert code == 1 and "recorder" in err, err  # the run aborts naming the recorder
    assert time.monotonic() - t_kill < 10.0
    s = summarize(log)
    assert not s.finalized
    values = _assert_consecutive(log, "a/count")
    assert len(values) >= 200  # what was already on disk before the kill is still there
    assert {"run", "versions", "scenario"} <= set(_metadata(log))
    assert validate(log, require_finalized=False) == []
    assert len(read_messages(log, topics=["b/@time"])) >= 1


def test_a_recorded_run_beside_cpu_bound_work_finishes_with_every_message(tmp_path: Path) -> None:
    """A busy machine (a sweep, a build) must slow a recorded run down, not break it: here one process spins on
    every CPU. A recorder whose main thread entered the idle class before it had joined made such runs abort
    ("area1 disappeared from the bus") or crawl (bench/loaded_run.py)."""
    doc = _mixed_doc("100ms")
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(os.cpu_count() or 2)]
    try:
        res = launch_doc(doc, tmp_path)
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    assert res.ok, (res.reason, res.stderr)
    log = tmp_path / "run.mcap"
    assert _metadata(log)["end"]["status"] == "ok"
    counts = {c.topic: c.message_count for c in summarize(log).channels}
    for name in "abcde":
        assert counts[f"{name}/count"] == _published(tmp_path, name), (name, counts)


def test_killed_federate_the_survivors_frames_are_all_recorded(tmp_path: Path) -> None:
    doc = {
        "name": "crash",
        "stop_time": "60s",
        "timeout": "20s",
        "federates": {
            "a": {"kind": "toy.counter", "period": "1ms"},
            "b": {"kind": "toy.counter", "period": "1ms", "params": {"listen": ["a/count"], "crash_at": "150ms"}},
            "c": {"kind": "toy.counter", "period": "2ms", "params": {"listen": ["a/count"]}},
        },
    }
    res = launch_doc(doc, tmp_path, grace_s=3.0)
    assert not res.ok and res.federate == "b", (res.reason, res.federate)
    log = tmp_path / "run.mcap"
    assert summarize(log).finalized
    assert _metadata(log)["end"]["status"].startswith("aborted")
    assert validate(log) == []
    for name in "ac":  # the survivors: nothing lost, up to the step each was in when the run aborted
        values = _assert_consecutive(log, f"{name}/count")
        published = _published(tmp_path, name)
        assert published - 1 <= len(values) <= published, (name, published, len(values))
    # the killed one: a prefix of what it published (its unsent batch, <= 0.25 s of frames, died with it)
    b = _assert_consecutive(log, "b/count")
    assert len(b) <= 1 + 150


_NICE_CHILD = """
import os, threading
from federates.launch.runner import lower_priority
stop = threading.Event()
workers = [threading.Thread(target=stop.wait) for _ in range(3)]  # threads that exist before, like zenoh's
for w in workers:
    w.start()
lower_priority(7)
late = threading.Thread(target=stop.wait)  # created after: inherits it
late.start()
prio = {int(t): os.getpriority(os.PRIO_PROCESS, int(t)) for t in os.listdir("/proc/self/task")}
lower_priority(3)  # never raises the priority back
again = {int(t): os.getpriority(os.PRIO_PROCESS, int(t)) for t in os.listdir("/proc/self/task")}
stop.set()
print(len(prio), min(prio.values()), min(again.values()))
"""


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="per-thread nice values are Linux's")
def test_lower_priority_reaches_every_thread() -> None:
    """`nice` / `recorder_nice` lower every thread of a federate process, zenoh's included (per thread on Linux)."""
    root = Path(__file__).resolve().parents[2]
    base = os.getpriority(os.PRIO_PROCESS, 0)
    out = subprocess.run([sys.executable, "-c", _NICE_CHILD], capture_output=True, text=True, timeout=60,
                         env={**os.environ, "PYTHONPATH": str(root)}, check=True).stdout.split()
    threads, lowest, after = (int(x) for x in out)
    assert threads >= 5  # main + 3 + late
    assert lowest == max(7, base) and after == lowest


def test_a_shipped_scenario_declares_no_empty_channel(tmp_path: Path, cosim_cmd: list[str]) -> None:
    """two_area's areas send no targeted messages and drop no forged ones: their ``@msg`` and ``@security``
    channels are planned (ids kept) but not in the file; inspect names them, the readers read the rest."""
    scenario = Path(__file__).resolve().parents[2] / "scenarios" / "two_area.yaml"
    out = tmp_path / "run"
    run = subprocess.run([*cosim_cmd, "run", str(scenario), "--out", str(out), "--set", "stop_time=0.5s"],
                         capture_output=True, text=True, timeout=WAIT_S)  # fmt: skip
    assert run.returncode == 0, run.stderr
    log = out / "run.mcap"
    topics = {c.topic: c.message_count for c in summarize(log).channels}
    empty = {f"area{i}/{k}" for i in (1, 2) for k in ("@msg", "@security")}
    assert not empty & set(topics), topics
    assert all(n > 0 for n in topics.values()), topics
    assert {"area1/f_hz", "area2/@time"} <= set(topics)
    assert set(_metadata(log)["empty_channels"]) == empty
    assert validate(log) == []
    shown = subprocess.run([*cosim_cmd, "inspect", str(log)], capture_output=True, text=True, timeout=WAIT_S)
    assert shown.returncode == 0, shown.stderr
    assert "planned, no messages (not in the file): " + ", ".join(sorted(empty)) in shown.stdout
    exported = subprocess.run([*cosim_cmd, "export", str(log), "--csv", str(tmp_path / "csv")],
                              capture_output=True, text=True, timeout=WAIT_S)  # fmt: skip
    assert exported.returncode == 0, exported.stderr
    assert len(list((tmp_path / "csv").glob("*.csv"))) == len(topics)
    figure = tmp_path / "f.png"
    plotted = subprocess.run([*cosim_cmd, "plot", str(log), "-o", str(figure)],
                             capture_output=True, text=True, timeout=WAIT_S)  # fmt: skip
    assert plotted.returncode == 0, plotted.stderr
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    import federates

    frames = federates.open_log(log)
    assert set(frames.topics) == set(topics)  # the declared channels; the empty ones have no frame
    assert len(frames.frame("area1/f_hz")) == 51  # t = 0 .. 0.5 s every 10 ms, one row per step
