"""FMUs as federates in real runs: an FMI 2.0 FMU of `toy.area`'s equations stands in for area1 of
scenarios/two_area.yaml (examples/fmu/two_area_fmu.yaml, the README's example) and gives the same recorded
values as the Python federate; an FMI 3.0 FMU is stepped with the inputs that held over each step (the
documented coupling)."""

from __future__ import annotations

import itertools
import json
import subprocess
from pathlib import Path

import pytest
import yaml

from tests.fmu_helpers import (
    AREA_INIT,
    AREA_STEP,
    AREA_VARS,
    FAILING_STEP,
    LAG_STEP,
    LAG_VARS,
    MODE_INIT,
    MODE_STEP,
    MODE_VARS,
    build_fmu,
)
from tests.process_helpers import content

ROOT = Path(__file__).resolve().parents[2]

def _run(cosim_cmd: list[str], scenario: Path, out: Path, cwd: Path) -> dict[str, list[tuple[int, str]]]:
    proc = subprocess.run([*cosim_cmd, "run", str(scenario), "--out", str(out), "-q", "--set", "stop_time=3s"],
                          capture_output=True, text=True, timeout=180, cwd=cwd)
    assert proc.returncode == 0, proc.stderr
    assert json.loads((out / "summary.json").read_text())["ok"]
    return content(out / "run.mcap")


@pytest.mark.integration
def test_an_fmu_replaces_a_toy_area_with_identical_recorded_values(tmp_path: Path, cosim_cmd: list[str]) -> None:
    models = tmp_path / "models"
    build_fmu(models, "area", AREA_VARS, AREA_STEP, init_c=AREA_INIT, version=2)
    example = yaml.safe_load((ROOT / "examples" / "fmu" / "two_area_fmu.yaml").read_text())  # (the README's)
    shipped = yaml.safe_load((ROOT / "scenarios" / "two_area.yaml").read_text())
    assert shipped["federates"]["area1"]["kind"] == "toy.area" and example["federates"]["area1"]["kind"] == "fmu"
    assert {k: v for k, v in example["federates"].items() if k != "area1"} == \
        {k: v for k, v in shipped["federates"].items() if k != "area1" and v.get("enabled", True)}
    scenario = models / "two_area_fmu.yaml"
    scenario.write_text(yaml.safe_dump(example))
    python = _run(cosim_cmd, ROOT / "scenarios" / "two_area.yaml", tmp_path / "python", ROOT)
    fmu = _run(cosim_cmd, scenario, tmp_path / "fmu", tmp_path)  # (not the scenario's folder: found beside it)
    keys = ["area1/f_hz", "area1/delta_rad", "area1/p_tie_pu", "area2/f_hz", "area2/delta_rad", "area2/p_tie_pu"]
    for key in keys:
        assert len(python[key]) >= 300, key
        assert fmu[key] == python[key], key  # every (time, value) of both areas, bit for bit
    f = [json.loads(v)["value"] for _, v in fmu["area1/f_hz"]]
    assert min(f) < 59.9  # (the load step happened: the comparison is not of two flat lines)


@pytest.mark.integration
def test_an_fmi3_fmu_steps_with_the_inputs_that_held_over_each_step(tmp_path: Path, cosim_cmd: list[str]) -> None:
    build_fmu(tmp_path, "lag", LAG_VARS, LAG_STEP, version=3)
    doc = {"name": "fmu_lag", "stop_time": "3s", "seed": 1, "federates": {
        "area1": {"kind": "toy.area", "period": "10ms",
                  "params": {"neighbour": "area2", "load_step_pu": 0.1, "load_step_at": "1s"}},
        "area2": {"kind": "toy.area", "period": "10ms", "params": {"neighbour": "area1"}},
        "lag": {"kind": "fmu", "period": "20ms", "params": {
            "fmu": "lag.fmu", "parameters": {"gain": 0.5}, "subscribe": {"u": "area1/f_hz"}, "publish": {"y": "y"}}}}}
    scenario = tmp_path / "lag.yaml"
    scenario.write_text(yaml.safe_dump(doc))
    log = _run(cosim_cmd, scenario, tmp_path / "out", tmp_path)
    f = dict((t, json.loads(v)["value"]) for t, v in log["area1/f_hz"])
    y = [(t, json.loads(v)["value"]) for t, v in log["lag/y"]]
    assert y[0] == (0, 0.0)  # after initialisation (published then, and at the grant at 0)
    y = y[1:]
    assert [t for t, _ in y] == list(range(0, 3_000_000_001, 20_000_000))
    assert y[0][1] == 0.0
    h = 0.02
    for (_, y0), (t1, y1) in itertools.pairwise(y):
        # the input over [t0, t1) is what was visible at t1: area1's value published at t1 - 10 ms
        u = f[t1 - 10_000_000]
        assert y1 == y0 + h * (0.5 * u - y0), t1


