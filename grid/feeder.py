"""Read an OpenDSS circuit into plain numpy data (buses, element Yprims, loads, the Vsource).

OpenDSS (through opendssdirect.py) is used only to *read* the circuit: it compiles the master file, applies
fixed regulator taps and builds each element's primitive admittance ``Yprim``. The power flow itself is ours
(`grid.solver`), so nothing here calls an OpenDSS solution.

A private opendssdirect context is used, so loading a feeder never clobbers a circuit the caller may hold
in the process-wide OpenDSS engine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "IEEE123_MASTER",
    "KERSTING_TAPS",
    "Bus",
    "Element",
    "Feeder",
    "FeederLoad",
    "VSource",
    "load_feeder",
]

#: The shipped IEEE 123-node master file (see ``grid/data/ieee123/PROVENANCE.md``).
IEEE123_MASTER: Path = Path(__file__).resolve().parent / "data" / "ieee123" / "IEEE123Master.dss"

_TAP_STEP = 0.00625
#: Kersting's published fixed taps of the IEEE 123-node feeder (tap of the regulated winding, pu).
KERSTING_TAPS: dict[str, float] = {
    name: 1.0 + _TAP_STEP * steps
    for name, steps in {
        "reg1a": 7,
        "reg2a": -1,
        "reg3a": 0,
        "reg3c": -1,
        "reg4a": 8,
        "reg4b": 1,
        "reg4c": 5,
    }.items()
}

_BRANCH_CLASSES = {"line", "transformer", "capacitor", "reactor"}
# controls and meters: taps and capacitor states stay as compiled/set, meters measure nothing we need
_IGNORED_CLASSES = {
    "regcontrol",
    "capcontrol",
    "swtcontrol",
    "fuse",
    "relay",
    "recloser",
    "energymeter",
    "monitor",
    "sensor",
}
_LOAD_MODELS = {1, 2, 5}


@dataclass(frozen=True)
class Bus:
    """A bus: OpenDSS name (lower case), line-to-neutral voltage base (kV, 0 if unset) and its nodes."""

    name: str
    kv_base_ln: float
    nodes: tuple[int, ...]


@dataclass(frozen=True, eq=False)
class Element:
    """A passive element stamped into Ybus through its primitive admittance.

    ``conductors[k] = (bus, node)`` names the network node of Yprim row/column ``k``; node 0 is ground.
    """

    name: str
    kind: str
    conductors: tuple[tuple[str, int], ...]
    yprim: np.ndarray
    is_switch: bool = False
    closed: bool = True


@dataclass(frozen=True)
class FeederLoad:
    """An OpenDSS Load as the solver needs it.

    ``terminals`` lists the elementary load branches as (node_a, node_b) on ``bus`` (0 = ground): one per
    phase for wye, one per phase pair for delta. ``kv`` is the OpenDSS rated kV (LN for 1-phase wye, LL
    otherwise). ``kw``/``kvar`` include the circuit's ``LoadMult``, as an OpenDSS snapshot solve uses them.
    """

    name: str
    bus: str
    terminals: tuple[tuple[int, int], ...]
    conn: str
    kw: float
    kvar: float
    model: int
    kv: float
    vminpu: float
    vmaxpu: float
    vlowpu: float

    @property
    def v_rated(self) -> float:
        """Rated voltage across each load branch (V), following OpenDSS's rule for ``kV``."""
        if self.conn == "wye" and len(self.terminals) > 1:
            return self.kv * 1000.0 / math.sqrt(3.0)
        return self.kv * 1000.0


@dataclass(frozen=True, eq=False)
class VSource:
    """The Thevenin source: phase nodes on ``bus``, its series admittance ``y`` (S) and EMF ``e`` (V, LN)."""

    name: str
    bus: str
    nodes: tuple[int, ...]
    y: np.ndarray
    e: np.ndarray


@dataclass(frozen=True, eq=False)
class Feeder:
    """Everything read from an OpenDSS circuit, in OpenDSS's order (buses as ``Circuit.AllBusNames``)."""

    path: Path
    buses: tuple[Bus, ...]
    elements: tuple[Element, ...]
    loads: tuple[FeederLoad, ...]
    vsource: VSource
    taps: dict[str, float] = field(default_factory=dict)


