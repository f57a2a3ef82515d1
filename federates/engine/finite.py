"""Where a value holds a number that is not finite (NaN, ±inf): scenario parameters and published values.

JSON has no NaN or infinity (pydantic writes them as ``null``), and no physical quantity of a run is one: a
parameter that is one is bad input, a published value that is one is the publisher's failure, named there
rather than in the federate that cannot read it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from pydantic import BaseModel

__all__ = ["non_finite"]


def non_finite(value: Any, path: str = "") -> list[str]:
    """The dotted paths (``a.b[2]``) of the non-finite floats in a model, mapping, list or tuple, with each
    value: ``["load_step_pu = nan"]``; ``[]`` when there are none."""
    if isinstance(value, float):
        return [] if math.isfinite(value) else [f"{path or '(value)'} = {value}"]
    found: list[str] = []
    if isinstance(value, BaseModel):
        for name in type(value).model_fields:
            found += non_finite(getattr(value, name), f"{path}.{name}" if path else name)
    elif isinstance(value, Mapping):
        for k, v in value.items():
            found += non_finite(v, f"{path}.{k}" if path else str(k))
    elif isinstance(value, list | tuple):
        for i, v in enumerate(value):
            found += non_finite(v, f"{path}[{i}]")
    return found
