"""``kind: helics`` against a separate HELICS federate process (tests/helics_peer.py, helics only): values cross
both ways at the lag docs/interop.md states, runs are deterministic, and a dead HELICS side is named and aborts
the run."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from tests.process_helpers import content, pids_of

pytest.importorskip("helics")

PEER = Path(__file__).resolve().parents[1] / "helics_peer.py"
EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "helics" / "helics_bridge.yaml"
H = 10_000_000  # every federate's period, ns


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _start(cosim_cmd: list[str], folder: Path, *peer_args: str) -> tuple[subprocess.Popen[str], subprocess.Popen[str]]:
    folder.mkdir(parents=True, exist_ok=True)
    port = _free_port()  # (the README's example, on a port of its own)
    run = subprocess.Popen([*cosim_cmd, "run", str(EXAMPLE), "--out", str(folder / "out"), "-q", "--set",
                            f"federates.bridge.params.broker_address=127.0.0.1:{port}"], text=True,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    peer = subprocess.Popen([sys.executable, str(PEER), "--broker", f"127.0.0.1:{port}", "--period", "0.01",
                             "--stop", "1", "--out", str(folder / "peer.json"), *peer_args], text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    return run, peer


def _run(cosim_cmd: list[str], folder: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    run, peer = _start(cosim_cmd, folder)
    _, err = run.communicate(timeout=120)
    peer_out, _ = peer.communicate(timeout=60)
    assert run.returncode == 0, err
    assert peer.returncode == 0, peer_out
    seen = json.loads((folder / "out" / "counter.seen.json").read_text())
    return json.loads((folder / "peer.json").read_text()), seen


@pytest.mark.integration
def test_values_cross_both_ways_at_two_periods_and_runs_repeat(tmp_path: Path, cosim_cmd: list[str]) -> None:
    peer, counter = _run(cosim_cmd, tmp_path / "a")
    # HELICS -> cosim: the peer publishes x = t in ms at each t; the counter, at its grant at t, sees the bridge's
    # value published at t - h, which is the peer's x of t - 2h
    seen = [(t, key, vt, v) for t, key, vt, v in counter["seen"] if key == "bridge/x"]
    assert len(seen) == 100
    for t, _, vt, v in seen:
        assert vt == t - H
        assert v == (max(t - 2 * H, 0)) / 1e6, t  # (at t = h: the bridge's value at 0, the default-free first x)
    # cosim -> HELICS: the counter publishes count = n at t = n h (-1 before the first step); the peer, at its
    # grant at t, sees the count the bridge forwarded at t - h, which the counter published at t - 2h
    values = dict((t, v) for t, v in peer["seen"])
    assert values[0] == -99.0  # (the input's default: nothing crossed yet)
    assert values[H] == -1.0
    for t in range(2 * H, 1_000_000_001, H):
        assert values[t] == (t - 2 * H) // H, t
    # deterministic: a second run records the same content
    _run(cosim_cmd, tmp_path / "b")
    assert content(tmp_path / "a" / "out" / "run.mcap") == content(tmp_path / "b" / "out" / "run.mcap")


@pytest.mark.integration
def test_a_dead_helics_side_is_named_and_aborts_the_run(tmp_path: Path, cosim_cmd: list[str]) -> None:
    run, peer = _start(cosim_cmd, tmp_path, "--die-at", "0.3")
    peer.communicate(timeout=60)
    died = time.monotonic()
    assert peer.returncode == -9
    _, err = run.communicate(timeout=60)
    took = time.monotonic() - died
    assert run.returncode == 1
    # named by its HELICS name, from its core's refused port (not HELICS's heartbeat: "lost comms with <id>")
    assert "federate 'bridge' failed" in err, err
    assert "the HELICS side lost federate 'peer' during the time request for t=0.31 s: its process is gone" in err
    assert "refuses connections" in err and "subscribes to HELICS peer/x" in err
    # every process of the run is gone, the broker the bridge started included
    assert not pids_of(tmp_path / "out")
    assert not _brokers_on(tmp_path / "out")
    # the abort takes ~0.2 s and the run's exit (figure and summary included) ~1-3 s under load
    # (bench/RESULTS_faults.md); the bound is generous for a loaded machine and far below HELICS's own
    # detection plus the 20 s timeout
    assert took < 15.0, took


def _brokers_on(out: Path) -> list[int]:
    """helics_broker processes whose output goes to the run's broker log."""
    log = str((out / "bridge.helics_broker.log").resolve())
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if os.readlink(entry / "fd" / "1") == log:
                    found.append(int(entry.name))
            except OSError:
                continue
    return found


