"""Scenario files: one YAML document describing a whole run, validated by pydantic before anything starts.

::

    name: two_area
    stop_time: 10s            # durations: "1ms", "100 ms", "20s" or integer nanoseconds
    seed: 1
    federates:
      area1:
        kind: toy.area        # which app runs this federate (see `cosim kinds`)
        period: 10ms
        params: {...}         # validated by the app's own Params model

Every problem is collected and reported at once with its path in the YAML (``federates.area1.params.h``)
and a hint; ``--set dotted.path=value`` overrides are applied to the raw document before validation, so they
are checked exactly like the file.
"""

from __future__ import annotations

import copy
import fnmatch
import json
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any

import yaml
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, model_validator

from federates.bus.security import BusConfig
from federates.engine.finite import non_finite
from federates.engine.protocol import valid_name
from federates.engine.timing import MS, SECOND, parse_duration
from federates.errors import ScenarioError
from federates.scenario.kinds import add_search_path, get_kind

__all__ = [
    "RECORDER",
    "FederateSpec",
    "Scenario",
    "apply_overrides",
    "load_scenario",
    "parse_scenario",
    "participants",
    "read_document",
]

_GLOB = re.compile(r"[*?\[]")

#: the name of the recorder federate that ``record: true`` adds to a run
RECORDER = "recorder"


def _duration(v: Any) -> int:
    if isinstance(v, float):
        raise ValueError("write durations as strings with a unit ('1ms', '2.5s') or integer nanoseconds")
    return parse_duration(v)


Duration = Annotated[int, BeforeValidator(_duration)]


class FederateSpec(BaseModel):
    """One federate of the scenario."""

    model_config = ConfigDict(extra="forbid")

    kind: str = Field(description="app that runs this federate; `cosim kinds` lists them")
    period: Duration = Field(default=MS, gt=0, description="time step, ns (or '1ms')")
    offset: Duration = Field(default=0, ge=0, description="phase of the time grid, ns")
    same_time: bool = Field(
        default=False,
        description="see values published at the same time by federates without this flag "
        "(HELICS wait_for_current_time_update)",
    )
    enabled: bool = Field(default=True, description="false leaves the federate out of the run")
    nice: int = Field(
        default=0,
        ge=0,
        le=19,
        description="lower CPU priority (Unix nice, 0-19) for a federate off the critical path, so that on a "
        "machine with fewer cores than processes it yields to the one every step waits for",
    )
    own_core: bool = Field(
        default=False,
        description="run this federate's main thread on a CPU of its own, for the federate every step waits "
        "for: every other thread of the run (zenoh's, the other federates') shares the remaining CPUs, except "
        "a niced recorder's (recorder_nice > 0), which run on the own CPUs, where they get a CPU only while "
        "those federates wait. Needs more CPUs than federates asking for one; otherwise ignored",
    )
    params: dict[str, Any] = Field(default_factory=dict, description="the app's parameters")


