"""The JSON Schemas cosim records for its message models (`schema_for`) accept what the models dump, and reject
a value that breaks a constraint (checked with the `jsonschema` library, as `cosim inspect --validate` does)."""

from __future__ import annotations

import pytest
from pydantic import BaseModel, Field

from federates.engine import messages
from federates.recording.mcaplog import schema_errors, schema_for


class _Constrained(BaseModel):
    """Constrained and nested fields, as scenario-style models use them."""

    rating_kva: float = Field(gt=0, le=5000, description="rating, kVA")
    n: int = Field(ge=1, multiple_of=2)
    name: str = Field(min_length=1, max_length=8, pattern=r"^[a-z]+\d*$")
    mode: str = Field(json_schema_extra={"enum": ["mask", "bias"]})
    tags: list[str] = Field(max_length=2)
    limits: dict[str, float]
    inner: messages.Setpoint | None = None


MODELS: list[type[BaseModel]] = [
    m for n in messages.__all__ if isinstance(m := getattr(messages, n), type) and issubclass(m, BaseModel)
] + [_Constrained]  # (the module's message models; its helpers, ONE_NUMBER and one_number, are not models)

@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.__name__)
def test_model_dumps_are_valid(model: type[BaseModel]) -> None:
    """Sanity of the oracle setup: pydantic's own dumps validate (so the property test sees both verdicts)."""
    example = {
        messages.AttackRecord: {"target": "k", "mode": "bias", "original_pu": None, "forged_pu": 0.1},
        messages.TripEvent: {"device": "pv1", "kind": "gfl", "t_s": 1.0, "reason": "UF2"},
        messages.TripEvents: {"trips": [{"device": "pv1", "kind": "gfl", "t_s": 1.0, "reason": "UF2"}]},
        messages.CollapseEvent: {"t_s": 1.0, "cause": "solver_diverged", "reason": "diverged"},
        messages.GridEvent: {"kind": "switch", "target": "Sw4", "at_s": 2.0, "detail": "opened"},
        messages.GridEvents: {"events": [{"kind": "switch", "target": "Sw4", "at_s": 2.0, "detail": "opened"}]},
        _Constrained: {"rating_kva": 1, "n": 2, "name": "a1", "mode": "bias", "tags": [], "limits": {}},
    }
    fields = example.get(model) or {name: 1.0 if name != "tripped" else True for name in model.model_fields}
    dumped = model.model_validate(fields).model_dump(mode="json")
    assert schema_errors(schema_for(model), dumped) == []


def test_a_broken_constraint_is_reported() -> None:
    schema = schema_for(_Constrained)
    good = {"rating_kva": 10.0, "n": 2, "name": "ab1", "mode": "mask", "tags": [], "limits": {}}
    assert schema_errors(schema, good) == []
    bad = {**good, "rating_kva": 0.0, "n": 3, "name": "Ab"}
    assert sorted(e.partition(":")[0] for e in schema_errors(schema, bad)) == ["n", "name", "rating_kva"]
