"""``kind: exec``: a program that speaks the wire protocol joins a run (issue 29, items 2 and 6).

The conformance federate, examples/wire_federate.py, is written against zenoh-python and docs/protocol.md
only (it imports no `federates`). It joins two built-in toy areas and a built-in counter, is granted in lockstep
and must receive exactly what the delivery rule says, checked against the recorded log; the counter must see
the values it publishes by the same rule. A version mismatch is refused naming both versions; a death is named
within the usual bound with its stderr kept.
"""

from __future__ import annotations

import ast
import json
import subprocess
import time
from pathlib import Path
from typing import Any

import pytest
from conftest import launch_doc

from federates.engine.protocol import PROTOCOL_VERSION
from federates.engine.timing import MS
from federates.recording.mcaplog import iter_messages

pytestmark = pytest.mark.integration

DATA = Path(__file__).resolve().parents[2] / "examples"
SCRIPT = DATA / "wire_federate.py"
STOP_MS = 1000
PERIOD_MS = 10


def probe_doc(config: dict[str, Any], stop_ms: int = STOP_MS) -> dict[str, Any]:
    return {
        "name": "probe_demo",
        "stop_time": f"{stop_ms}ms",
        "timeout": "20s",
        "federates": {
            "area1": {"kind": "toy.area", "period": f"{PERIOD_MS}ms",
                      "params": {"neighbour": "area2", "load_step_pu": 0.1, "load_step_at": "200ms"}},
            "area2": {"kind": "toy.area", "period": f"{PERIOD_MS}ms", "params": {"neighbour": "area1"}},
            "probe": {"kind": "exec", "period": f"{PERIOD_MS}ms",
                      "params": {"command": ["{python}", SCRIPT.name], "cwd": str(DATA), "config": config}},
            "counter": {"kind": "toy.counter", "period": f"{PERIOD_MS}ms", "params": {"listen": ["probe/echo"]}},
        },
    }


