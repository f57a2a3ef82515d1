"""`Publication.publish_row`: the fast path gives the same JSON value as publishing the validated model."""

from __future__ import annotations

import math

import orjson
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pydantic import BaseModel, ValidationError

from federates.engine.federate import Publication, _RowEncoder
from federates.engine.messages import GflMeasurement, GfmMeasurement, TripEvent
from federates.errors import SimulationError


class _Fed:
    """What a Publication uses of its federate: name, state, the staged values (`Federate._stage_value`)."""

    name = "grid"
    time = 0

    def __init__(self) -> None:
        self.state = "executing"
        self._staged: dict[str, str] = {}

    @property
    def staged(self) -> dict[str, str]:
        return self._staged

    def _stage_value(self, name: str, raw: str) -> None:
        if self.state not in ("initializing", "executing"):
            raise RuntimeError("closed")
        self._staged[name] = raw


floats = st.floats(allow_nan=True, allow_infinity=True) | st.integers(-(10**6), 10**6)


@given(st.tuples(floats, floats, floats, floats, floats, floats))
def test_row_equals_model_for_any_numbers(vals: tuple[float, ...]) -> None:
    fed = _Fed()
    pub = Publication(fed, "gfm/g1", GfmMeasurement, "")  # type: ignore[arg-type]
    if not all(math.isfinite(v) for v in vals):  # (JSON has no NaN or inf: the publisher fails, naming the field)
        bad = r"gfm/g1: cannot publish a non-finite number \((f_hz|p_pu|q_pu|s_pu|v_pu|pset_pu) = "
        with pytest.raises(SimulationError, match=bad):
            pub.publish_row(*vals)
        assert fed.staged == {}
        return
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
    with pytest.raises(TypeError):
        pub.publish_row(60.0, 0.5, 0.0, 1.0, False, 7.0)  # one value too many is refused, not truncated
    assert fed.staged == {}
    pub.publish_row(60.0, 0.5, 0.0, 1.0, 1)  # not a bool: the generated function hands it to pydantic (lax: True)
    want = GflMeasurement(f_hz=60.0, p_pu=0.5, q_pu=0.0, v_pu=1.0, tripped=True).model_dump_json()
    assert fed.staged["gfl/x"] == want


def test_the_generated_publish_row_stages_like_the_general_path() -> None:
    """Per publication, `publish_row` is a generated function; it must stage exactly what the method's general
    path stages, fall back for ints (taken as floats) and refuse a federate that is not running."""
    fed = _Fed()
    pub = Publication(fed, "gfm/g1", GfmMeasurement, "")  # type: ignore[arg-type]
    assert pub.publish_row.__name__ == "publish_row" and pub.publish_row.__qualname__ == "publish_row"
    pub.publish_row(60.0, 0.5, 0.1, 0.51, 1.0, 0.5)
    fast = fed.staged["gfm/g1"]
    Publication._publish_row_checked(pub, (60.0, 0.5, 0.1, 0.51, 1.0, 0.5))
    assert fed.staged["gfm/g1"] == fast == GfmMeasurement(
        f_hz=60.0, p_pu=0.5, q_pu=0.1, s_pu=0.51, v_pu=1.0, pset_pu=0.5).model_dump_json()
    pub.publish_row(60, 0, 0, 0, 1, 0)  # ints: the general path, published as floats
    assert orjson.loads(fed.staged["gfm/g1"]) == {"f_hz": 60.0, "p_pu": 0.0, "q_pu": 0.0, "s_pu": 0.0,
                                                  "v_pu": 1.0, "pset_pu": 0.0}
    fed.state = "done"
    with pytest.raises(RuntimeError, match="closed"):
        pub.publish_row(60.0, 0.5, 0.1, 0.51, 1.0, 0.5)


def test_models_with_other_field_types_are_refused() -> None:
    class Counted(BaseModel):
        n: int
        x: float

    with pytest.raises(TypeError, match="float/bool/str fields only"):
        _RowEncoder(Counted)


@given(st.text(), st.floats(allow_nan=False, allow_infinity=False), st.text())
def test_str_fields_are_quoted_as_json(device: str, t_s: float, reason: str) -> None:
    text = _RowEncoder(TripEvent).encode((device, "gfl", t_s, reason))
    assert text is not None
    assert orjson.loads(text) == TripEvent(device=device, kind="gfl", t_s=t_s, reason=reason).model_dump()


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
    from federates.engine.messages import BusMeasurement, DieselMeasurement

    assert tuple(GfmMeasurement.model_fields) == ("f_hz", "p_pu", "q_pu", "s_pu", "v_pu", "pset_pu")
    assert tuple(GflMeasurement.model_fields) == ("f_hz", "p_pu", "q_pu", "v_pu", "tripped")
    assert tuple(DieselMeasurement.model_fields) == ("f_hz", "p_pu", "q_pu", "pref_pu")
    assert tuple(BusMeasurement.model_fields) == ("f_hz", "v_pu")


def test_field_orders_the_dac_agent_relies_on() -> None:
    from federates.apps.dac_agent import DacStatus
    from federates.engine.messages import Setpoint

    assert tuple(DacStatus.model_fields) == ("acted", "barrier", "p_star_pu", "p_set_pu")
    assert tuple(Setpoint.model_fields) == ("p_pu",)


def test_fast_constructors_build_the_dataclasses() -> None:
    """`_grant`/`_update` (the per-step path of `_take_visible`) set every field of Grant/Update: a field added
    to either must be added there too, or this fails."""
    from dataclasses import fields

    from federates.engine.federate import Grant, Update, _grant, _update
    from federates.engine.messages import Setpoint

    assert [f.name for f in fields(Update)] == ["key", "t", "value"]
    assert [f.name for f in fields(Grant)] == ["time", "updates", "messages", "done"]
    u = _update("dac/pset", 5, Setpoint(p_pu=0.5))
    assert u == Update("dac/pset", 5, Setpoint(p_pu=0.5)) and hash(u.key) == hash("dac/pset")
    g = _grant(7, (u,), ())
    assert g == Grant(time=7, updates=(u,), messages=()) and g.done is False
    with pytest.raises(AttributeError):
        g.time = 8  # type: ignore[misc]  # still frozen