class Scenario(BaseModel):
    """A complete run description."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field(description="scenario name (also the prefix of run ids)")
    description: str = ""
    stop_time: Duration = Field(gt=0, description="simulated end time, ns (or '20s')")
    seed: int = Field(default=0, ge=0, description="seed for every random choice in the run")
    timeout: Duration = Field(
        default=30 * SECOND, gt=0, description="longest any federate waits for another before failing"
    )
    record: bool = Field(default=True, description="record every message to <out>/run.mcap")
    recorder_nice: int = Field(
        default=19,
        ge=0,
        le=19,
        description="CPU priority of the recorder (Unix nice, 0-19; default 19, the lowest: it is never waited for "
        "until the end). A niced recorder also asks Linux (6.12+) for the shortest time slice, 0.1 ms, so that a "
        "federate waking beside it waits at most that long",
    )
    recorder_idle: bool = Field(
        default=False,
        description="with recorder_nice > 0, run the recorder's main thread (the one that writes the log) in "
        "Linux's SCHED_IDLE class: it then leaves a CPU the moment a federate wakes, where at nice 19 a waking "
        "federate can wait out the recorder's time slice (a few ms). Opt-in: beside CPU-bound work elsewhere "
        "that thread gets almost no CPU, and a run ends only when its recorder has written everything "
        "(docs/design.md). Off where the OS has no "
        "SCHED_IDLE and in parallel launches (COSIM_CPU_PIN=0, set by cosim sweep --jobs > 1)",
    )
    federates: dict[str, FederateSpec] = Field(min_length=1)
    meta: dict[str, Any] = Field(default_factory=dict, description="free-form data for analysis and plots")
    bus: BusConfig | None = Field(None, description="optional bus security: TLS, users, access control")

    @model_validator(mode="after")
    def _names(self) -> Scenario:
        bad = [n for n in self.federates if not valid_name(n)]
        if bad:
            raise ValueError(
                f"federate names {bad} are invalid: use letters, digits, '_', '.', '-', start with a letter/digit"
            )
        if "recorder" in self.federates:
            raise ValueError("'recorder' is reserved: the recorder is added by `record: true`")
        return self

    def active(self) -> dict[str, FederateSpec]:
        return {n: f for n, f in self.federates.items() if f.enabled}

    def params_for(self, name: str) -> BaseModel:
        spec = self.federates[name]
        return get_kind(spec.kind).Params.model_validate(spec.params)


def participants(scenario: Scenario) -> list[str]:
    """Every process of a run but the coordinator: the enabled federates, then the recorder if recording."""
    names = list(scenario.active())
    if scenario.record:
        names.append(RECORDER)
    return names


def _loc(loc: tuple[Any, ...]) -> str:
    return ".".join(str(p) for p in loc) or "(top level)"


def _msg(err: Mapping[str, Any]) -> str:
    """pydantic's message without the "Value error, " / "Assertion failed, " prefix of a validator's own text."""
    return str(err["msg"]).removeprefix("Value error, ").removeprefix("Assertion failed, ")


def _hint(err: Mapping[str, Any]) -> str:
    kind = err.get("type", "")
    if kind == "missing":
        return " — add this field"
    if kind == "extra_forbidden":
        return " — unknown field: remove it or check its spelling"
    return ""


def parse_scenario(data: Any, *, source: str = "scenario", deep: bool | str = True) -> Scenario:
    """Validate a raw scenario document; raise one ``ScenarioError`` listing every problem.

    ``deep`` runs each app's cross-checks (which may build the grid model): ``True`` for all federates,
    a federate name for that one only (a federate process re-reading a scenario `cosim run` already
    checked), ``False`` for none.
    """
    if not isinstance(data, dict):
        raise ScenarioError("the scenario must be a YAML mapping with name, stop_time and federates", source=source)
    problems: list[str] = []
    try:
        scenario = Scenario.model_validate(data)
    except ValidationError as exc:
        for err in exc.errors():
            problems.append(f"{_loc(err['loc'])}: {_msg(err)}{_hint(err)}")
        # still check the federates' params so the user sees everything at once
        scenario = None
    raw_feds = data.get("federates")
    feds: dict[str, Any] = raw_feds if isinstance(raw_feds, dict) else {}
    valid: set[str] = set()  # federates whose kind and params are valid: their cross-checks run too
    for name, spec in feds.items():
        if not isinstance(spec, dict):
            continue
        kind = spec.get("kind")
        if not isinstance(kind, str):
            continue
        try:
            app = get_kind(kind)
        except KeyError as exc:  # (KindError: unknown, or its module does not import; the message says which)
            problems.append(f"federates.{name}.kind: {exc}")
            continue
        try:
            params = app.Params.model_validate(spec.get("params") or {})
        except ValidationError as exc:
            for err in exc.errors():
                where = ".".join(["federates", name, "params", *(str(p) for p in err["loc"])])
                problems.append(f"{where}: {_msg(err)}{_hint(err)}")
            continue
        # (every kind's, user kinds' too: no parameter of a run is NaN or infinite)
        problems += [f"federates.{name}.params.{bad}: not a finite number — give a finite value"
                     for bad in non_finite(params)]
        valid.add(name)
    if scenario is not None and deep is not False:  # in the same pass, beside the problems found above
        for name, spec in scenario.active().items():
            if (deep is not True and name != deep) or name not in valid:
                continue
            app = get_kind(spec.kind)
            check = getattr(app, "check", None)
            if check is None:
                continue
            try:
                problems += [f"federates.{name}: {p}" for p in check(name, scenario.params_for(name), scenario)]
            except (ValidationError, ScenarioError) as exc:  # it read another federate's invalid params
                if not problems:  # (reported above; alone it is this check's own failure)
                    raise ScenarioError(f"federates.{name}: {exc}", source=source) from exc
    if problems:
        raise ScenarioError(problems, source=source)
    assert scenario is not None
    return scenario


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply ``dotted.path=value`` overrides (value parsed as YAML) to a raw scenario document.

    A component with ``*`` (or ``?``, ``[...]``) is a glob over the keys of the mapping at that place:
    ``federates.grid.params.diesel.*.params.ropen=0.1`` sets the valve rate of every diesel,
    ``federates.dac-*.params.alpha=3`` the gain of every DAC agent named ``dac-...``. Every problem of every
    override is reported at once.
    """
    problems = []
    for item in overrides:
        path, sep, raw = item.partition("=")
        if not sep or not path:
            problems.append(f"--set {item!r}: write it as dotted.path=value, e.g. federates.grid.period=2ms")
            continue
        try:
            value = yaml.safe_load(raw) if raw != "" else ""
        except yaml.YAMLError as exc:
            problems.append(f"--set {path}: value {raw!r} is not valid YAML ({exc})")
            continue
        keys = path.split(".")
        nodes: list[Any] = [data]
        for i, k in enumerate(keys[:-1]):
            where = ".".join(keys[: i + 1])
            nxt: list[Any] = []
            for node in nodes:
                if not isinstance(node, dict):
                    problems.append(f"--set {path}: '{'.'.join(keys[:i]) or '(top level)'}' is not a mapping")
                elif _GLOB.search(k):
                    nxt += [v for key, v in node.items() if fnmatch.fnmatchcase(str(key), k) and isinstance(v, dict)]
                elif k in node:
                    nxt.append(node[k])
                else:
                    problems.append(f"--set {path}: '{where}' does not exist in the scenario (choose from "
                                    f"{', '.join(map(str, node))})")
            nodes = nxt
            if not nodes:
                break
        if not nodes:
            if not problems or not problems[-1].startswith(f"--set {path}:"):
                problems.append(f"--set {path}: the pattern matches no mapping")
            continue
        for node in nodes:
            if not isinstance(node, dict):
                problems.append(f"--set {path}: '{'.'.join(keys[:-1])}' is not a mapping")
                continue
            if _GLOB.search(keys[-1]):
                problems.append(f"--set {path}: a pattern may match the mappings on the way, not the key set")
                break
            node[keys[-1]] = copy.deepcopy(value)
    if problems:
        raise ScenarioError(list(dict.fromkeys(problems)), source="--set")  # (a '*' repeats a problem per child)
    return data


