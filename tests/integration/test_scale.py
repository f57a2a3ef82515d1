"""Large federations on a small machine (issue 28): a start-up slower than the scenario's timeout, the launch's
zenoh router (``federates.launch.topology``), and 128 federates on 2 cores (``slow``).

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

from tests.conftest import launch_doc
from tests.integration.test_faults import EXIT_BOUND_S, cosim_run, started, toy_doc, wait_until, write_doc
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
        t0 = time.monotonic()
        os.kill(pids_of(out)["area2"], signal.SIGKILL)
        _, err = proc.communicate(timeout=60)
        took = time.monotonic() - t0
        assert proc.returncode == 1, err
        assert "federate 'area2' failed" in err and "killed by SIGKILL" in err, err
        assert took < EXIT_BOUND_S, (took, err)
        wait_until(lambda: group_gone(proc.pid), 5, "every child of the launch exited")


def _toy(stop: str) -> dict[str, Any]:
    doc = toy_doc(stop)
    doc["seed"] = 3
    return doc


def test_a_run_through_the_launchs_router_records_exactly_what_peers_record(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("COSIM_BUS_TOPOLOGY", "peer")
    peer = launch_doc(_toy("2s"), tmp_path / "peer")
    monkeypatch.setenv("COSIM_BUS_TOPOLOGY", "router")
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


@pytest.mark.parametrize("victim", ["area2", "router"])
def test_a_death_in_a_run_through_the_router_is_named_and_every_process_ends(
    tmp_path: Path, cosim_cmd: list[str], victim: str
) -> None:
    out = tmp_path / "out"
    env = {**os.environ, "COSIM_BUS_TOPOLOGY": "router"}
    with cosim_run(cosim_cmd, str(write_doc(tmp_path, toy_doc())), "--out", str(out), env=env) as proc:
        wait_until(started(out), 60, "the run started")
        pid = _router_pid(out) if victim == "router" else pids_of(out)[victim]
        t0 = time.monotonic()
        os.kill(pid, signal.SIGKILL)
        _, err = proc.communicate(timeout=60)
        took = time.monotonic() - t0
        assert proc.returncode == 1, err
        assert f"federate '{victim}' failed" in err, err
        assert took < EXIT_BOUND_S, (took, err)
        wait_until(lambda: group_gone(proc.pid), 5, "every child of the launch exited")


def test_sigint_to_a_run_through_the_router_still_finalises_the_log(tmp_path: Path, cosim_cmd: list[str]) -> None:
    """The router ignores the interrupt that reaches the whole group: the abort and the recorder's last batches
    travel through it, and the launch stops it last."""
    out = tmp_path / "out"
    env = {**os.environ, "COSIM_BUS_TOPOLOGY": os.environ.get("TOPO", "router")}
    with cosim_run(cosim_cmd, str(write_doc(tmp_path, toy_doc())), "--out", str(out), env=env) as proc:
        wait_until(started(out), 60, "the run started")
        os.killpg(proc.pid, signal.SIGINT)  # (as Ctrl-C in a terminal: every process of the group)
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 130, err
        wait_until(lambda: group_gone(proc.pid), 5, "every child of the launch exited")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ok"] is False and summary["interrupted"] is True, summary
    from federates.recording.mcaplog import summarize

    end = {m.name: m.data for m in summarize(out / "run.mcap").metadata}["end"]
    assert end["status"].startswith("interrupted"), end


@pytest.mark.slow
def test_128_federates_on_two_cores_run_to_completion() -> None:
    """The lockstep benchmark's federation of issue 28 (1 hub + 127 agents, 200 steps): it aborted at start-up
    in peer mode; through the router (the default from 32 participants) it completes."""
    with tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.run([sys.executable, "bench/lockstep.py", "--federates", "128", "--steps", "200", "--json"],
                              capture_output=True, text=True, timeout=1200, cwd=Path(__file__).resolve().parents[2],
                              env={**os.environ, "TMPDIR": tmp})
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["federates"] == 128 and result["steps_per_s"] > 0, result
