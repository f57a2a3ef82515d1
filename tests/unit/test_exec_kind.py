"""``kind: exec`` without a run: the environment its program gets (as docs/protocol.md lists it), the command
line, the scenario's folder as its working folder, and the checks before anything starts."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import pytest

from federates.apps.external import ExecParams
from federates.engine.protocol import PROTOCOL_VERSION
from federates.errors import ScenarioError
from federates.launch.external import command_line, exec_env
from federates.scenario import FederateSpec, load_scenario

ROOT = Path(__file__).resolve().parents[2]


def _env(params: ExecParams, **kw: object) -> dict[str, str]:
    spec = FederateSpec(kind="exec", period="10ms", offset="2ms", params=params.model_dump())
    args = {"timeout_ns": 30_000_000_000, "mode": "peer", "connect": ["tcp/127.0.0.1:7447"],
            "listen": ["unixsock-stream//tmp/x/1.sock"], "out_dir": Path("/tmp/out"), "environ": {"KEEP": "1"}}
    return exec_env("probe", "run-1", spec, params, **{**args, **kw})  # type: ignore[arg-type]


def test_the_program_learns_its_place_from_the_documented_variables() -> None:
    env = _env(ExecParams(command=["x"], config={"gain": 2}, env={"MINE": "yes", "COSIM_TIMEOUT_S": "5"}))
    assert env["COSIM_RUN_ID"] == "run-1" and env["COSIM_FEDERATE"] == "probe"
    assert env["COSIM_PROTOCOL_VERSION"] == str(PROTOCOL_VERSION)
    assert env["COSIM_CONNECT"] == "tcp/127.0.0.1:7447" and env["COSIM_LISTEN"] == "unixsock-stream//tmp/x/1.sock"
    assert (env["COSIM_PERIOD_NS"], env["COSIM_OFFSET_NS"], env["COSIM_SAME_TIME"]) == ("10000000", "2000000", "0")
    assert json.loads(env["COSIM_CONFIG"]) == {"gain": 2} and env["COSIM_OUT_DIR"] == "/tmp/out"
    assert env["KEEP"] == "1" and env["MINE"] == "yes" and env["COSIM_TIMEOUT_S"] == "5"  # params.env wins
    assert _env(ExecParams(command=["x"]), mode="client")["COSIM_LISTEN"] == ""  # (a client listens on nothing)
    # every COSIM_ variable it sets is in docs/protocol.md's table, and the table names no other
    doc = (ROOT / "docs" / "protocol.md").read_text(encoding="utf-8").split("## `kind: exec`")[1].split("## ")[0]
    documented = set(re.findall(r"`(COSIM_[A-Z_]+)`", doc)) - {"COSIM_ZENOH_USER", "COSIM_ZENOH_PASSWORD",
                                                              "COSIM_ZENOH_TLS_CA"}
    assert documented == {k for k in env if k.startswith("COSIM_")}


def test_python_stands_for_this_interpreter() -> None:
    assert command_line(ExecParams(command=["{python}", "a.py", "{python}x"])) == [sys.executable, "a.py",
                                                                                   "{python}x"]


def test_cwd_is_the_scenarios_folder_and_a_missing_program_is_refused(tmp_path: Path) -> None:
    (tmp_path / "tools").mkdir()
    (tmp_path / "tools" / "run.sh").write_text("#!/bin/sh\n")
    base = {"name": "x", "stop_time": "1s", "federates": {
        "area1": {"kind": "toy.area", "params": {"neighbour": "area2"}},
        "area2": {"kind": "toy.area", "params": {"neighbour": "area1"}}}}

    def scenario(params: dict[str, object]) -> Path:
        doc = json.loads(json.dumps(base))
        doc["federates"]["p"] = {"kind": "exec", "params": params}
        path = tmp_path / "s.json"
        path.write_text(json.dumps(doc))
        return path

    sc, _ = load_scenario(scenario({"command": ["{python}", "x.py"]}))
    assert sc.federates["p"].params["cwd"] == str(tmp_path.resolve())
    sc, _ = load_scenario(scenario({"command": ["./run.sh"], "cwd": "tools"}), deep=False)
    assert sc.federates["p"].params["cwd"] == str((tmp_path / "tools").resolve())
    with pytest.raises(ScenarioError, match=r"run.sh is not an executable file \(chmod \+x it"):
        load_scenario(scenario({"command": ["./run.sh"], "cwd": "tools"}))
    with pytest.raises(ScenarioError, match=r"'no-such-tool-x' is not on PATH"):
        load_scenario(scenario({"command": ["no-such-tool-x"]}))
    with pytest.raises(ScenarioError, match=r"params.cwd: .*nowhere is not a folder"):
        load_scenario(scenario({"command": ["sh"], "cwd": "nowhere"}))
    with pytest.raises(ScenarioError, match=r"federates.p.params.command: List should have at least 1 item"):
        load_scenario(scenario({"command": []}))
