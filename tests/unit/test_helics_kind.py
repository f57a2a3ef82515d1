"""``kind: helics``: its parameters are checked before anything runs (no HELICS needed for that)."""

from __future__ import annotations

from typing import Any

import pytest

from federates.errors import ScenarioError
from federates.scenario import parse_scenario


def _doc(**bridge: Any) -> dict[str, Any]:
    return {"name": "helics_check", "stop_time": "1s", "federates": {
        "counter": {"kind": "toy.counter", "period": "10ms", "params": {"listen": ["bridge/x"]}},
        "bridge": {"kind": "helics", "period": "10ms", "params": {"from_helics": {"x": "peer/x"}, **bridge}}}}


def test_a_bridge_validates() -> None:
    assert parse_scenario(_doc()).federates["bridge"].kind == "helics"


def test_bad_parameters_are_each_named_with_a_fix() -> None:
    with pytest.raises(ScenarioError) as err:
        parse_scenario(_doc(broker_address="localhost", tick="fast"))
    problems = err.value.problems
    assert any("params.broker_address: 'localhost'; write host:port, e.g. 127.0.0.1:23500" in p for p in problems)
    assert any(p.startswith("federates.bridge: params.tick:") for p in problems)
    assert len(problems) == 2


def test_an_unknown_broker_mode_is_refused() -> None:
    with pytest.raises(ScenarioError, match=r"federates\.bridge\.params\.broker: Input should be 'start' or "
                                            r"'external'"):
        parse_scenario(_doc(broker="spawn"))
