"""Large federations on a small machine: a start-up slower than the scenario's timeout, the launch's zenoh router
(``federates.launch.topology``), faults in a federation of 40 (64 and 128 federates on 2 cores: ``slow``).

The promises: a federate that is slow to start delays the join instead of failing it, yet a federate that dies
meanwhile is still named within the fault bounds; through the router the run records exactly what peers
record, and a death (of a federate or of the router) is named and every process ends.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import pytest

from federates.bus.zenoh_transport import ENV_LEASE
from federates.launch.topology import ENV_TOPOLOGY, ROUTER_FROM
from tests.conftest import launch_doc
from tests.integration.test_faults import (
    EXIT_BOUND_S,
    cosim_run,
    kill_and_expect_named,
    started,
    toy_doc,
    wait_until,
    write_doc,
)
from tests.process_helpers import content, group_gone, pids_of

pytestmark = pytest.mark.integration

#: a federate whose model takes this long to load, against a scenario timeout of 2 s
SLOW_START_S = 6.0

SLOW = f'''
import time

from pydantic import BaseModel

from federates import App, Federate, Grant, Scalar


class Params(BaseModel):
    pass


class Slow(App):
    """A federate whose model takes {SLOW_START_S} s to load (the fault injected: a start-up that is slower than
    the scenario's timeout, as on a machine starting 128 processes)."""

    Params = Params

    def setup(self, fed: Federate) -> None:
        time.sleep({SLOW_START_S})  # (the slow load itself, not synchronisation)
        self.out = fed.publish("x", Scalar)

    def step(self, fed: Federate, grant: Grant) -> None:
        self.out.publish(Scalar(value=1.0))
'''


def _slow_doc(tmp_path: Path, stop: str) -> Path:
    (tmp_path / "slow.py").write_text(SLOW)
    doc = toy_doc(stop, slow={"kind": "slow:Slow", "period": "10ms"})
    doc["timeout"] = "2s"
    return write_doc(tmp_path, doc)


def test_a_federate_slower_to_start_than_the_timeout_delays_the_join_instead_of_failing_it(
    tmp_path: Path, cosim_cmd: list[str]
) -> None:
    """The others registered seconds before it and wait for the plan beyond the scenario's 2 s timeout (the
    join bound grows with the federation: ``join_timeout_s``)."""
    path = _slow_doc(tmp_path, "1s")
    out = tmp_path / "out"
    t0 = time.monotonic()
    proc = subprocess.run([*cosim_cmd, "run", str(path), "--out", str(out), "-q"], capture_output=True, text=True,
                          timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert time.monotonic() - t0 > SLOW_START_S  # (the slow start happened: not a null test)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ok"] is True, summary


def test_a_federate_killed_while_the_others_wait_for_a_slow_one_is_named_at_once(
    tmp_path: Path, cosim_cmd: list[str]
) -> None:
    """The longer join bound does not delay naming a dead federate: ``cosim run`` sees its exit."""
    path = _slow_doc(tmp_path, "600s")
    out = tmp_path / "out"
    with cosim_run(cosim_cmd, str(path), "--out", str(out)) as proc:
        wait_until(lambda: {"area2", "slow"} <= set(pids_of(out)), 60, "area2's and slow's processes started")
        kill_and_expect_named(proc, out, "area2")


def _toy(stop: str) -> dict[str, Any]:
    doc = toy_doc(stop)
    doc["seed"] = 3
    return doc


def test_a_run_through_the_launchs_router_records_exactly_what_peers_record(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(ENV_TOPOLOGY, "peer")
    peer = launch_doc(_toy("2s"), tmp_path / "peer")
    monkeypatch.setenv(ENV_TOPOLOGY, "router")
    routed = launch_doc(_toy("2s"), tmp_path / "router")
    assert peer.ok and routed.ok, (peer.reason, routed.reason, routed.stderr)
    assert "router" not in peer.exit_codes
    assert routed.exit_codes["router"] == 0, routed.stderr  # (stopped last, cleanly)
    a, b = content(tmp_path / "peer" / "run.mcap"), content(tmp_path / "router" / "run.mcap")
    assert len(a["area1/f_hz"]) > 100
    assert a == b


def _router_pid(out: Path) -> int:
    """The launch's router: the process serving the endpoint the run's coordinator connects to."""
    coord = pids_of(out)["coordinator"]
    argv = Path(f"/proc/{coord}/cmdline").read_bytes().decode().split("\0")
    endpoint = argv[argv.index("--connect") + 1]
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                args = (entry / "cmdline").read_bytes().decode(errors="replace").split("\0")
            except OSError:
                continue
            if "router" in args and endpoint in args:
                return int(entry.name)
    raise AssertionError(f"no router process serves {endpoint}")


def _gone(pid: int) -> bool:
    """The process has ended (no /proc entry, or a zombie waiting for its parent)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat.rpartition(")")[2].split()[:1] == ["Z"]


def _env(topology: str | None) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != ENV_TOPOLOGY}
    return {**env, ENV_TOPOLOGY: topology} if topology else env


@pytest.mark.parametrize("victim", ["area2", "router"])
def test_a_death_in_a_run_through_the_router_is_named_and_every_process_ends(
    tmp_path: Path, cosim_cmd: list[str], victim: str
) -> None:
    out = tmp_path / "out"
    with cosim_run(cosim_cmd, str(write_doc(tmp_path, toy_doc())), "--out", str(out), env=_env("router")) as proc:
        wait_until(started(out), 60, "the run started")
        router = _router_pid(out)
        pid = router if victim == "router" else pids_of(out)[victim]
        t0 = time.monotonic()
        os.kill(pid, signal.SIGKILL)
        _, err = proc.communicate(timeout=60)
        took = time.monotonic() - t0
        assert proc.returncode == 1, err
        assert f"federate '{victim}' failed" in err, err
        assert took < EXIT_BOUND_S, (took, err)
        wait_until(lambda: group_gone(proc.pid), 5, "every child of the launch exited")
        assert _gone(router)


def _interrupted(out: Path) -> None:
    """summary.json of this run says interrupted, and the log was finalised saying so."""
    from federates.recording.mcaplog import summarize

    summary = json.loads((out / "summary.json").read_text())
    assert summary["ok"] is False and summary["interrupted"] is True, summary
    end = {m.name: m.data for m in summarize(out / "run.mcap").metadata}["end"]
    # (the recorder's own SIGINT or the coordinator's abort for the interrupt, whichever reached it first)
    assert end["status"].startswith("interrupted") or end["status"].endswith("interrupted (SIGINT/SIGTERM)"), end


@pytest.mark.parametrize("how", ["sigint-to-the-group", "sigterm-to-cosim-run"])
def test_a_signal_to_a_run_through_the_router_still_finalises_the_log(
    tmp_path: Path, cosim_cmd: list[str], how: str
) -> None:
    """Ctrl-C reaches every process of the group: the router ignores it (the abort and the recorder's last
    batches travel through it) and the launch stops it last; SIGTERM reaches ``cosim run`` alone."""
    out = tmp_path / "out"
    with cosim_run(cosim_cmd, str(write_doc(tmp_path, toy_doc())), "--out", str(out), env=_env("router")) as proc:
        wait_until(started(out), 60, "the run started")
        router = _router_pid(out)
        if how == "sigint-to-the-group":
            os.killpg(proc.pid, signal.SIGINT)  # (as Ctrl-C in a terminal)
        else:
            os.kill(proc.pid, signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 130, err
        wait_until(lambda: group_gone(proc.pid), 5, "every child of the launch exited")
        assert _gone(router)
    _interrupted(out)


def test_a_sigkilled_launch_leaves_no_router(tmp_path: Path, cosim_cmd: list[str]) -> None:
    """``cosim run`` cannot stop anything when SIGKILLed: the router exits by itself when its stdin (a pipe from
    the launch) closes, and the federates abort on the coordinator's lost token."""
    out = tmp_path / "out"
    with cosim_run(cosim_cmd, str(write_doc(tmp_path, toy_doc())), "--out", str(out), env=_env("router")) as proc:
        wait_until(started(out), 60, "the run started")
        router = _router_pid(out)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        wait_until(lambda: _gone(router), EXIT_BOUND_S, "the router of the killed launch exited")
        wait_until(lambda: group_gone(proc.pid), 15, "every child of the killed launch exited")


#: federates of the default suite's large federation: with the recorder over `ROUTER_FROM` participants, so
#: that ``auto`` goes through the router
LARGE = 40


def _lockstep_doc(n: int, stop: str) -> dict[str, Any]:
    """The lockstep benchmark's federation (bench/lockstep.py: 1 hub + n-1 agents) at 10 ms, recorded."""
    agents = [f"agent{i}" for i in range(1, n)]
    return {
        "name": "large",
        "stop_time": stop,
        "federates": {
            "hub": {"kind": "bench.hub", "period": "10ms", "params": {"agents": agents}},
            **{a: {"kind": "bench.agent", "period": "10ms"} for a in agents},
        },
    }


def test_a_federation_of_40_goes_through_the_router_by_itself_and_completes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv(ENV_TOPOLOGY, raising=False)
    assert LARGE + 1 >= ROUTER_FROM
    res = launch_doc(_lockstep_doc(LARGE, "1s"), tmp_path / "out")
    assert res.ok, (res.reason, {n: e[-300:] for n, e in res.stderr.items()})
    assert res.exit_codes["router"] == 0, res.exit_codes  # (the auto topology chose it; stopped last, cleanly)
    assert set(res.exit_codes) == {"hub", *(f"agent{i}" for i in range(1, LARGE)), "recorder", "coordinator",
                                   "router"}
    summary = content(tmp_path / "out" / "run.mcap")
    assert len(summary["hub/@time"]) == 1 + 101  # (the initialisation frame, the grants 0, 10 ms, ..., 1 s)


def _large_fault(tmp_path: Path, cosim_cmd: list[str], n: int, fault: str) -> float:
    """Inject ``fault`` into a run of the lockstep federation of ``n`` (through the router); check that it is
    named, that this run's summary says so, and that every process ends, the router included; returns the
    time from the fault to ``cosim run``'s exit, s."""
    out = tmp_path / "out"
    doc = _lockstep_doc(n, "600s")
    with cosim_run(cosim_cmd, str(write_doc(tmp_path, doc)), "--out", str(out), env=_env(None)) as proc:
        wait_until(started(out), 60 + 3 * n, "the run started")
        wait_until(lambda: len(pids_of(out)) == n + 2, 30, "every federate's process is listed")
        router = _router_pid(out)
        t0 = time.monotonic()
        if fault == "fed-kill":
            os.kill(pids_of(out)["agent7"], signal.SIGKILL)
        else:
            os.kill(proc.pid, signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
        took = time.monotonic() - t0
        if fault == "fed-kill":
            assert proc.returncode == 1, err
            report = err[err.index("error: "):] if "error: " in err else err
            assert report.startswith("error: federate 'agent7' failed"), err[:2000]
            assert len(report.splitlines()) <= 12, err  # (the culprit and a short summary, not every federate's)
        else:
            assert proc.returncode == 130, err
        wait_until(lambda: group_gone(proc.pid), 30, "every child of the launch exited")
        assert _gone(router)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ok"] is False, summary
    if fault != "fed-kill":
        _interrupted(out)
    return took


def test_sigterm_to_a_run_of_40_gives_this_runs_summary_and_leaves_no_router(
    tmp_path: Path, cosim_cmd: list[str]
) -> None:
    took = _large_fault(tmp_path, cosim_cmd, LARGE, "sigterm")
    assert took < EXIT_BOUND_S, took


@pytest.mark.slow
@pytest.mark.parametrize("fault", ["fed-kill", "sigterm"])
def test_a_fault_in_a_federation_of_64_is_named_and_leaves_no_router(
    tmp_path: Path, cosim_cmd: list[str], fault: str
) -> None:
    took = _large_fault(tmp_path, cosim_cmd, 64, fault)
    assert took < EXIT_BOUND_S, took


def _crash(tmp_path: Path, n: int, how: str) -> tuple[Any, float]:
    """A federation of ``n`` counters (through the router) in which ``c7`` SIGKILLs or SIGSTOPs itself at 1 s of
    simulated time; returns the launch's result and the time from the crash to the failure being found, s."""
    from federates.launch.runner import launch
    from federates.scenario import parse_scenario

    feds = {f"c{i}": {"kind": "toy.counter", "period": "10ms", "params": {"log": False}} for i in range(n)}
    feds["c7"]["params"].update(crash_at="1s", crash_how=how)
    doc = {"name": "large-crash", "stop_time": "600s", "federates": feds}
    res = launch(parse_scenario(doc), doc, tmp_path, grace_s=3.0)
    assert not res.ok and res.federate == "c7", (res.reason, res.federate)
    assert res.exit_codes["router"] == 0, res.exit_codes  # (the router was stopped last, cleanly: none is left)
    assert all(code != 0 for n, code in res.exit_codes.items() if n != "router"), res.exit_codes
    crashed = int((tmp_path / "c7.crash").read_text())
    return res, (res.end_wall_ns - crashed) / 1e9


def test_a_federate_killed_in_a_federation_of_40_is_named_within_two_seconds(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The lease grew with the federation (`lease_ms`), but a death closes the process's links: its token
    vanishes at once, and ``cosim run`` sees the exit."""
    from federates.launch.runner import describe_failure

    monkeypatch.delenv(ENV_TOPOLOGY, raising=False)
    monkeypatch.delenv(ENV_LEASE, raising=False)
    res, named = _crash(tmp_path, LARGE, "kill")
    assert named < 2.0, named
    report = describe_failure(res)  # (what cosim run prints: the culprit and its last words, not everyone's)
    # (the culprit, its last error line and where its whole output is)
    assert report.startswith("federate 'c7' failed") and len(report.splitlines()) <= 3, report


@pytest.mark.slow
@pytest.mark.parametrize("how", ["kill", "stop"])
def test_a_federate_killed_or_stopped_in_a_federation_of_64_is_named_within_its_bound(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, how: str
) -> None:
    """Within 2 s either way, though the launch raised the lease to 5 s (`lease_ms`): a death closes the
    process's links, and the launcher finds a stopped process in its state."""
    monkeypatch.delenv(ENV_TOPOLOGY, raising=False)
    monkeypatch.delenv(ENV_LEASE, raising=False)
    res, named = _crash(tmp_path, 64, how)
    assert named < 2.0, named
    if how == "stop":
        assert "c7's process is stopped" in res.reason, res.reason


@pytest.mark.slow
def test_128_federates_on_two_cores_run_to_completion() -> None:
    """The lockstep benchmark's federation of issue 28 (1 hub + 127 agents, 200 steps): it aborted at start-up
    (a live federate starved past the 1.5 s lease was taken for dead); with the lease grown with the processes
    per CPU (`lease_ms`) and through the router it completes."""
    with tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.run([sys.executable, "bench/lockstep.py", "--federates", "128", "--steps", "200", "--json"],
                              capture_output=True, text=True, timeout=1200, cwd=Path(__file__).resolve().parents[2],
                              env={**_env(None), "TMPDIR": tmp})
        left = [p for p in Path(tmp).iterdir() if p.name.startswith("cosim-")]
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["federates"] == 128 and result["steps_per_s"] > 0, result
    assert left == [], left  # (the launch's unix-socket folder, the router's socket in it, removed)
