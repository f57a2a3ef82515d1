"""What a federate kind takes and does (``cosim kinds KIND``): its parameters, inputs and outputs.

Parameters come from the kind's pydantic ``Params`` model (type, default, and the field's description, which
carries the unit). Inputs and outputs are what the app declares in ``setup``, so they depend on its parameters:
they are read by running ``setup`` against a stub federate that records each ``publish``, ``subscribe`` and
``endpoint`` call, with the parameters of the first shipped scenario that uses the kind (named in the report).
Nothing joins a bus and nothing runs a step.
"""

from __future__ import annotations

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
    """A kind's parameters ``(name, type, default, description)``, and the ``(key, message type,
    description)`` of its inputs and outputs in ``example`` (None: no shipped scenario uses the kind)."""

    name: str
    summary: str
    params: tuple[tuple[str, str, str, str], ...]
    example: str | None = None
    inputs: tuple[tuple[str, str, str], ...] = field(default=())
    outputs: tuple[tuple[str, str, str], ...] = field(default=())
    note: str = ""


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


def _example(kind: str, scenarios: Path) -> tuple[Path, str] | None:
    """The first shipped scenario (by file name) with an enabled federate of ``kind``, and that federate."""
    from federates.scenario import read_document

    for path in sorted(scenarios.glob("*.yaml")):
        try:
            doc = read_document(path)
        except ScenarioError:
            continue
        for name, f in (doc.get("federates") or {}).items():
            if isinstance(f, dict) and f.get("kind") == kind and f.get("enabled", True):
                return path, name
    return None


def describe_kind(kind: str, scenarios: Path) -> KindInfo:
    """Parameters, inputs and outputs of ``kind`` (inputs and outputs as configured in the first scenario of
    ``scenarios`` that uses it); `ScenarioError` for an unknown kind."""
    from federates.scenario import load_scenario
    from federates.scenario.kinds import KindError, get_kind

    try:
        cls = get_kind(kind)
    except KindError as exc:
        raise ScenarioError(str(exc)) from None
    doc = (cls.__doc__ or "").strip()
    info = KindInfo(kind, doc.splitlines()[0] if doc else "", _params(cls.Params))
    found = _example(kind, scenarios)
    if found is None:
        return KindInfo(info.name, info.summary, info.params,
                        note=f"inputs and outputs depend on the parameters; no scenario in {scenarios} uses it")
    path, name = found
    try:
        from federates.launch.runner import build_app

        sc, _ = load_scenario(path, deep=name)
        spec = sc.active()[name]
        with tempfile.TemporaryDirectory() as tmp:
            app = build_app(sc, name, Path(tmp))
            fed = _StubFederate(name, spec.period, sc.stop_time)
            app.setup(fed)
    except Exception as exc:  # an app whose setup needs more than declarations: say so, keep the parameters
        return KindInfo(info.name, info.summary, info.params, example=f"{path} ({name})",
                        note=f"inputs and outputs not listed: setup needs a running federate ({exc})")
    return KindInfo(info.name, info.summary, info.params, f"{path} ({name})", tuple(fed.inputs),
                    tuple(fed.outputs))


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
        for title, rows in (("inputs", info.inputs), ("outputs", info.outputs)):
            lines += ["", f"{title} (as configured in {info.example}):"]
            lines += [f"  {key}  [{typ}]" + (f"  {desc}" if desc else "") for key, typ, desc in rows] or ["  none"]
    if info.note:
        lines += ["", info.note]
    return "\n".join(lines)