def read_document(path: Path) -> dict[str, Any]:
    if not path.exists():
        raise ScenarioError(f"scenario file {path} does not exist (try `ls scenarios/`)")
    try:
        text = path.read_text(encoding="utf-8")
        data = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    except (yaml.YAMLError, ValueError) as exc:
        raise ScenarioError(f"cannot parse {path}: {exc}") from exc
    add_search_path(path.parent)  # the scenario's own modules (kind: module:Class) live beside it
    if not isinstance(data, dict):
        raise ScenarioError("the scenario must be a mapping with name, stop_time and federates", source=str(path))
    data = _unaliased(data)
    _resolve_exec_cwd(data, path.parent)
    return data


def _resolve_exec_cwd(data: dict[str, Any], folder: Path) -> None:
    """Make each ``kind: exec`` federate's ``params.cwd`` absolute, relative to the scenario's folder: a run
    reads the resolved copy of the document from its output folder."""
    feds = data.get("federates")
    for spec in feds.values() if isinstance(feds, dict) else ():
        if isinstance(spec, dict) and spec.get("kind") == "exec" and isinstance(spec.get("params"), dict):
            cwd = spec["params"].get("cwd", ".")
            if isinstance(cwd, str):
                spec["params"]["cwd"] = str((folder / cwd).resolve())


def _unaliased(node: Any) -> Any:
    """A copy in which no two places share a mapping or list: YAML aliases (``*gov``) load as one object, and
    a ``--set`` on one of them must not change the others."""
    if isinstance(node, dict):
        return {k: _unaliased(v) for k, v in node.items()}
    if isinstance(node, list):
        return [_unaliased(v) for v in node]
    return node


def load_scenario(
    path: Path, overrides: list[str] | None = None, *, deep: bool | str = True
) -> tuple[Scenario, dict[str, Any]]:
    """Read, override and validate a scenario; returns it and the resolved raw document."""
    data = read_document(path)
    if overrides:
        data = apply_overrides(data, overrides)
    return parse_scenario(data, source=str(path), deep=deep), data