def test_the_conformance_federate_imports_only_zenoh_and_the_standard_library() -> None:
    tree = ast.parse(SCRIPT.read_text(encoding="utf-8"))
    mods = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    mods |= {(n.module or "").split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert "federates" not in mods and "zenoh" in mods, mods


def test_a_zenoh_only_federate_is_granted_in_lockstep_and_sees_what_the_rule_says(tmp_path: Path) -> None:
    res = launch_doc(probe_doc({"listen": ["area1/f_hz"], "gain": 2.0}), tmp_path)
    assert res.ok, (res.reason, res.stderr)
    got = json.loads((tmp_path / "probe.seen.json").read_text())
    step = PERIOD_MS * MS
    assert got["grants"] == list(range(0, STOP_MS * MS + 1, step))
    # the rule: a value published at t is visible at the first grant g > t, exactly once, in order
    rec = [(m.log_time_ns, m.data["value"]) for m in iter_messages(tmp_path / "run.mcap", ["area1/f_hz"])]
    assert len(rec) == STOP_MS // PERIOD_MS + 1
    want = [[t + step, "area1/f_hz", t, v] for t, v in rec if t + step <= STOP_MS * MS]
    assert got["seen"] == want
    # what it published is recorded (0 while initialising, then gain x the last value it saw) ...
    echo = [(m.log_time_ns, m.data["value"]) for m in iter_messages(tmp_path / "run.mcap", ["probe/echo"])]
    last = {g: v for g, _, _, v in got["seen"]}
    assert echo == [(0, 0.0), *((g, 2.0 * last.get(g, 0.0)) for g in got["grants"])]
    # ... and reaches a built-in subscriber by the same rule (the initial value, stamped -1, at grant 0)
    counter = json.loads((tmp_path / "counter.seen.json").read_text())["seen"]
    assert counter == [[0, "probe/echo", -1, 0.0]] + [[g + step, "probe/echo", g, v] for g, v in echo[1:]
                                                       if g + step <= STOP_MS * MS]


def test_a_protocol_version_mismatch_is_refused_naming_both_versions(tmp_path: Path) -> None:
    t0 = time.monotonic()
    res = launch_doc(probe_doc({"listen": ["area1/f_hz"], "proto": PROTOCOL_VERSION + 1}), tmp_path, grace_s=5.0)
    assert not res.ok and res.federate == "probe", (res.reason, res.stderr)
    assert f"version {PROTOCOL_VERSION + 1}" in res.reason and f"version {PROTOCOL_VERSION}" in res.reason
    assert "refused by the coordinator" in res.stderr.get("probe", ""), res.stderr
    assert time.monotonic() - t0 < 30  # refused at the join, not after a join timeout


def test_a_dying_exec_federate_is_named_within_two_seconds_with_its_stderr(tmp_path: Path) -> None:
    res = launch_doc(probe_doc({"listen": ["area1/f_hz"], "exit_at": 300 * MS}, stop_ms=60_000), tmp_path,
                     grace_s=3.0)
    assert not res.ok and res.federate == "probe", (res.reason, res.stderr)
    assert "disappeared" in res.reason
    crashed = int((tmp_path / "probe.crash").read_text())
    assert res.end_wall_ns - crashed < 2_000_000_000, (res.end_wall_ns - crashed) / 1e9
    assert res.exit_codes["probe"] == 3
    assert "exiting on purpose" in res.stderr["probe"]


def test_an_exec_command_that_cannot_be_found_is_one_line_and_exit_2(tmp_path: Path, cosim_cmd: list[str]) -> None:
    doc = probe_doc({})
    doc["federates"]["probe"]["params"] = {"command": ["no-such-program-cosim", "--x"]}
    path = tmp_path / "s.yaml"
    path.write_text(json.dumps(doc))
    for verb in (["validate", str(path)], ["run", str(path), "--out", str(tmp_path / "out")]):
        proc = subprocess.run([*cosim_cmd, *verb], capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2, proc.stderr
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and "'no-such-program-cosim' is not on PATH" in lines[0], proc.stderr
    assert not (tmp_path / "out").exists()


def test_an_exec_program_that_fails_at_start_is_named_without_the_join_timeout(tmp_path: Path) -> None:
    doc = probe_doc({})
    doc["federates"]["probe"]["params"] = {
        "command": ["{python}", "-c", "import sys; print('probe: no model file', file=sys.stderr); sys.exit(3)"]}
    t0 = time.monotonic()
    res = launch_doc(doc, tmp_path, grace_s=5.0)
    took = time.monotonic() - t0
    assert not res.ok and res.federate == "probe", (res.reason, res.stderr)
    assert "probe's process exited with code 3" in res.reason
    assert "no model file" in res.stderr["probe"]
    assert took < 45, took  # the join timeout is 60 s: unwatched children would make the run wait it out


BURN_S = 0.6  # CPU seconds the program spends before it runs the conformance federate


def test_an_exec_federate_reports_the_cpu_its_process_used(tmp_path: Path) -> None:
    doc = probe_doc({"listen": ["area1/f_hz"]}, stop_ms=200)
    burn = (f"import runpy, sys, time\nt = time.process_time()\nwhile time.process_time() - t < {BURN_S}:\n"
            f"    pass\nsys.argv = ['{SCRIPT.name}']\nrunpy.run_path('{SCRIPT.name}', run_name='__main__')\n")
    doc["federates"]["probe"]["params"]["command"] = ["{python}", "-c", burn]
    res = launch_doc(doc, tmp_path)
    assert res.ok, (res.reason, res.stderr)
    # the program reports no CPU in its "done" (examples/wire_federate.py): the launcher measured its process
    assert set(res.cpu_s["probe"]) == {"process"}
    assert res.cpu_s["probe"]["process"] >= BURN_S, res.cpu_s
    # the built-in federates keep their own figures (process and main thread while executing)
    assert {"process", "main_thread"} <= set(res.cpu_s["area1"]), res.cpu_s