@pytest.mark.integration
def test_a_helics_side_that_never_comes_is_named_within_the_timeout(tmp_path: Path, cosim_cmd: list[str]) -> None:
    proc = subprocess.run([*cosim_cmd, "run", str(EXAMPLE), "--out", str(tmp_path / "out"), "-q", "--set",
                           f"federates.bridge.params.broker_address=127.0.0.1:{_free_port()}", "--set", "timeout=3s"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1
    assert proc.stderr.startswith("error: federate 'bridge' failed"), proc.stderr
    assert "the HELICS side did not answer entering executing mode (is every HELICS federate started?) within " \
           "2.4 s" in proc.stderr


@pytest.mark.integration
def test_the_bridge_joins_an_external_broker(tmp_path: Path, cosim_cmd: list[str]) -> None:
    from federates.apps.helics_bridge import broker_command

    cmd = broker_command()
    assert cmd is not None
    port = _free_port()
    broker = subprocess.Popen([*cmd, "--core_type=tcp", "--federates=2", f"--port={port}", "--loglevel=warning"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        peer = subprocess.Popen([sys.executable, str(PEER), "--broker", f"127.0.0.1:{port}", "--stop", "0.5",
                                 "--out", str(tmp_path / "peer.json")], stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
        run = subprocess.run([*cosim_cmd, "run", str(EXAMPLE), "--out", str(tmp_path / "out"), "-q",
                              "--set", "federates.bridge.params.broker=external", "--set", "stop_time=500ms",
                              "--set", f"federates.bridge.params.broker_address=127.0.0.1:{port}"],
                             capture_output=True, text=True, timeout=120)
        assert run.returncode == 0, run.stderr
        peer_out, _ = peer.communicate(timeout=60)
        assert peer.returncode == 0, peer_out
        assert not (tmp_path / "out" / "bridge.helics_broker.log").exists()  # (it started none)
        seen = dict((t, v) for t, v in json.loads((tmp_path / "peer.json").read_text())["seen"])
        assert seen[500_000_000] == 48.0  # (the count of 2 periods before)
        assert broker.wait(timeout=30) == 0  # (every federate left: the broker ends by itself)
    finally:
        if broker.poll() is None:
            broker.kill()
            broker.wait(timeout=10)


def _run_doc(cosim_cmd: list[str], folder: Path, doc: dict[str, Any], port: int, name: str) -> tuple[int, str]:
    """Run scenario ``doc`` (written as ``<folder>/<name>.yaml``, output ``<folder>/<name>``) beside a HELICS peer
    on the broker port ``port``; the run's exit code and stderr. The peer is stopped if the run failed."""
    import yaml

    (folder / f"{name}.yaml").write_text(yaml.safe_dump(doc))
    run = subprocess.Popen([*cosim_cmd, "run", str(folder / f"{name}.yaml"), "--out", str(folder / name), "-q"],
                           text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=folder)
    peer = subprocess.Popen([sys.executable, str(PEER), "--broker", f"127.0.0.1:{port}", "--period", "0.01",
                             "--stop", "1", "--out", str(folder / f"{name}.peer.json")], text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    _, err = run.communicate(timeout=120)
    if run.returncode != 0:
        peer.kill()
    peer_out, _ = peer.communicate(timeout=60)
    assert run.returncode != 0 or peer.returncode == 0, peer_out
    return run.returncode, err


METER = '''
from federates import App, BusMeasurement, Federate, Grant, NoParams


class Meter(App):
    """Publishes a BusMeasurement with v_pu = its time in ms."""

    Params = NoParams

    def setup(self, fed: Federate) -> None:
        self.out = fed.publish("bus", BusMeasurement, description="a bus")

    def step(self, fed: Federate, grant: Grant) -> None:
        self.out.publish(BusMeasurement(f_hz=60.0, v_pu=grant.time / 1e6))
'''


@pytest.mark.integration
def test_one_field_of_a_structured_message_crosses_to_helics(tmp_path: Path, cosim_cmd: list[str]) -> None:
    """``to_helics: {cosim/count: {key: meter/bus, field: v_pu}}``: the HELICS side gets that field of a
    BusMeasurement (a grid's measurements are such messages), at the same two periods' lag."""
    import yaml

    doc = yaml.safe_load(EXAMPLE.read_text())
    port = _free_port()
    doc["federates"]["meter"] = {"kind": "meter:Meter", "period": "10ms"}
    bridge = doc["federates"]["bridge"]["params"]
    bridge["broker_address"] = f"127.0.0.1:{port}"
    bridge["to_helics"] = {"cosim/count": {"key": "meter/bus", "field": "v_pu"}}
    (tmp_path / "meter.py").write_text(METER)
    code, err = _run_doc(cosim_cmd, tmp_path, doc, port, "ok")
    assert code == 0, err
    values = dict((t, v) for t, v in json.loads((tmp_path / "ok.peer.json").read_text())["seen"])
    for t in range(2 * H, 1_000_000_001, H):
        assert values[t] == (t - 2 * H) / 1e6, t
    # a field the message does not have: the bridge fails naming the key and the fields it has
    bridge["to_helics"] = {"cosim/count": {"key": "meter/bus", "field": "p_pu"}}
    code, err = _run_doc(cosim_cmd, tmp_path, doc, port, "bad")
    assert code == 1
    assert "meter/bus has no number field 'p_pu' (its fields: f_hz (float), v_pu (float))" in err, err


@pytest.mark.integration
def test_a_helics_value_is_published_as_the_message_a_grid_input_takes(tmp_path: Path, cosim_cmd: list[str]) -> None:
    """``from_helics: {x: {key: peer/x, type: Setpoint}}``: the bridge publishes a `Setpoint` (what a GFM's
    ``pset_key`` subscribes to), recorded with its schema and p_pu = the HELICS value."""
    import yaml

    from federates.recording.mcaplog import iter_messages, summarize

    doc = yaml.safe_load(EXAMPLE.read_text())
    port = _free_port()
    bridge = doc["federates"]["bridge"]["params"]
    bridge["broker_address"] = f"127.0.0.1:{port}"
    bridge["from_helics"] = {"x": {"key": "peer/x", "type": "Setpoint"}}
    doc["federates"]["counter"]["params"] = {}  # (it would subscribe to bridge/x as a Scalar)
    code, err = _run_doc(cosim_cmd, tmp_path, doc, port, "out")
    assert code == 0, err
    log = tmp_path / "out" / "run.mcap"
    (channel,) = [c for c in summarize(log).channels if c.topic == "bridge/x"]
    assert channel.schema_name == "Setpoint"
    values = {m.log_time_ns: m.data for m in iter_messages(log, ["bridge/x"])}
    assert values[50 * H] == {"p_pu": 49 * H / 1e6}  # (the peer's x of one period before)