@pytest.mark.integration
def test_an_fmu_that_fails_a_step_fails_the_run_naming_it(tmp_path: Path, cosim_cmd: list[str]) -> None:
    build_fmu(tmp_path, "failing", LAG_VARS, FAILING_STEP, version=2)
    doc = {"name": "fmu_fail", "stop_time": "2s", "federates": {
        "area1": {"kind": "toy.area", "period": "10ms", "params": {"neighbour": "area2"}},
        "area2": {"kind": "toy.area", "period": "10ms", "params": {"neighbour": "area1"}},
        "lag": {"kind": "fmu", "period": "100ms", "params": {
            "fmu": "failing.fmu", "subscribe": {"u": "area1/f_hz"}, "publish": {"y": "y"}}}}}
    scenario = tmp_path / "fail.yaml"
    scenario.write_text(yaml.safe_dump(doc))
    proc = subprocess.run([*cosim_cmd, "run", str(scenario), "--out", str(tmp_path / "out"), "-q"],
                          capture_output=True, text=True, timeout=180, cwd=tmp_path)
    assert proc.returncode == 1
    assert proc.stderr.startswith("error: federate 'lag' failed"), proc.stderr
    assert "lag: FMU failing.fmu failed in doStep at t=500000000 ns (FMICallException" in proc.stderr


@pytest.mark.integration
@pytest.mark.parametrize("version", [2, 3])
def test_integer_and_boolean_variables_cross_as_scalars(tmp_path: Path, cosim_cmd: list[str], version: int) -> None:
    build_fmu(tmp_path, "mode", MODE_VARS, MODE_STEP, init_c=MODE_INIT, version=version)
    doc = {"name": "fmu_mode", "stop_time": "3s", "federates": {
        "counter": {"kind": "toy.counter", "period": "10ms", "params": {"log": False}},
        "mode": {"kind": "fmu", "period": "10ms", "params": {
            "fmu": "mode.fmu", "parameters": {"on": True}, "subscribe": {"mode": "counter/count"},
            "publish": {"y": "y", "big": "big"}}}}}
    scenario = tmp_path / "mode.yaml"
    scenario.write_text(yaml.safe_dump(doc))
    log = _run(cosim_cmd, scenario, tmp_path / "out", tmp_path)
    y = [(t, json.loads(v)["value"]) for t, v in log["mode/y"] if t > 0]
    big = [(t, json.loads(v)["value"]) for t, v in log["mode/big"] if t > 0]
    assert len(y) == len(big) == 300
    for (t, yv), (_, bv) in zip(y, big, strict=True):
        mode = t // 10_000_000 - 1  # (the count the counter published at t - 10 ms, set as an Integer input)
        assert yv == 2.0 * mode, t  # (on = true: the Boolean parameter was set)
        assert bv == (1.0 if mode > 3 else 0.0), t


