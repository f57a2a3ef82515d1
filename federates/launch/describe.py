"""What a federate kind takes and does (``cosim kinds KIND``): its parameters, inputs and outputs.

Parameters come from the kind's pydantic ``Params`` model (type, default, and the field's description, which
carries the unit). Inputs and outputs are what the app declares in ``setup``, so they depend on its parameters:
they are read by running ``setup`` against a stub federate that records each ``publish``, ``subscribe`` and
``endpoint`` call, with the kind's own ``example_params`` over its defaults (`federates.App.example_params`), in
a scenario of that one federate; so every kind is described the same way, shipped scenarios or not, a user's
``module:Class`` kind too. A kind whose inputs and outputs come from elsewhere (a file, another program) says
where in its ``io_note``. Nothing joins a bus and nothing runs a step.
"""

from __future__ import annotations

import json
import re
import tempfile
import types
import typing
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import BaseModel
from pydantic_core import PydanticUndefined

from federates.errors import ScenarioError

__all__ = ["KindInfo", "describe_kind", "format_kind"]


@dataclass(frozen=True, slots=True)
class KindInfo:
    """A kind's parameters ``(name, type, default, description)``, and the ``(key, message type, description)``
    of its inputs and outputs as declared by federate ``federate`` with parameters ``example`` (None: not
    listed, ``note`` says why or where they come from)."""

    name: str
    summary: str
    params: tuple[tuple[str, str, str, str], ...]
    example: dict[str, Any] | None = None
    inputs: tuple[tuple[str, str, str], ...] = field(default=())
    outputs: tuple[tuple[str, str, str], ...] = field(default=())
    note: str = ""
    federate: str = ""


def _type_name(annotation: Any) -> str:
    if annotation is None or annotation is type(None):
        return "None"
    origin = typing.get_origin(annotation)
    if origin is typing.Literal:
        return " | ".join(repr(a) for a in typing.get_args(annotation))
    if origin in (typing.Union, types.UnionType):
        return " | ".join(_type_name(a) for a in typing.get_args(annotation))
    if origin is typing.Annotated:
        return _type_name(typing.get_args(annotation)[0])
    if origin is not None:
        args = ", ".join(_type_name(a) for a in typing.get_args(annotation))
        return f"{getattr(origin, '__name__', str(origin))}[{args}]"
    return getattr(annotation, "__name__", str(annotation))


def _params(model: type[BaseModel]) -> tuple[tuple[str, str, str, str], ...]:
    rows = []
    for name, f in model.model_fields.items():
        if f.default is PydanticUndefined and f.default_factory is None:
            default = "required"
        elif f.default_factory is not None:
            default = repr(f.default_factory())  # type: ignore[call-arg]
        else:
            default = repr(f.default.value if hasattr(f.default, "value") else f.default)
        rows.append((f.alias or name, _type_name(f.annotation), default, f.description or ""))
    return tuple(rows)


class _Declared:
    """A handle returned by the stub federate: accepts any call and does nothing."""

    def __getattr__(self, name: str) -> Any:
        return lambda *args, **kwargs: None


class _StubFederate:
    """Records what an app's ``setup`` declares; nothing else of the engine is available."""

    def __init__(self, name: str, period_ns: int, stop_ns: int) -> None:
        self.name = name
        self.time = 0
        self.stop_time = stop_ns
        self.grid = types.SimpleNamespace(period=period_ns, offset=0)
        self.run_id = "describe"
        self.inputs: list[tuple[str, str, str]] = []
        self.outputs: list[tuple[str, str, str]] = []

    def publish(self, name: str, model: type[BaseModel], *, description: str = "", schema: Any = None) -> Any:
        self.outputs.append((f"{self.name}/{name}", model.__name__, description))
        return _Declared()

    def subscribe(self, key: str, model: type[BaseModel], *, default: Any = None) -> Any:
        self.inputs.append((key, model.__name__, (model.__doc__ or "").strip().splitlines()[0] if model.__doc__
                            else ""))
        return _Declared()

    def endpoint(self, name: str, model: type[BaseModel], *, targets: Iterable[str] = ()) -> Any:
        to = ", ".join(targets)
        self.outputs.append((f"{self.name}/{name}", model.__name__, f"endpoint{' to ' + to if to else ''}"))
        return _Declared()


def _federate_name(kind: str) -> str:
    """The example federate's name: the kind's last word (``toy.area`` -> ``area``, ``mymod:Battery`` ->
    ``battery``), which is also what default keys such as ``grid/gfm/<gfm>`` expect of ``grid``."""
    word = re.split(r"[.:]", kind)[-1]
    return re.sub(r"[^A-Za-z0-9_-]", "_", word).lower() or "federate"


def describe_kind(kind: str) -> KindInfo:
    """Parameters, inputs and outputs of ``kind`` (inputs and outputs with the kind's ``example_params``);
    `ScenarioError` for an unknown kind."""
    from federates.scenario import parse_scenario
    from federates.scenario.kinds import KindError, get_kind

    try:
        cls = get_kind(kind)
    except KindError as exc:
        raise ScenarioError(str(exc)) from None
    doc = (cls.__doc__ or "").strip()
    summary, params = doc.splitlines()[0] if doc else "", _params(cls.Params)
    io_note = getattr(cls, "io_note", "")
    if io_note:
        return KindInfo(kind, summary, params, note=io_note)
    example = dict(getattr(cls, "example_params", None) or {})
    name = _federate_name(kind)
    try:
        from federates.launch.runner import build_app

        sc = parse_scenario({"name": "describe", "stop_time": "10s", "record": False,
                             "federates": {name: {"kind": kind, "params": example}}}, deep=False)  # fmt: skip
        spec = sc.active()[name]
        with tempfile.TemporaryDirectory() as tmp:
            app = build_app(sc, name, Path(tmp))
            fed = _StubFederate(name, spec.period, sc.stop_time)
            app.setup(fed)
    except Exception as exc:  # an app whose setup needs more: say so, keep the parameters
        required = [p[0] for p in params if p[2] == "required" and p[0] not in example]
        why = (f"give the kind example_params for its required parameters ({', '.join(required)})" if required
               else str(exc).splitlines()[0])
        return KindInfo(kind, summary, params, note=f"inputs and outputs not listed: {why}", federate=name)
    return KindInfo(kind, summary, params, example, tuple(fed.inputs), tuple(fed.outputs), federate=name)


def format_kind(info: KindInfo) -> str:
    """The report ``cosim kinds KIND`` prints."""
    lines = [f"{info.name}: {info.summary}", "", "parameters (params:):"]
    if not info.params:
        lines.append("  none")
    width = max((len(p[0]) for p in info.params), default=0)
    for name, typ, default, desc in info.params:
        lines.append(f"  {name:<{width}}  {typ}, default {default}" if default != "required"
                     else f"  {name:<{width}}  {typ}, required")
        if desc:
            lines.append(f"  {'':<{width}}    {desc}")
    if info.example is not None:
        given = json.dumps(info.example) if info.example else "the defaults"
        lines += ["", f"declared by a federate {info.federate!r} with params {given}:"]
        for title, rows in (("inputs", info.inputs), ("outputs", info.outputs)):
            lines.append(f"{title}:")
            lines += [f"  {key}  [{typ}]" + (f"  {desc}" if desc else "") for key, typ, desc in rows] or ["  none"]
    if info.note:
        lines += ["", info.note]
    return "\n".join(lines)
