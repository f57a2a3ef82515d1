"""``cosim kinds KIND`` for every kind: inputs and outputs from the kind itself (its ``example_params`` over its
defaults), not from whichever shipped scenario happens to use it."""

from __future__ import annotations

import sys
import textwrap
from pathlib import Path

import pytest

from federates.launch.describe import describe_kind, format_kind
from federates.scenario.kinds import get_kind, kind_names

#: kinds whose inputs and outputs come from a file or another program: they say where instead (``io_note``)
FROM_ELSEWHERE = {"exec", "fmu", "player", "recorder", "replay.source"}
#: what each kind declares with its example parameters: (an input key, an output key); None: it has no inputs
DECLARED = {
    "attacker": ("secondary/pset/gfm2", "attacker/record/gfm2"),
    "bench.agent": ("hub/to/agent", "agent/reply"),
    "bench.hub": ("agent1/reply", "hub/to/agent2"),
    "dac": ("grid/gfm/gfm1", "dac/pset"),
    "grid": ("dac-gfm1/pset", "grid/diesel/dg1"),
    "helics": ("grid/bus/76", "helics/p_kw"),
    "secondary": ("grid/gfm/gfm2", "secondary/pset/gfm1"),
    "toy.area": ("area2/delta_rad", "area/f_hz"),
    "toy.counter": (None, "counter/count"),
    "toy.plant": ("dac-gfm1/pset", "plant/gfm/gfm1"),
}


def test_every_built_in_kind_is_covered_here() -> None:
    assert set(kind_names()) == FROM_ELSEWHERE | set(DECLARED)


@pytest.mark.parametrize("kind", sorted(DECLARED))
def test_a_kind_lists_its_inputs_and_outputs(kind: str) -> None:
    info = describe_kind(kind)
    assert info.note == "", info.note
    assert info.example == get_kind(kind).example_params
    inp, out = DECLARED[kind]
    assert [k for k, _, _ in info.inputs] == [] if inp is None else inp in [k for k, _, _ in info.inputs]
    assert out in [k for k, _, _ in info.outputs], info.outputs
    text = format_kind(info)
    assert f"\n  {out}  [" in text.split("\noutputs:")[1]


@pytest.mark.parametrize("kind", sorted(FROM_ELSEWHERE))
def test_a_kind_whose_io_comes_from_elsewhere_says_where(kind: str) -> None:
    info = describe_kind(kind)
    assert info.example is None and info.note == get_kind(kind).io_note != ""
    assert info.note in format_kind(info) and "\ninputs:\n" not in format_kind(info)


def test_a_user_kind_is_described_from_its_defaults(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "userkind_battery.py").write_text(textwrap.dedent('''
        from pydantic import BaseModel

        from federates import App, Federate, Scalar


        class Params(BaseModel):
            area: str = "area1"


        class Battery(App):
            """Answers an area's frequency with power."""

            Params = Params

            def setup(self, fed: Federate) -> None:
                fed.subscribe(f"{self.params.area}/f_hz", Scalar)
                fed.publish("p_kw", Scalar, description="battery output, kW")
    '''))
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        info = describe_kind("userkind_battery:Battery")
    finally:
        sys.modules.pop("userkind_battery", None)
    assert info.note == "" and info.example == {}
    assert [k for k, _, _ in info.inputs] == ["area1/f_hz"]
    assert info.outputs == (("battery/p_kw", "Scalar", "battery output, kW"),)
    assert "declared by a federate 'battery' with params the defaults:" in format_kind(info)


def test_a_user_kind_with_required_parameters_says_what_is_missing(tmp_path: Path,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "userkind_needs.py").write_text(textwrap.dedent('''
        from pydantic import BaseModel

        from federates import App, Federate, Scalar


        class Params(BaseModel):
            area: str


        class Needs(App):
            Params = Params

            def setup(self, fed: Federate) -> None:
                fed.subscribe(f"{self.params.area}/f_hz", Scalar)
    '''))
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        info = describe_kind("userkind_needs:Needs")
    finally:
        sys.modules.pop("userkind_needs", None)
    assert info.note == "inputs and outputs not listed: give the kind example_params for its required parameters (area)"