RELAY = '''
from federates import App, BusMeasurement, Federate, Grant, NoParams, Scalar


class Relay(App):
    """Republishes area2/delta_rad as a Scalar (``scalar``) and as a BusMeasurement's v_pu (``bus``)."""

    Params = NoParams

    def setup(self, fed: Federate) -> None:
        self.d = fed.subscribe("area2/delta_rad", Scalar, default=Scalar(value=0.0))
        self.scalar = fed.publish("scalar", Scalar)
        self.bus = fed.publish("bus", BusMeasurement)

    def step(self, fed: Federate, grant: Grant) -> None:
        d = self.d.get().value
        self.scalar.publish(Scalar(value=d))
        self.bus.publish(BusMeasurement(f_hz=60.0, v_pu=d))
'''


@pytest.mark.integration
def test_an_fmu_input_takes_one_field_of_a_structured_message(tmp_path: Path, cosim_cmd: list[str]) -> None:
    """``subscribe: {delta_other: {key: relay/bus, field: v_pu}}`` feeds the FMU exactly as the same number sent
    as a Scalar does: both runs record the same area1 values."""
    models = tmp_path / "models"
    build_fmu(models, "area", AREA_VARS, AREA_STEP, init_c=AREA_INIT, version=2)
    (models / "relay.py").write_text(RELAY)
    doc = yaml.safe_load((ROOT / "examples" / "fmu" / "two_area_fmu.yaml").read_text())
    doc["federates"]["relay"] = {"kind": "relay:Relay", "period": "10ms"}
    runs = {}
    for name, sub in (("scalar", {"key": "relay/scalar"}), ("field", {"key": "relay/bus", "field": "v_pu"})):
        doc["federates"]["area1"]["params"]["subscribe"] = {"delta_other": {**sub, "default": 0.0}}
        (models / f"{name}.yaml").write_text(yaml.safe_dump(doc))
        runs[name] = _run(cosim_cmd, models / f"{name}.yaml", tmp_path / name, models)
    for key in ("area1/f_hz", "area1/delta_rad", "area1/p_tie_pu"):
        assert len(runs["field"][key]) >= 300 and runs["field"][key] == runs["scalar"][key], key


@pytest.mark.integration
def test_an_fmu_output_is_published_as_the_message_a_grid_input_takes(tmp_path: Path, cosim_cmd: list[str]) -> None:
    """``publish: {f_set: {variable: f_hz, type: Setpoint}}``: the FMU's output recorded as a `Setpoint` with the
    number the Scalar publication of the same variable has; a number its message refuses (a negative LoadScale)
    fails the run naming the publication."""
    from federates.recording.mcaplog import iter_messages, summarize

    models = tmp_path / "models"
    build_fmu(models, "area", AREA_VARS, AREA_STEP, init_c=AREA_INIT, version=2)
    doc = yaml.safe_load((ROOT / "examples" / "fmu" / "two_area_fmu.yaml").read_text())
    doc["federates"]["area1"]["params"]["publish"]["f_set"] = {"variable": "f_hz", "type": "Setpoint"}
    (models / "s.yaml").write_text(yaml.safe_dump(doc))
    _run(cosim_cmd, models / "s.yaml", tmp_path / "out", models)
    log = tmp_path / "out" / "run.mcap"
    assert {c.topic: c.schema_name for c in summarize(log).channels}["area1/f_set"] == "Setpoint"
    f = [(m.log_time_ns, m.data["value"]) for m in iter_messages(log, ["area1/f_hz"])]
    f_set = [(m.log_time_ns, m.data["p_pu"]) for m in iter_messages(log, ["area1/f_set"])]
    assert len(f) > 250 and f_set == f
    doc["federates"]["area1"]["params"]["publish"]["f_set"] = {"variable": "p_tie", "type": "LoadScale"}
    (models / "s.yaml").write_text(yaml.safe_dump(doc))
    proc = subprocess.run([*cosim_cmd, "run", str(models / "s.yaml"), "--out", str(tmp_path / "bad"), "-q"],
                          capture_output=True, text=True, timeout=180, cwd=models)
    assert proc.returncode == 1
    assert "area1/f_set: " in proc.stderr and "does not make a LoadScale (p_scale: " in proc.stderr, proc.stderr
