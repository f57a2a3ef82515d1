"""`AnyMessage`: one number field of whatever message arrived, or an error that lists the fields it has."""

from __future__ import annotations

import pytest

from federates.engine.messages import AnyMessage, GfmMeasurement
from federates.errors import SimulationError


def test_a_number_field_of_any_message() -> None:
    gfm = GfmMeasurement(f_hz=59.9, p_pu=0.5, q_pu=0.1, s_pu=0.51, v_pu=1.0, pset_pu=0.5)
    msg = AnyMessage.model_validate(gfm.model_dump(mode="json"))
    assert msg.number_field("f_hz", "grid/gfm/gfm1") == 59.9
    assert AnyMessage.model_validate({"value": 3}).number_field("value", "a/x") == 3.0


@pytest.mark.parametrize("data", [{"v_pu": 1.0}, {"value": True}, {"value": "1.0"}, {"value": None}, {}])
def test_a_missing_or_non_number_field_names_the_key_and_the_fields(data: dict[str, object]) -> None:
    with pytest.raises(SimulationError, match=r"^a/x has no number field 'value' \(its fields: ") as err:
        AnyMessage.model_validate(data).number_field("value", "a/x")
    assert "name one with field: in the mapping" in str(err.value)
