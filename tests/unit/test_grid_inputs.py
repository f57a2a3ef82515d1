"""The grid federate's load and switch inputs (`GridParams.inputs`): what `GridApp.step` turns them into."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from federates.apps.grid_app import GridApp
from federates.engine.federate import Federate
from federates.engine.messages import LoadPower, LoadScale, SwitchState
from federates.engine.timing import MS
from federates.engine.transport import MemoryHub
from federates.errors import ScenarioError
from federates.scenario import load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[2]
BLOCK = ["s76a", "s76b", "s76c"]  # base P 105 + 70 + 70 kW, Q 80 + 50 + 50 kvar


def _app(inputs: dict[str, Any]) -> tuple[GridApp, Federate]:
    sc, doc = load_scenario(ROOT / "scenarios" / "transients.yaml", deep=False)
    doc["federates"]["grid"]["params"]["inputs"] = inputs
    sc = parse_scenario(doc, deep=False)
    spec = sc.federates["grid"]
    app = GridApp("grid", GridApp.Params.model_validate(spec.params), sc, spec, Path("."))
    fed = Federate("grid", run_id="t", transport=MemoryHub().transport())
    app.setup(fed)
    fed.state = "executing"  # (no coordinator: the app's step is driven by hand)
    app.initialize(fed)
    return app, fed


def _grant(app: GridApp, fed: Federate, t_ms: int, values: dict[str, Any]) -> None:
    for inp in [i for i, _, _ in app.load_inputs] + [i for i, _ in app.switch_inputs]:
        inp.updated = inp.key in values
        if inp.updated:
            inp.value = values[inp.key]
    fed.time = t_ms * MS
    app.step(fed, None)  # type: ignore[arg-type]  (GridApp.step does not read the grant)


def test_a_load_scale_acts_at_its_grant_and_an_unchanged_one_does_nothing() -> None:
    app, fed = _app({"loads": [{"key": "op/load", "loads": BLOCK}]})
    solver = app.sim.solver
    _grant(app, fed, 0, {"op/load": LoadScale(p_scale=1.0)})  # initial value, as the grid is: no event
    assert app._held == []
    _grant(app, fed, 1, {})
    _grant(app, fed, 2, {"op/load": LoadScale(p_scale=1.5, q_scale=0.5)})
    assert all(solver.load_scale(n) == (1.5, 0.5) for n in BLOCK)
    assert solver.load_scale("s77b") == (1.0, 1.0)  # outside the block
    assert app._input_events(3 * MS) == []  # (no update: nothing)
    fed.close()


def test_a_load_power_is_shared_by_the_base_powers() -> None:
    app, fed = _app({"loads": [{"key": "op/load", "loads": BLOCK, "signal": "power"}]})
    _grant(app, fed, 0, {})
    _grant(app, fed, 1, {"op/load": LoadPower(p_kw=490.0, q_kvar=90.0)})  # 2 x 245 kW, 0.5 x 180 kvar
    assert all(app.sim.solver.load_scale(n) == pytest.approx((2.0, 0.5), rel=1e-15) for n in BLOCK)
    _grant(app, fed, 2, {"op/load": LoadPower(p_kw=122.5)})  # Q as P
    assert all(app.sim.solver.load_scale(n) == pytest.approx((0.5, 0.5), rel=1e-15) for n in BLOCK)
    fed.close()


def test_an_initial_value_acts_in_the_first_step_and_a_switch_follows_its_input() -> None:
    app, fed = _app({"loads": [{"key": "op/load", "loads": "all"}],
                     "switches": [{"key": "relay/sw", "switch": "Sw4"}]})
    _grant(app, fed, 0, {"op/load": LoadScale(p_scale=0.9), "relay/sw": SwitchState(closed=True)})
    assert [type(e).__name__ for e in app._held] == ["LoadStep"]  # Sw4 is closed already: no switch event
    assert app._held[0].t_ns == MS  # (acts in the first step, as a scripted event at 0)
    _grant(app, fed, 1, {})
    assert app.sim.solver.load_scale("s1a") == (0.9, 0.9) and app._held == []
    _grant(app, fed, 2, {"relay/sw": SwitchState(closed=False)})
    assert app.sim.network.switches["sw4"] is False
    fed.close()


def test_inputs_naming_what_the_feeder_lacks_are_every_one_reported() -> None:
    _, doc = load_scenario(ROOT / "scenarios" / "transients.yaml", deep=False)
    doc["federates"]["grid"]["params"]["inputs"] = {
        "loads": [{"key": "op/a", "loads": ["s76a", "nope"]}, {"key": "op/b", "loads": "all", "signal": "watts"}],
        "switches": [{"key": "relay/sw", "switch": "Sw42"}]}
    with pytest.raises(ScenarioError, match=r"inputs.loads.1.signal"):  # (the model's own check comes first)
        parse_scenario(doc)
    doc["federates"]["grid"]["params"]["inputs"]["loads"].pop()
    with pytest.raises(ScenarioError, match=r"unknown loads \['nope'\](.|\n)*unknown switch 'Sw42'"):
        parse_scenario(doc)
