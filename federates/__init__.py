"""cosim: HELICS-style federates over eclipse-zenoh under a lockstep time protocol, every message recorded to MCAP.

What a federate author needs is importable from here::

    from federates import MS, Federate, Scalar, ZenohConfig, ZenohTransport

- the federate and its handles: `Federate`, `Grant`, `Input`, `Publication`, `Endpoint`, `Update`, `Message`;
- the message models: `Scalar`, `Setpoint`, `GfmMeasurement`, `GflMeasurement`, `DieselMeasurement`,
  `BusMeasurement`, `TripEvent`, `CollapseEvent`, `AttackRecord`, and the grid's inputs `LoadScale`,
  `LoadPower`, `SwitchState`;
- time, integer nanoseconds: `NS`, `US`, `MS`, `SECOND`, `parse_duration`, `format_time`;
- apps and kinds, for scenarios: `App`, `NoParams`, `register_kind`, `kind_names`, `get_kind`;
- transports: `ZenohTransport` with `ZenohConfig` (the bus), `MemoryHub` with `MemoryTransport` (in-process);
- errors: `CosimError`, `ScenarioError`, `SimulationError`, `FederateFailed`, `WaitTimeout`, `TransportError`;
- notebooks: `load_scenario`, `run` (a `RunResult`), `open_log` (a `Log`: each topic as a pandas DataFrame).

The rooms behind it (``engine``, ``bus``, ``recording``, ``scenario``, ``apps``, ``launch``, ``study``) are
described in docs/design.md. Names are resolved on first use, so importing one of them does not load zenoh or
the grid solver.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

_EXPORTS: dict[str, str] = {
    **dict.fromkeys(
        ["Endpoint", "Federate", "Grant", "Input", "Message", "Publication", "Update"], "federates.engine.federate"
    ),
    **dict.fromkeys(
        ["AttackRecord", "BusMeasurement", "CollapseEvent", "DieselMeasurement", "GflMeasurement", "GfmMeasurement",
         "LoadPower", "LoadScale", "Scalar", "Setpoint", "SwitchState", "TripEvent"],
        "federates.engine.messages",
    ),
    **dict.fromkeys(["MS", "NS", "SECOND", "US", "format_time", "parse_duration"], "federates.engine.timing"),
    **dict.fromkeys(["MemoryHub", "MemoryTransport", "Transport"], "federates.engine.transport"),
    **dict.fromkeys(["ZenohConfig", "ZenohTransport"], "federates.bus.zenoh_transport"),
    **dict.fromkeys(["App", "NoParams", "run_app"], "federates.apps.base"),
    **dict.fromkeys(["get_kind", "kind_names", "register_kind"], "federates.scenario.kinds"),
    **dict.fromkeys(
        ["CosimError", "FederateFailed", "ScenarioError", "SimulationError", "TransportError", "WaitTimeout"],
        "federates.errors",
    ),
    **dict.fromkeys(["RunResult", "load_scenario", "run"], "federates.study.notebook"),
    **dict.fromkeys(["Log", "open_log"], "federates.recording.tables"),
}

__all__ = [
    "MS",
    "NS",
    "SECOND",
    "US",
    "App",
    "AttackRecord",
    "BusMeasurement",
    "CollapseEvent",
    "CosimError",
    "DieselMeasurement",
    "Endpoint",
    "Federate",
    "FederateFailed",
    "GflMeasurement",
    "GfmMeasurement",
    "Grant",
    "Input",
    "LoadPower",
    "LoadScale",
    "Log",
    "MemoryHub",
    "MemoryTransport",
    "Message",
    "NoParams",
    "Publication",
    "RunResult",
    "Scalar",
    "ScenarioError",
    "Setpoint",
    "SimulationError",
    "SwitchState",
    "Transport",
    "TransportError",
    "TripEvent",
    "Update",
    "WaitTimeout",
    "ZenohConfig",
    "ZenohTransport",
    "format_time",
    "get_kind",
    "kind_names",
    "load_scenario",
    "open_log",
    "parse_duration",
    "register_kind",
    "run",
    "run_app",
]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'federates' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])


if TYPE_CHECKING:
    from federates.apps.base import App, NoParams, run_app
    from federates.bus.zenoh_transport import ZenohConfig, ZenohTransport
    from federates.engine.federate import Endpoint, Federate, Grant, Input, Message, Publication, Update
    from federates.engine.messages import (
        AttackRecord,
        BusMeasurement,
        CollapseEvent,
        DieselMeasurement,
        GflMeasurement,
        GfmMeasurement,
        LoadPower,
        LoadScale,
        Scalar,
        Setpoint,
        SwitchState,
        TripEvent,
    )
    from federates.engine.timing import MS, NS, SECOND, US, format_time, parse_duration
    from federates.engine.transport import MemoryHub, MemoryTransport, Transport
    from federates.errors import (
        CosimError,
        FederateFailed,
        ScenarioError,
        SimulationError,
        TransportError,
        WaitTimeout,
    )
    from federates.recording.tables import Log, open_log
    from federates.scenario.kinds import get_kind, kind_names, register_kind
    from federates.study.notebook import RunResult, load_scenario, run