def _yprim(dss: Any) -> np.ndarray:
    raw = np.asarray(dss.CktElement.YPrim(), dtype=np.float64)
    n = math.isqrt(raw.size // 2)
    return (raw[0::2] + 1j * raw[1::2]).reshape(n, n)


def _conductors(dss: Any) -> tuple[tuple[str, int], ...]:
    """(bus, node) per Yprim row, from the element's bus names and node order."""
    ce = dss.CktElement
    buses = [b.split(".")[0].lower() for b in ce.BusNames()]
    order = list(ce.NodeOrder())
    ncond = ce.NumConductors()
    out = []
    for k, node in enumerate(order):
        out.append((buses[k // ncond], int(node)))
    return tuple(out)


def _property_float(dss: Any, prop: str) -> float:
    dss.Text.Command(f"? {prop}")
    return float(dss.Text.Result())


def _load_terminals(
    conductors: tuple[tuple[str, int], ...], phases: int, delta: bool
) -> tuple[tuple[int, int], ...]:
    nodes = [n for _, n in conductors]
    if delta:
        if phases == 1:
            return ((nodes[0], nodes[1]),)
        if phases == 3:
            return ((nodes[0], nodes[1]), (nodes[1], nodes[2]), (nodes[2], nodes[0]))
        raise ValueError(f"{phases}-phase delta loads are not supported (use 1 or 3 phases)")
    neutral = nodes[phases] if len(nodes) > phases else 0
    return tuple((nodes[k], neutral) for k in range(phases))


def _set_taps(dss: Any, taps: dict[str, float]) -> list[str]:
    problems: list[str] = []
    tr = dss.Transformers
    names = set(tr.AllNames())
    winding = {}
    rc = dss.RegControls
    for reg in rc.AllNames():
        rc.Name(reg)
        winding[rc.Transformer().lower()] = rc.Winding()
    for name, tap in taps.items():
        key = name.lower()
        if key not in names:
            problems.append(f"tap given for unknown transformer {name!r}")
            continue
        tr.Name(key)
        wdg = winding.get(key, 2)
        tr.Wdg(wdg)
        if not (math.isfinite(tap) and tr.MinTap() <= tap <= tr.MaxTap()):
            problems.append(f"tap {tap!r} of {name!r} outside its range [{tr.MinTap()}, {tr.MaxTap()}] pu")
            continue
        tr.Tap(float(tap))
    return problems


def load_feeder(master_dss: Path | str | None = None, *, taps: dict[str, float] | None = None) -> Feeder:
    """Compile an OpenDSS master file and extract the network data.

    ``master_dss`` defaults to the shipped IEEE 123-node feeder, whose ``taps`` then default to
    `KERSTING_TAPS` (the reference solution's fixed taps). For another file ``taps=None`` keeps the taps as
    compiled. Regulator controls are not simulated: taps stay where they are set.

    Raises ``ValueError`` (all problems at once) for a missing file, OpenDSS errors, unsupported elements
    (generators, PV, storage, ...), unsupported load models or a missing/odd Vsource.
    """
    import opendssdirect  # noqa: PLC0415 -- lazy: importing OpenDSS costs ~0.3 s, only readers need it

    path = Path(IEEE123_MASTER if master_dss is None else master_dss).resolve()
    if not path.is_file():
        raise ValueError(f"OpenDSS master file not found: {path}")
    if taps is None:
        taps = dict(KERSTING_TAPS) if path == IEEE123_MASTER else {}

    dss = opendssdirect.NewContext()
    dss.Basic.AllowChangeDir(False)
    try:
        dss.Text.Command("Clear")
        dss.Text.Command(f'Compile "{path}"')
    except Exception as exc:  # opendssdirect raises its own DSSException type
        raise ValueError(f"OpenDSS could not compile {path}: {exc}") from exc
    problems = _set_taps(dss, taps)
    if problems:
        raise ValueError("; ".join(problems))
    dss.Solution.BuildYMatrix(2, False)  # recompute every Yprim (taps changed)

    buses = []
    for name in dss.Circuit.AllBusNames():
        dss.Circuit.SetActiveBus(name)
        buses.append(Bus(name.lower(), float(dss.Bus.kVBase()), tuple(int(n) for n in dss.Bus.Nodes())))

    elements: list[Element] = []
    loads: list[FeederLoad] = []
    sources: list[VSource] = []
    load_mult = float(dss.Solution.LoadMult())  # a snapshot solve scales every load by it
    for full in dss.Circuit.AllElementNames():
        cls, _, name = full.partition(".")
        cls = cls.lower()
        name = name.lower()
        if cls in _IGNORED_CLASSES:
            continue
        dss.Circuit.SetActiveElement(full)
        if not dss.CktElement.Enabled():
            continue
        if cls in _BRANCH_CLASSES:
            is_switch = False
            closed = True
            if cls == "line":
                dss.Lines.Name(name)
                is_switch = bool(dss.Lines.IsSwitch())
                dss.Circuit.SetActiveElement(full)
            if is_switch:
                nterm = dss.CktElement.NumTerminals()
                closed = not any(dss.CktElement.IsOpen(t, 0) for t in range(1, nterm + 1))
                if not closed:  # read the closed-switch Yprim; our Network applies the state itself
                    for t in range(1, nterm + 1):
                        dss.CktElement.Close(t, 0)
                    dss.Solution.BuildYMatrix(2, False)
                    dss.Circuit.SetActiveElement(full)
            elements.append(Element(name, cls, _conductors(dss), _yprim(dss), is_switch, closed))
        elif cls == "load":
            dss.Loads.Name(name)
            model = int(dss.Loads.Model())
            if model not in _LOAD_MODELS:
                problems.append(f"load {name}: model {model} unsupported (1 const PQ, 2 const Z, 5 const I)")
                continue
            cond = _conductors(dss)
            phases = int(dss.Loads.Phases())
            delta = bool(dss.Loads.IsDelta())
            try:
                terms = _load_terminals(cond, phases, delta)
            except ValueError as exc:
                problems.append(f"load {name}: {exc}")
                continue
            loads.append(
                FeederLoad(
                    name=name,
                    bus=cond[0][0],
                    terminals=terms,
                    conn="delta" if delta else "wye",
                    kw=float(dss.Loads.kW()) * load_mult,
                    kvar=float(dss.Loads.kvar()) * load_mult,
                    model=model,
                    kv=float(dss.Loads.kV()),
                    vminpu=float(dss.Loads.Vminpu()),
                    vmaxpu=float(dss.Loads.Vmaxpu()),
                    vlowpu=_property_float(dss, f"load.{name}.vlowpu"),
                )
            )
        elif cls == "vsource":
            cond = _conductors(dss)
            y = _yprim(dss)
            dss.Vsources.Name(name)
            nph = int(dss.Vsources.Phases())
            ncond = dss.CktElement.NumConductors()
            if nph != 3 or any(node != 0 for _, node in cond[ncond:]):
                problems.append(f"vsource {name}: only grounded 3-phase Vsources are supported")
                continue
            vmag = dss.Vsources.PU() * dss.Vsources.BasekV() * 1000.0 / math.sqrt(3.0)
            ang = math.radians(dss.Vsources.AngleDeg())
            e = vmag * np.exp(1j * (ang - np.arange(nph) * 2.0 * math.pi / 3.0))
            sources.append(
                VSource(name, cond[0][0], tuple(n for _, n in cond[:nph]), y[:nph, :nph].copy(), e)
            )
        else:
            problems.append(f"element {full}: class {cls!r} not supported")
    if len(sources) != 1:
        problems.append(f"expected exactly one Vsource, found {len(sources)}")
    if problems:
        raise ValueError(f"{path.name}: " + "; ".join(problems))
    dss.Text.Command("Clear")
    return Feeder(path, tuple(buses), tuple(elements), tuple(loads), sources[0], dict(taps))
