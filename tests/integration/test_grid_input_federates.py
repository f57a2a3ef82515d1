"""Load blocks and switches as federates of their own (issue 29, item 3): a user's federate that steps a load
block and opens a switch at 5 s moves the grid exactly as the equivalent scripted events do.

The federate (a ``module:Class`` beside the scenario) publishes at t = 5 s with period 10 ms; by the delivery
rule the grid (1 ms) sees the values at its grant 5.001 s, and a grid input visible at grant g acts like a
scripted event ``at: g``. So the run with the federate and the run with events at 5.001 s must record the
same grid values, bit for bit.
"""

from __future__ import annotations

import copy
import json
import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml

from federates.recording.mcaplog import iter_messages

pytestmark = pytest.mark.integration

STEPPER = '''
from pydantic import BaseModel

from federates import App, Federate, Grant, LoadScale, SwitchState, parse_duration


class Params(BaseModel):
    at: str = "5s"
    p_scale: float = 1.5


class Stepper(App):
    """A load (the block's demand) and a relay (its switch) in one federate: both step at ``at``."""

    Params = Params

    def setup(self, fed: Federate) -> None:
        self.load = fed.publish("load", LoadScale, description="the block's demand")
        self.sw = fed.publish("sw", SwitchState, description="the relay's switch")
        self.at = parse_duration(self.params.at)

    def initialize(self, fed: Federate) -> None:
        self.load.publish(LoadScale(p_scale=1.0))  # (as the grid is: changes nothing)
        self.sw.publish(SwitchState(closed=True))

    def step(self, fed: Federate, grant: Grant) -> None:
        if fed.time == self.at:
            self.load.publish(LoadScale(p_scale=self.params.p_scale))
            self.sw.publish(SwitchState(closed=False))
'''

GOV = {"kpgov": 5.0, "kigov": 10.0, "tact": 0.05, "tb": 0.01, "tc": 0.2, "ropen": 50.0, "rclose": -50.0}
BLOCK = ["s76a", "s76b", "s76c"]


def grid_doc() -> dict[str, Any]:
    """transients.yaml's networked MG2+MG3 without DAC agents (set-points fixed), 5.5 s."""
    return {
        "name": "grid_inputs",
        "stop_time": "5.5s",
        "timeout": "120s",
        "federates": {"grid": {"kind": "grid", "period": "1ms", "params": {
            "feeder": "ieee123",
            "switches": {"Sw1": False, "Sw2": False, "Sw3": False, "Sw4": True, "Sw5": True, "Sw7": False},
            "diesel": {"dg1": {"bus": "76", "rating_kva": 1000, "p0_kw": None, "params": GOV},
                       "dg2": {"bus": "108", "rating_kva": 1000, "p0_kw": 550, "params": GOV}},
            "gfm": {"gfm1": {"bus": "93", "rating_kva": 500, "p0_kw": 250, "pset_key": None},
                    "gfm2": {"bus": "100", "rating_kva": 400, "p0_kw": 200, "pset_key": None},
                    "gfm3": {"bus": "105", "rating_kva": 400, "p0_kw": 200, "pset_key": None}},
            "monitor_buses": ["76"],
        }}},
    }  # fmt: skip


def _run(folder: Path, doc: dict[str, Any], cosim_cmd: list[str], *, exist_ok: bool = False) -> Path:
    folder.mkdir(parents=True, exist_ok=exist_ok)
    (folder / "stepper.py").write_text(STEPPER)
    path = folder / "s.yaml"
    path.write_text(yaml.safe_dump(doc))
    proc = subprocess.run([*cosim_cmd, "run", str(path), "--out", str(folder / "out"), "-q"], capture_output=True,
                          text=True, timeout=300, cwd=folder)
    assert proc.returncode == 0, proc.stderr
    return folder / "out" / "run.mcap"


def _grid(log: Path) -> list[tuple[str, int, Any]]:
    """The grid's recorded values (its record of the scripted events it applied, grid/events/scheduled, left
    out: the federates' events are recorded on their own topics)."""
    return [(m.topic, m.log_time_ns, m.data) for m in iter_messages(log) if m.topic.startswith("grid/")
            and "/@" not in m.topic and m.topic != "grid/events/scheduled"]


