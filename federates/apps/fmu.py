"""``kind: fmu``: a co-simulation FMU (FMI 2.0 or 3.0, run with fmpy) as a federate.

The scenario names the ``.fmu`` (a path relative to the scenario file's folder) and maps its variables:

- ``publish``: publication name → FMU output variable (``f_hz: f_hz`` or ``f_hz: {variable: f, unit: Hz}``);
  each is published as a `Scalar` after every step (or with ``type`` a `Setpoint`, `LoadScale` or
  `SwitchState`, so that an FMU can drive a GFM's set-point, a load block or a switch);
- ``subscribe``: FMU input variable → cosim key ``<federate>/<publication>`` (or ``{key: ..., field: ..., unit:
  ..., default: ...}``, ``field`` one number field of any message, ``value`` by default); the latest visible
  value is set before every ``doStep``;
- ``parameters``: FMU parameter → start value, set once after instantiation.

Units come from the modelDescription (a variable's ``unit`` or its declared type's). A ``unit`` written in the
mapping must equal it, and a subscription to another ``kind: fmu`` federate's publication must carry the unit
of the variable it feeds. Every mapping problem (no co-simulation interface, an unknown variable, a causality,
type or unit mismatch) is found by `Fmu.check`, so `cosim validate` and `cosim run` refuse the scenario with
exit 2 before anything starts.

Time: at the grant at t the inputs visible at t (the values published before t, which held over
[t_prev, t)) are set, the FMU is stepped from the previous grant to t (``doStep(t_prev, t - t_prev)``, in
seconds computed from the integer nanoseconds) and its outputs at t are published. At t = 0 nothing is
stepped: the outputs published then are those after initialisation. This is the explicit (Jacobi) coupling of
the Python toys, so an FMU of `toy.area`'s equations reproduces its recorded values exactly
(tests/integration/test_fmu.py). Details: docs/interop.md.

fmpy is imported only when an FMU is read (``pip install "cosim[fmu]"``).
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path
from typing import Any, ClassVar

from pydantic import BaseModel, ConfigDict, Field

from federates.apps.base import App
from federates.engine.federate import Federate, Grant, Input, Publication
from federates.engine.messages import ONE_NUMBER, AnyMessage, OneNumber, one_number
from federates.engine.timing import SECOND
from federates.errors import ScenarioError
from federates.scenario.kinds import find_file

__all__ = ["Fmu", "FmuParams", "describe", "find_fmu", "read_fmu"]

_REAL = {"Real", "Float64", "Float32"}
_INT = {"Integer", "Enumeration", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64"}
_SCALAR_TYPES = _REAL | _INT | {"Boolean"}
_PARAMETER_CAUSALITIES = {"parameter", "structuralParameter"}


class OutputMap(BaseModel):
    model_config = ConfigDict(extra="forbid")

    variable: str = Field(description="FMU output variable")
    type: OneNumber = Field(
        "Scalar", description="message published (Setpoint: a GFM's pset_key, LoadScale: a load block)")
    unit: str | None = Field(None, description="unit the publication carries; must equal the variable's")


class InputMap(BaseModel):
    model_config = ConfigDict(extra="forbid")

    key: str = Field(description="cosim key '<federate>/<publication>' that feeds the variable")
    field: str = Field("value", description="the message's field that feeds it (value: a Scalar's; f_hz of a "
                                            "GfmMeasurement, ...)")
    unit: str | None = Field(None, description="unit of the subscribed value; must equal the variable's")
    default: float | None = Field(None, description="value before the first arrives (default: the variable's "
                                                    "start value)")


class FmuParams(BaseModel):
    model_config = ConfigDict(extra="forbid")

    fmu: str = Field(description="the .fmu file, relative to the scenario file's folder (or absolute)")
    publish: dict[str, str | OutputMap] = Field(default_factory=dict,
                                                description="publication name -> FMU output variable")
    subscribe: dict[str, str | InputMap] = Field(default_factory=dict,
                                                 description="FMU input variable -> '<federate>/<publication>'")
    parameters: dict[str, float | int | bool | str] = Field(default_factory=dict,
                                                            description="FMU parameter -> start value")
    initial: list[str] | None = Field(None, description="publications published at initialisation (default: all)")


def _out(m: str | OutputMap) -> OutputMap:
    return OutputMap(variable=m) if isinstance(m, str) else m


def _in(m: str | InputMap) -> InputMap:
    return InputMap(key=m) if isinstance(m, str) else m


def find_fmu(path: str) -> Path:
    """The FMU file ``path`` names (`federates.scenario.kinds.find_file`)."""
    return find_file(path, "FMU")


def read_fmu(path: Path) -> Any:
    """The fmpy model description of ``path``; `ScenarioError` for a file that is not a readable FMU."""
    try:
        from fmpy import read_model_description
    except ImportError as exc:  # pragma: no cover - the extra is part of the test install
        raise ScenarioError('kind fmu needs fmpy: pip install "cosim[fmu]"') from exc
    try:
        return read_model_description(str(path), validate=False)
    except Exception as exc:  # fmpy raises zipfile, XML and its own errors alike
        raise ScenarioError(f"{path} is not a readable FMU ({type(exc).__name__}: {exc})") from exc


def _start(var: Any) -> float:
    """A scalar variable's start value as a float (0 without one; Boolean starts are 'true'/'false')."""
    start = var.start
    if start is None:
        return 0.0
    if isinstance(start, str) and start.strip().lower() in {"true", "false"}:
        return 1.0 if start.strip().lower() == "true" else 0.0
    return float(start)


