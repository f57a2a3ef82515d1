"""`Publication.publish_row`: the fast path gives the same JSON value as publishing the validated model."""

from __future__ import annotations

import math

import orjson
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pydantic import BaseModel, ValidationError

from federates.federate import Publication, _RowEncoder
from federates.messages import GflMeasurement, GfmMeasurement, TripEvent


class _Fed:
    name = "grid"

    def __init__(self) -> None:
        self.staged: dict[str, str] = {}

    def _stage_value(self, name: str, raw: str) -> None:
        self.staged[name] = raw


floats = st.floats(allow_nan=True, allow_infinity=True) | st.integers(-(10**6), 10**6)


@given(st.tuples(floats, floats, floats, floats, floats, floats))
def test_row_equals_model_for_any_numbers(vals: tuple[float, ...]) -> None:
    fed = _Fed()
    pub = Publication(fed, "gfm/g1", GfmMeasurement, "")  # type: ignore[arg-type]
    pub.publish_row(*vals)
    want = GfmMeasurement(**dict(zip(GfmMeasurement.model_fields, vals, strict=True))).model_dump_json()
    got = fed.staged["gfm/g1"]
    assert orjson.loads(got) == orjson.loads(want)
    if all(math.isfinite(v) for v in vals):
        assert all(isinstance(x, float) for x in orjson.loads(got).values())  # ints published as floats


@given(st.floats(allow_nan=False, allow_infinity=False), st.booleans())
def test_bool_fields(f: float, tripped: bool) -> None:
    enc = _RowEncoder(GflMeasurement)
    text = enc.encode((f, 0.5, 0.0, 1.0, tripped))
    assert text is not None
    assert orjson.loads(text) == GflMeasurement(f_hz=f, p_pu=0.5, q_pu=0.0, v_pu=1.0, tripped=tripped).model_dump()


def test_wrong_types_take_the_validated_path_and_fail_there() -> None:
    fed = _Fed()
    pub = Publication(fed, "gfl/x", GflMeasurement, "")  # type: ignore[arg-type]
    with pytest.raises(ValidationError):
        pub.publish_row(60.0, "a lot", 0.0, 1.0, False)
    with pytest.raises(ValidationError):
        pub.publish_row(60.0, 0.5, 0.0, 1.0)  # a field missing
    assert _RowEncoder(GflMeasurement).encode((60.0, 0.5, 0.0, 1.0, 1)) is None  # 1 is not a bool
    assert fed.staged == {}


def test_models_with_other_field_types_are_refused() -> None:
    class Counted(BaseModel):
        n: int
        x: float

    with pytest.raises(TypeError, match="float/bool/str fields only"):
        _RowEncoder(Counted)


@given(st.text(), st.floats(allow_nan=False, allow_infinity=False), st.text())
def test_str_fields_are_quoted_as_json(device: str, t_s: float, reason: str) -> None:
    text = _RowEncoder(TripEvent).encode((device, t_s, reason))
    assert text is not None
    assert orjson.loads(text) == TripEvent(device=device, t_s=t_s, reason=reason).model_dump()


def test_the_template_path_matches_orjson_on_awkward_floats() -> None:
    enc = _RowEncoder(GfmMeasurement)
    for row in [(1e16, 1e-7, -0.0, 5e-324, 1.7976931348623157e308, 0.1),
                (1e308, 1e308, 0.0, 0.0, 0.0, 0.0)]:  # the second's sum overflows: the slower path handles it
        text = enc.encode(row)
        assert text is not None
        got = orjson.loads(text)
        assert list(got.values()) == list(row)
        assert [math.copysign(1.0, v) for v in got.values()] == [math.copysign(1.0, v) for v in row]
    assert enc.encode((float("nan"), 0.0, 0.0, 0.0, 0.0, 0.0)) is None
    assert enc.encode((float("inf"), float("-inf"), 0.0, 0.0, 0.0, 0.0)) is None


def test_field_orders_the_grid_federate_relies_on() -> None:
    """`GridApp._publish` passes rows positionally: reordering a model's fields must fail here, not skew logs."""
    from federates.messages import BusMeasurement, DieselMeasurement

    assert tuple(GfmMeasurement.model_fields) == ("f_hz", "p_pu", "q_pu", "s_pu", "v_pu", "pset_pu")
    assert tuple(GflMeasurement.model_fields) == ("f_hz", "p_pu", "q_pu", "v_pu", "tripped")
    assert tuple(DieselMeasurement.model_fields) == ("f_hz", "p_pu", "q_pu", "pref_pu")
    assert tuple(BusMeasurement.model_fields) == ("f_hz", "v_pu")


def test_field_orders_the_dac_agent_relies_on() -> None:
    from federates.apps.dac_agent import DacStatus
    from federates.messages import Setpoint

    assert tuple(DacStatus.model_fields) == ("acted", "barrier", "p_star_pu", "p_set_pu")
    assert tuple(Setpoint.model_fields) == ("p_pu",)
