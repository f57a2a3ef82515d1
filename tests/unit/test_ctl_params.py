"""Controller federates before any run: what each DAC agent subscribes to, and how bad params are reported."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import pytest

from federates.engine.federate import Federate
from federates.engine.transport import MemoryHub
from federates.errors import ScenarioError
from federates.launch.runner import build_app
from federates.scenario import parse_scenario, read_document

DEMO = Path(__file__).resolve().parents[2] / "scenarios" / "dac_demo.yaml"
GFMS = ("gfm1", "gfm2", "gfm3")


def _doc() -> dict[str, Any]:
    return copy.deepcopy(read_document(DEMO))


def test_dac_agent_subscribes_only_to_its_own_inverter(tmp_path: Path) -> None:
    """Decentralisation: dac-<g> declares exactly its inverter's measurements and its own P*, nothing else."""
    scenario = parse_scenario(_doc())
    hub = MemoryHub()
    for g in GFMS:
        name = f"dac-{g}"
        app = build_app(scenario, name, tmp_path)
        fed = Federate(name, run_id="t", transport=hub.transport())
        app.setup(fed)
        assert set(fed.inputs) == {f"grid/gfm/{g}", f"attacker/pset/{g}"}
        others = [o for o in GFMS if o != g]
        assert not [k for k in fed.inputs if any(k.endswith(f"/{o}") for o in others)]
        fed.close()


def test_bad_controller_params_are_reported_with_paths_and_fixes() -> None:
    """Every problem at once, each with its YAML path; the pure libraries' ValueErrors become problems."""
    doc = _doc()
    feds = doc["federates"]
    feds["dac-gfm1"]["params"] = {**feds["dac-gfm1"]["params"], "f_min": 60.2}  # f_min above f0
    feds["secondary"]["params"]["link_loss"] = [{"at": "1s", "a": "gfm1", "b": "gfm2"},
                                                {"at": "2s", "a": "gfm3", "b": "gfm1"}]  # cuts gfm1 off
    feds["attacker"]["params"].update(targets=["gfm2", "gfm9"], end="1s")  # gfm9 not relayed; end < start
    with pytest.raises(ScenarioError) as info:
        parse_scenario(doc)
    problems = info.value.problems
    assert any(p.startswith("federates.dac-gfm1.params") and "f_min < f0 < f_max" in p for p in problems)
    assert any(p.startswith("federates.attacker.params") and "gfm9" in p and "add them to agents" in p
               and "need start < end, got start='2s', end='1s'" in p for p in problems)
    # the secondary's graph check runs only once the per-kind params are valid: fix the other two first
    feds["dac-gfm1"]["params"]["f_min"] = 59.9
    feds["attacker"]["params"].update(targets=["gfm2"], end="8s")
    cut = r"federates\.secondary: params\.link_loss\[1\]: dropping gfm3-gfm1 leaves \['gfm2', 'gfm3'\]"
    with pytest.raises(ScenarioError, match=cut):
        parse_scenario(doc)


def test_secondary_rejects_an_unstable_period() -> None:
    """Ts is the federate's period; the sharing-stability bound of docs/secondary-control.md names a fix."""
    doc = _doc()
    doc["federates"]["secondary"]["period"] = "400ms"  # Ts·c_p·λmax = 0.4·2·3 = 2.4 >= 2
    fix = r"federates\.secondary: params: .*lower c_p below 1\.67 /s or Ts"
    with pytest.raises(ScenarioError, match=fix):
        parse_scenario(doc)


def test_controller_params_beyond_physical_ranges_are_bad_input_up_front() -> None:
    """Finite but absurd values (the grid's valid 45-75 Hz, the ±10 pu a set-point may take) are problems of
    the file, each with its path, not failures in the middle of a run."""
    doc = _doc()
    feds = doc["federates"]
    feds["secondary"]["params"]["f_ref"] = 1e308
    feds["secondary"]["params"]["c_f"] = 1e308
    feds["dac-gfm1"]["params"] = {**feds["dac-gfm1"]["params"], "f0": 1e308, "m_p": 1e308}
    feds["attacker"]["params"]["mode"] = "bias"
    feds["attacker"]["params"]["bias_pu"] = 1e308
    with pytest.raises(ScenarioError) as info:
        parse_scenario(doc)
    problems = info.value.problems
    for where in ("federates.secondary.params.f_ref", "federates.secondary.params.c_f",
                  "federates.dac-gfm1.params.f0", "federates.dac-gfm1.params.m_p",
                  "federates.attacker.params.bias_pu"):
        assert any(p.startswith(where + ":") for p in problems), (where, problems)