def unit_of(var: Any) -> str | None:
    """A variable's unit: its own, else its declared type's."""
    if var.unit:
        return str(var.unit)
    if var.declaredType is not None and var.declaredType.unit:
        return str(var.declaredType.unit)
    return None


def describe(md: Any) -> list[str]:
    """Lines for `cosim fmu-info`: the FMU's interfaces, then each variable's causality, type, unit and start."""
    kinds = [k for k, v in (("co-simulation", md.coSimulation), ("model exchange", md.modelExchange),
                            ("scheduled execution", md.scheduledExecution)) if v is not None]
    head = f"{md.modelName}: FMI {md.fmiVersion}, {', '.join(kinds) or 'no interface'}"
    de = md.defaultExperiment
    if de is not None and de.stepSize is not None:
        head += f", default step {de.stepSize} s"
    rows = [(v.name, v.causality or "local", v.variability or "", v.type, unit_of(v) or "-",
             "" if v.start is None else str(v.start), v.description or "") for v in md.modelVariables]
    titles = ("name", "causality", "variability", "type", "unit", "start", "description")
    widths = [max(len(str(r[i])) for r in [titles, *rows]) for i in range(6)]
    lines = [head, "  ".join(t.ljust(w) for t, w in zip(titles, widths, strict=False)) + "  " + titles[6]]
    lines += ["  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=False)) + "  " + r[6] for r in rows]
    return lines


def _a(word: str) -> str:
    return f"{'an' if word[0] in 'aeiou' else 'a'} {word}"


def _problems(params: FmuParams, md: Any, scenario: Any) -> list[str]:
    problems: list[str] = []
    if md.coSimulation is None:
        what = "model exchange only" if md.modelExchange else "neither co-simulation nor model exchange"
        return [f"{params.fmu} has no co-simulation interface (it is {what}); export it from your tool as an FMI "
                "2.0 or 3.0 co-simulation FMU"]
    if md.fmiVersion is None or md.fmiVersion.split(".")[0] not in {"2", "3"}:
        return [f"{params.fmu} is FMI {md.fmiVersion}; kind fmu runs FMI 2.0 and 3.0 co-simulation FMUs"]
    by_name = {v.name: v for v in md.modelVariables}

    def listed(causalities: set[str]) -> str:
        names = [v.name for v in md.modelVariables if (v.causality or "local") in causalities]
        return ", ".join(names) or "none"

    def lookup(name: str, want: set[str], what: str, where: str) -> Any:
        var = by_name.get(name)
        if var is None:
            problems.append(f"params.{where}: {params.fmu} has no variable {name!r}; its {what}s: {listed(want)}")
            return None
        if (var.causality or "local") not in want:
            problems.append(f"params.{where}: {name!r} is {_a(var.causality or 'local')} of {params.fmu}, not "
                            f"{_a(what)}; its {what}s: {listed(want)}")
            return None
        return var

    def typed(var: Any, where: str, types: set[str]) -> bool:
        if var.type not in types or var.shape:
            problems.append(f"params.{where}: {var.name!r} is of type {var.type}"
                            f"{' (an array)' if var.shape else ''}; map only scalar Real/Float, Integer and Boolean "
                            "variables")
            return False
        return True

    for pub, m in params.publish.items():
        out = _out(m)
        var = lookup(out.variable, {"output"}, "output", f"publish.{pub}")
        if var is not None and typed(var, f"publish.{pub}", _SCALAR_TYPES) and out.unit is not None \
                and out.unit != (unit_of(var) or ""):
            problems.append(f"params.publish.{pub}: unit {out.unit!r}, but {out.variable!r} is in "
                            f"{unit_of(var) or 'no unit'!r}; write unit: {unit_of(var) or 'none'}")
    if params.initial is not None:
        extra = sorted(set(params.initial) - set(params.publish))
        if extra:
            problems.append(f"params.initial: {extra} are not publications of this federate (choose from "
                            f"{', '.join(params.publish) or 'none'})")
    for name, sm in params.subscribe.items():
        inp = _in(sm)
        var = lookup(name, {"input"}, "input", f"subscribe.{name}")
        if var is None or not typed(var, f"subscribe.{name}", _SCALAR_TYPES):
            continue
        unit = unit_of(var) or ""
        if inp.unit is not None and inp.unit != unit:
            problems.append(f"params.subscribe.{name}: unit {inp.unit!r}, but {name!r} is in {unit or 'no unit'!r}; "
                            "convert the value upstream or fix the unit")
        src, _, pub = inp.key.partition("/")
        upstream = _upstream_unit(scenario, src, pub)
        if upstream is not None and upstream != unit:
            problems.append(f"params.subscribe.{name}: {inp.key} is in {upstream or 'no unit'!r} but {name!r} is in "
                            f"{unit or 'no unit'!r}; units must match")
    for name, value in params.parameters.items():
        var = lookup(name, _PARAMETER_CAUSALITIES, "parameter", f"parameters.{name}")
        if var is None:
            continue
        if var.type == "String" and not isinstance(value, str):
            problems.append(f"params.parameters.{name}: {name!r} is a String; give it as a quoted string")
        elif var.type != "String" and not typed(var, f"parameters.{name}", _SCALAR_TYPES):
            continue
        elif var.type != "String" and isinstance(value, str):
            problems.append(f"params.parameters.{name}: {name!r} is of type {var.type}; give a number, not {value!r}")
    return problems


def _upstream_unit(scenario: Any, src: str, pub: str) -> str | None:
    """The unit of ``src/pub`` when ``src`` is another fmu federate of the scenario (None: not known)."""
    spec = scenario.federates.get(src) if scenario is not None else None
    if spec is None or spec.kind != "fmu":
        return None
    try:
        p = FmuParams.model_validate(spec.params)
        md = read_fmu(find_fmu(p.fmu))
    except (ScenarioError, ValueError):
        return None  # (reported against that federate itself)
    m = p.publish.get(pub)
    var = {v.name: v for v in md.modelVariables}.get(_out(m).variable) if m is not None else None
    return None if var is None else (unit_of(var) or "")


class Fmu(App):
    """A co-simulation FMU (FMI 2.0/3.0) stepped with doStep at the federate's period (fmpy)."""

    Params = FmuParams
    io_note: ClassVar[str] = ("inputs and outputs: the FMU's variables mapped in params.subscribe (inputs) and "
                              "params.publish (outputs <federate>/<name>); cosim fmu-info FILE.fmu lists the variables")

    @classmethod
    def check(cls, name: str, params: Any, scenario: Any) -> list[str]:
        try:
            md = read_fmu(find_fmu(params.fmu))
        except ScenarioError as exc:
            return [f"params.fmu: {exc}"]
        return _problems(params, md, scenario)

    def setup(self, fed: Federate) -> None:
        p: FmuParams = self.params
        self.path = find_fmu(p.fmu)
        self.md = read_fmu(self.path)
        problems = _problems(p, self.md, self.scenario)
        if problems:
            raise ScenarioError(problems, source=f"federates.{self.name}")
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.v3 = self.md.fmiVersion.startswith("3")
        self.pubs: list[tuple[Publication[Any], Any, str]] = []
        for pub, m in p.publish.items():
            var, kind = self.vars[_out(m).variable], _out(m).type
            desc = f"{var.name} of {self.path.name}" + (f", {unit_of(var)}" if unit_of(var) else "")
            self.pubs.append((fed.publish(pub, ONE_NUMBER[kind][0], description=desc), var, kind))
        self.ins: list[tuple[Input[AnyMessage], Any, InputMap]] = []
        for name, sm in p.subscribe.items():
            inp, var = _in(sm), self.vars[name]
            default = inp.default if inp.default is not None else _start(var)
            self.ins.append((fed.subscribe(inp.key, AnyMessage, default=AnyMessage(**{inp.field: default})), var,
                             inp))
        self.initial = set(p.publish if p.initial is None else p.initial)
        self.slave: Any = None
        self.unzipped: str | None = None
        self.t_prev = 0

    # ------------------------------------------------------------ FMI calls (fmpy)
    def _get(self, var: Any) -> float:
        kind = self._fmi_type(var)
        return float(getattr(self.slave, f"get{kind}")([var.valueReference])[0])

    def _set(self, var: Any, value: Any) -> None:
        kind = self._fmi_type(var)
        if kind == "Boolean":
            value = bool(value)
        elif kind == "String":
            value = str(value).encode() if not self.v3 else str(value)
        elif kind not in {"Real", "Float64", "Float32"}:
            if float(value) != int(value):
                raise ScenarioError(f"federates.{self.name}: {var.name} is of type {var.type}; {value} is not a whole "
                                    "number")
            value = int(value)
        else:
            value = float(value)
        getattr(self.slave, f"set{kind}")([var.valueReference], [value])

    def _fmi_type(self, var: Any) -> str:
        if not self.v3:
            return "Integer" if var.type == "Enumeration" else str(var.type)
        return "Int64" if var.type == "Enumeration" else str(var.type)

    def _call(self, what: str, fn: Any, *args: Any) -> Any:
        try:
            return fn(*args)
        except Exception as exc:  # fmpy raises FMICallException and OSError (library) alike
            from federates.errors import SimulationError
            raise SimulationError(f"{self.name}: FMU {self.path.name} failed in {what} at t={self.t_prev} ns "
                                  f"({type(exc).__name__}: {exc})") from exc

    def initialize(self, fed: Federate) -> None:
        from fmpy import extract
        from fmpy.fmi2 import FMU2Slave
        from fmpy.fmi3 import FMU3Slave

        p: FmuParams = self.params
        self.unzipped = tempfile.mkdtemp(prefix=f"cosim-fmu-{self.name}-")
        extract(str(self.path), self.unzipped)
        cls = FMU3Slave if self.v3 else FMU2Slave
        guid = self.md.instantiationToken if self.v3 else self.md.guid
        self.slave = self._call("loading", lambda: cls(guid=guid, unzipDirectory=self.unzipped,
                                                       modelIdentifier=self.md.coSimulation.modelIdentifier,
                                                       instanceName=self.name))
        self._call("instantiate", self.slave.instantiate)
        for name, value in p.parameters.items():
            self._call(f"setting {name}", self._set, self.vars[name], value)
        if self.v3:
            self._call("enterInitializationMode", self.slave.enterInitializationMode, None, 0.0)
        else:
            self._call("setupExperiment", self.slave.setupExperiment, None, 0.0)
            self._call("enterInitializationMode", self.slave.enterInitializationMode)
        self._set_inputs()
        self._call("exitInitializationMode", self.slave.exitInitializationMode)
        for pub, var, kind in self.pubs:
            if pub.name in self.initial:
                pub.publish(one_number(kind, self._call(f"reading {var.name}", self._get, var), pub.key))

    def _set_inputs(self) -> None:
        for inp, var, m in self.ins:
            self._call(f"setting {var.name}", self._set, var, inp.get().number_field(m.field, m.key))

    def step(self, fed: Federate, grant: Grant) -> None:
        self._set_inputs()
        if fed.time > self.t_prev:
            # seconds from integer ns: both correctly rounded, so h is the same double every step
            self._call("doStep", self.slave.doStep, self.t_prev / SECOND, (fed.time - self.t_prev) / SECOND)
            self.t_prev = fed.time
        for pub, var, kind in self.pubs:
            pub.publish(one_number(kind, self._call(f"reading {var.name}", self._get, var), pub.key))

    def finish(self, fed: Federate, ok: bool) -> None:
        try:
            if self.slave is not None:
                if ok:
                    self.slave.terminate()
                self.slave.freeInstance()
        except Exception:  # (the run's outcome is decided; the FMU's teardown cannot change it)
            pass
        finally:
            if self.unzipped is not None:
                shutil.rmtree(self.unzipped, ignore_errors=True)
