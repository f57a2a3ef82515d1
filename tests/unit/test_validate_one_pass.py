"""`cosim validate` (parse_scenario) reports every problem of a file in one pass, in the user's words."""

from __future__ import annotations

import pytest

from federates.errors import ScenarioError
from federates.scenario import parse_scenario


def _doc() -> dict[str, object]:
    return {"name": "bad", "stop_time": "1s", "federates": {
        "grid": {"kind": "grid", "params": {"feeder": "ieee123", "gfm": {
            "gfm2": {"bus": "no_such_bus", "rating_kva": 75, "p0_kw": 37.5}}}},
        "dac-gfm2": {"kind": "dac", "params": {"gfm": "gfm2", "q": 2}},
        "other": {"kind": "nosuchkind"},
    }}


def test_every_problem_in_one_pass() -> None:
    with pytest.raises(ScenarioError) as info:
        parse_scenario(_doc())
    text = str(info.value)
    assert "3 problems" in text
    assert "federates.other.kind: unknown kind 'nosuchkind'" in text  # an unknown kind ...
    assert "federates.dac-gfm2.params: invalid DacParams: q must be an odd integer" in text  # ... hides no bad q
    assert "federates.grid: params: the grid cannot be built" in text and "no_such_bus" in text  # nor a bad bus
    assert "Value error," not in text and "(top level)" not in text


def test_the_cross_check_alone_is_the_only_problem() -> None:
    doc = _doc()
    feds = doc["federates"]
    assert isinstance(feds, dict)
    del feds["other"]
    feds["dac-gfm2"]["params"]["q"] = 3
    only_the_bus = r"^scenario: federates\.grid: params: the grid cannot be built: .*no_such_bus"
    with pytest.raises(ScenarioError, match=only_the_bus):
        parse_scenario(doc)