@pytest.fixture(scope="module")
def scripted(tmp_path_factory: pytest.TempPathFactory) -> list[tuple[str, int, Any]]:
    """The grid's values with the block's step and Sw4's opening as scripted events at 5.001 s."""
    import sys

    doc = copy.deepcopy(grid_doc())
    doc["federates"]["grid"]["params"]["events"] = [
        *({"at": "5.001s", "load": name, "p_scale": 1.5} for name in BLOCK),
        {"at": "5.001s", "switch": "Sw4", "closed": False}]
    return _grid(_run(tmp_path_factory.mktemp("scripted") / "run", doc, [sys.executable, "-m", "federates.cli"]))


PROFILE = """t_s,p,closed
0,1.0,1
2.5,1.0,1
5,1.5,0
"""


def test_a_player_of_a_csv_profile_acts_exactly_as_the_scripted_events(
    tmp_path: Path, cosim_cmd: list[str], scripted: list[tuple[str, int, Any]]
) -> None:
    """``kind: player``: the block's demand and Sw4's state from a CSV file beside the scenario (a row at 5 s,
    played at 5 s, seen by the grid at 5.001 s; the row at 2.5 s repeats the values and changes nothing)."""
    doc = grid_doc()
    doc["federates"]["grid"]["params"]["inputs"] = {
        "loads": [{"key": "profile/block", "loads": BLOCK}], "switches": [{"key": "profile/sw4", "switch": "Sw4"}]}
    doc["federates"]["profile"] = {"kind": "player", "period": "10ms", "params": {"file": "profiles/mg2.csv",
        "publish": {"block": {"type": "LoadScale", "columns": {"p_scale": "p"}},
                    "sw4": {"type": "SwitchState", "columns": {"closed": "closed"}}}}}  # fmt: skip
    (tmp_path / "fed" / "profiles").mkdir(parents=True)
    (tmp_path / "fed" / "profiles" / "mg2.csv").write_text(PROFILE)
    log = _run(tmp_path / "fed", doc, cosim_cmd, exist_ok=True)
    assert _grid(log) == scripted
    played = [(m.log_time_ns, m.data) for m in iter_messages(log, ["profile/block"])]
    assert played == [(0, {"p_scale": 1.0, "q_scale": None}), (2_500_000_000, {"p_scale": 1.0, "q_scale": None}),
                      (5_000_000_000, {"p_scale": 1.5, "q_scale": None})]


def test_a_load_and_a_relay_federate_act_exactly_as_the_scripted_events(
    tmp_path: Path, cosim_cmd: list[str], scripted: list[tuple[str, int, Any]]
) -> None:
    fed = grid_doc()
    fed["federates"]["grid"]["params"]["inputs"] = {
        "loads": [{"key": "stepper/load", "loads": BLOCK}], "switches": [{"key": "stepper/sw", "switch": "Sw4"}]}
    fed["federates"]["stepper"] = {"kind": "stepper:Stepper", "period": "10ms", "params": {"at": "5s"}}
    a = _grid(_run(tmp_path / "fed", fed, cosim_cmd))
    b = scripted
    assert len(a) == len(b) > 5000
    assert a == b  # exactly: the same events in the same step
    f = [(t, d["f_hz"]) for topic, t, d in a if topic == "grid/diesel/dg1"]
    before = [v for t, v in f if t <= 5_000_000_000]
    after = [v for t, v in f if t > 5_000_000_000]
    assert max(abs(v - before[-1]) for v in after) > 0.01  # the events move the frequency (not a null test)
    assert max(before[-100:]) - min(before[-100:]) < 0.01


def test_grid_inputs_naming_unknown_loads_or_switches_are_refused(tmp_path: Path, cosim_cmd: list[str]) -> None:
    doc = grid_doc()
    doc["federates"]["grid"]["params"]["inputs"] = {
        "loads": [{"key": "stepper/load", "loads": ["s76a", "nosuchload"]}],
        "switches": [{"key": "stepper/sw", "switch": "Sw99"}]}
    doc["federates"]["stepper"] = {"kind": "stepper:Stepper", "period": "10ms"}
    (tmp_path / "stepper.py").write_text(STEPPER)
    path = tmp_path / "s.yaml"
    path.write_text(json.dumps(doc))
    proc = subprocess.run([*cosim_cmd, "validate", str(path)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "unknown loads ['nosuchload']" in proc.stderr and "unknown switch 'Sw99'" in proc.stderr, proc.stderr
