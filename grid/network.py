"""Three-phase network topology: node indexing, switch states, islands and the bus admittance matrix.

A node is one (bus, phase) pair; phases are the OpenDSS node numbers (1 = a, 2 = b, 3 = c). Every passive
element is kept as its primitive admittance on a list of nodes (-1 = ground), so OpenDSS lines, regulators and
the delta-delta XFM1 are stamped exactly as OpenDSS builds them. Names (buses, switches, loads) are
case-insensitive, as in OpenDSS, and stored in lower case.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

if TYPE_CHECKING:
    from grid.feeder import Feeder, VSource

__all__ = ["Branch", "Load", "Network", "NetworkBuilder", "Source"]

_LOAD_MODELS = (1, 2, 5)


@dataclass(frozen=True, eq=False)
class Branch:
    """A passive element: ``yprim`` (S) over network node indices ``nodes`` (-1 = ground)."""

    name: str
    kind: str
    nodes: np.ndarray
    yprim: np.ndarray
    is_switch: bool = False


@dataclass(frozen=True)
class Load:
    """A ZIP load as OpenDSS defines it.

    ``branches`` are node-index pairs (-1 = ground); the load's power is shared equally between them and each
    branch is rated ``v_rated`` volts. ``model``: 1 constant PQ, 2 constant Z, 5 constant current magnitude.
    Between ``vminpu`` and ``vmaxpu`` the model holds; above, a model 1/5 load becomes the constant impedance
    that matches it at the limit; below, its current falls linearly to the nominal-Z current at ``vlowpu``
    and is nominal Z under it (OpenDSS's load behaviour, reproduced so results match OpenDSS).
    """

    name: str
    bus: str
    branches: tuple[tuple[int, int], ...]
    p_w: float
    q_var: float
    model: int
    v_rated: float
    conn: str = "wye"
    vminpu: float = 0.95
    vmaxpu: float = 1.05
    vlowpu: float = 0.50

    def __post_init__(self) -> None:
        problems = []
        if self.model not in _LOAD_MODELS:
            problems.append(f"model {self.model} (use 1 const PQ, 2 const Z, 5 const I)")
        if not (math.isfinite(self.p_w) and math.isfinite(self.q_var)):
            problems.append(f"non-finite power {self.p_w} W, {self.q_var} var")
        if not (math.isfinite(self.v_rated) and self.v_rated > 0):
            problems.append(f"rated voltage {self.v_rated} V must be > 0")
        if not (0.0 <= self.vlowpu < self.vminpu < self.vmaxpu) or not math.isfinite(self.vmaxpu):
            problems.append(
                f"need 0 <= vlowpu < vminpu < vmaxpu, got {self.vlowpu}, {self.vminpu}, {self.vmaxpu}"
            )
        if self.conn not in ("wye", "delta"):
            problems.append(f"conn {self.conn!r} (use 'wye' or 'delta')")
        if not self.branches:
            problems.append("no branches")
        if problems:
            raise ValueError(f"load {self.name}: " + "; ".join(problems))


@dataclass(frozen=True, eq=False)
class Source:
    """A stiff Thevenin source: EMF ``e`` (V, LN) behind series admittance ``y`` (S) at ``nodes``."""

    name: str
    bus: str
    nodes: np.ndarray
    y: np.ndarray
    e: np.ndarray

    def norton_current(self) -> np.ndarray:
        """Norton current (A) injected at ``nodes``: ``y @ e``."""
        return self.y @ self.e


class _SwitchView(Mapping[str, bool]):
    """Read-only, case-insensitive view of the switch states."""

    def __init__(self, states: dict[str, bool]) -> None:
        self._states = states

    def __getitem__(self, name: str) -> bool:
        return self._states[name.lower()]

    def __iter__(self) -> Iterator[str]:
        return iter(self._states)

    def __len__(self) -> int:
        return len(self._states)

    def __repr__(self) -> str:
        return f"switches({self._states!r})"


class Network:
    """Nodes, passive elements, switch states and loads of one feeder.

    ``version`` increases on every topology change (a switch operation) so a solver knows when its cached
    factorisation is stale.
    """

    def __init__(
        self,
        buses: Sequence[tuple[str, float, Sequence[int]]],
        branches: Sequence[Branch],
        loads: Sequence[Load] = (),
        *,
        switch_states: Mapping[str, bool] | None = None,
        source: Source | None = None,
    ) -> None:
        """``buses``: (name, LN voltage base in V (0 if unknown), phases) in display order."""
        self._bus_names: list[str] = []
        self._bus_nodes: dict[str, np.ndarray] = {}
        self._node: dict[tuple[str, int], int] = {}
        vbase: list[float] = []
        node_bus: list[str] = []
        node_phase: list[int] = []
        problems: list[str] = []
        for name, v_ln, phases in buses:
            key = name.lower()
            if key in self._bus_nodes:
                problems.append(f"duplicate bus {name!r}")
                continue
            if not (math.isfinite(v_ln) and v_ln >= 0):
                problems.append(f"bus {name!r}: voltage base {v_ln} must be >= 0")
            idx = []
            for ph in sorted(set(phases)):
                if ph <= 0:
                    problems.append(f"bus {name!r}: phase {ph} must be >= 1 (0 is ground)")
                    continue
                self._node[(key, ph)] = len(vbase)
                idx.append(len(vbase))
                vbase.append(float(v_ln))
                node_bus.append(key)
                node_phase.append(ph)
            self._bus_names.append(key)
            self._bus_nodes[key] = np.asarray(idx, dtype=np.int64)
        self.n_nodes: int = len(vbase)
        #: Line-to-neutral voltage base of each node (V; 0 where the feeder defines none).
        self.v_base: np.ndarray = np.asarray(vbase)
        self.node_bus: tuple[str, ...] = tuple(node_bus)
        self.node_phase: np.ndarray = np.asarray(node_phase, dtype=np.int64)

        names: set[str] = set()
        for br in branches:
            if br.name.lower() in names:
                problems.append(f"duplicate element name {br.name!r}")
            names.add(br.name.lower())
            m = len(br.nodes)
            if br.yprim.shape != (m, m):
                problems.append(f"{br.name}: yprim shape {br.yprim.shape} does not match {m} nodes")
            elif not np.all(np.isfinite(br.yprim)):
                problems.append(f"{br.name}: yprim not finite")
            if np.any((br.nodes < -1) | (br.nodes >= self.n_nodes)):
                problems.append(f"{br.name}: node index out of range")
        self.branches: tuple[Branch, ...] = tuple(branches)
        self._states: dict[str, bool] = {b.name.lower(): True for b in branches if b.is_switch}
        for name, closed in (switch_states or {}).items():
            if name.lower() not in self._states:
                problems.append(f"unknown switch {name!r}")
            else:
                self._states[name.lower()] = bool(closed)
        for ld in loads:
            for a, b in ld.branches:
                if not (-1 <= a < self.n_nodes and -1 <= b < self.n_nodes) or a == b:
                    problems.append(f"load {ld.name}: bad branch nodes ({a}, {b})")
        self.loads: tuple[Load, ...] = tuple(loads)
        self.source: Source | None = source
        if problems:
            raise ValueError("invalid network: " + "; ".join(problems))
        self.version: int = 0
        self._islands_cache: tuple[int, np.ndarray] | None = None
        self._build_patterns()

    # ----- construction helpers
    def _build_patterns(self) -> None:
        """Precompute COO entries of every element and the node-to-node edges used for island detection."""
        rows, cols, vals, owner = [], [], [], []
        erow, ecol, eowner = [], [], []
        for k, br in enumerate(self.branches):
            keep = np.flatnonzero(br.nodes >= 0)
            nodes = br.nodes[keep]
            y = br.yprim[np.ix_(keep, keep)]
            r, c = np.meshgrid(nodes, nodes, indexing="ij")
            nz = y != 0
            rows.append(r[nz])
            cols.append(c[nz])
            vals.append(y[nz])
            owner.append(np.full(int(nz.sum()), k))
            edge = nz & (r != c)
            erow.append(r[edge])
            ecol.append(c[edge])
            eowner.append(np.full(int(edge.sum()), k))

        def cat(parts: list[np.ndarray], dtype: type) -> np.ndarray:
            return np.concatenate(parts).astype(dtype) if parts else np.zeros(0, dtype)

        self._y_rows = cat(rows, np.int64)
        self._y_cols = cat(cols, np.int64)
        self._y_vals = cat(vals, np.complex128)
        self._y_owner = cat(owner, np.int64)
        self._e_rows = cat(erow, np.int64)
        self._e_cols = cat(ecol, np.int64)
        self._e_owner = cat(eowner, np.int64)
        self._switch_index = {b.name.lower(): k for k, b in enumerate(self.branches) if b.is_switch}

    @classmethod
    def from_feeder(cls, feeder: Feeder) -> Network:
        """Build the network of an OpenDSS feeder read by `grid.feeder.load_feeder`."""
        # same ordering rule as __init__: buses in feeder order, phases sorted; node 0 is ground
        buses = [(b.name, b.kv_base_ln * 1000.0, sorted({n for n in b.nodes if n > 0})) for b in feeder.buses]
        index: dict[tuple[str, int], int] = {}
        for name, _, phases in buses:
            for ph in phases:
                index[(name, ph)] = len(index)

        def idx(bus: str, node: int) -> int:
            return -1 if node == 0 else index[(bus, node)]

        branches = [
            Branch(
                e.name,
                e.kind,
                np.asarray([idx(b, n) for b, n in e.conductors], dtype=np.int64),
                e.yprim,
                e.is_switch,
            )
            for e in feeder.elements
        ]
        loads = [
            Load(
                name=ld.name,
                bus=ld.bus,
                branches=tuple((idx(ld.bus, a), idx(ld.bus, b)) for a, b in ld.terminals),
                p_w=ld.kw * 1000.0,
                q_var=ld.kvar * 1000.0,
                model=ld.model,
                v_rated=ld.v_rated,
                conn=ld.conn,
                vminpu=ld.vminpu,
                vmaxpu=ld.vmaxpu,
                vlowpu=ld.vlowpu,
            )
            for ld in feeder.loads
        ]
        states = {e.name: e.closed for e in feeder.elements if e.is_switch}
        return cls(buses, branches, loads, switch_states=states, source=_source(feeder.vsource, idx))

    # ----- indexing
    @property
    def buses(self) -> tuple[str, ...]:
        """Bus names in feeder order."""
        return tuple(self._bus_names)

    def node(self, bus: str, phase: int) -> int:
        """Index of node (bus, phase); ``KeyError`` if the bus has no such phase."""
        try:
            return self._node[(bus.lower(), int(phase))]
        except KeyError:
            raise KeyError(f"bus {bus!r} has no phase {phase}") from None

    def bus_nodes(self, bus: str) -> np.ndarray:
        """Node indices of ``bus``, ordered by phase (a, b, c)."""
        try:
            return self._bus_nodes[bus.lower()].copy()
        except KeyError:
            raise KeyError(f"unknown bus {bus!r}") from None

    # ----- switches and islands
    @property
    def switches(self) -> Mapping[str, bool]:
        """Switch name -> closed (read-only, case-insensitive); change with `set_switch`."""
        return _SwitchView(self._states)

    def set_switch(self, name: str, closed: bool) -> None:
        """Open or close a switch; bumps `version` when the state changes."""
        key = name.lower()
        if key not in self._states:
            raise KeyError(f"unknown switch {name!r}; switches: {sorted(self._states)}")
        if self._states[key] != bool(closed):
            self._states[key] = bool(closed)
            self.version += 1

    def _closed_mask(self) -> np.ndarray:
        mask = np.ones(len(self.branches), dtype=bool)
        for name, closed in self._states.items():
            mask[self._switch_index[name]] = closed
        return mask

    def islands(self) -> np.ndarray:
        """Island label of every node (connected components over the closed elements)."""
        if self._islands_cache is not None and self._islands_cache[0] == self.version:
            return self._islands_cache[1]
        keep = self._closed_mask()[self._e_owner]
        adj = sp.coo_matrix(
            (np.ones(int(keep.sum())), (self._e_rows[keep], self._e_cols[keep])),
            shape=(self.n_nodes, self.n_nodes),
        )
        _, labels = connected_components(adj, directed=False)
        labels.setflags(write=False)
        self._islands_cache = (self.version, labels)
        return labels

    def energized(self, source_nodes: Iterable[int] | np.ndarray) -> np.ndarray:
        """Boolean per node: in an island that contains at least one of ``source_nodes``."""
        src = np.asarray(list(source_nodes) if not isinstance(source_nodes, np.ndarray) else source_nodes)
        src = src.astype(np.int64).ravel()
        if np.any((src < 0) | (src >= self.n_nodes)):
            raise ValueError(f"source node index out of range 0..{self.n_nodes - 1}: {src}")
        labels = self.islands()
        return np.isin(labels, labels[src])

    def ybus(self) -> sp.csc_matrix:
        """Bus admittance matrix (S) of the closed elements; loads and sources are not included."""
        keep = self._closed_mask()[self._y_owner]
        return sp.csc_matrix(
            (self._y_vals[keep], (self._y_rows[keep], self._y_cols[keep])),
            shape=(self.n_nodes, self.n_nodes),
        )


def _source(vs: VSource, idx: object) -> Source:
    nodes = np.asarray([idx(vs.bus, n) for n in vs.nodes], dtype=np.int64)  # type: ignore[operator]
    return Source(vs.name, vs.bus, nodes, vs.y, vs.e)


class NetworkBuilder:
    """Programmatic construction of small test feeders (e.g. GridLAB-D's 3-bus droop case).

    All values are SI: volts line-to-neutral, ohms and siemens *per element* (not per length), watts, vars.
    """

    def __init__(self) -> None:
        self._buses: list[tuple[str, float, tuple[int, ...]]] = []
        self._bus_phases: dict[str, tuple[int, ...]] = {}
        self._bus_vln: dict[str, float] = {}
        self._elements: list[tuple[str, str, str, str, tuple[int, ...], np.ndarray, np.ndarray | None]] = []
        self._switch_closed: dict[str, bool] = {}
        self._loads: list[tuple[str, str, float, float, int, str, tuple[int, ...], float | None]] = []
        self._names: set[str] = set()

    def _new_name(self, name: str) -> str:
        """Check that ``name`` is free (it is registered once the element is valid)."""
        key = name.lower()
        if key in self._names:
            raise ValueError(f"duplicate element name {name!r}")
        return key

    def _phases(self, bus: str, phases: Sequence[int] | None) -> tuple[int, ...]:
        key = bus.lower()
        if key not in self._bus_phases:
            raise ValueError(f"unknown bus {bus!r}; add_bus it first")
        if phases is None:
            return self._bus_phases[key]
        ph = tuple(int(p) for p in phases)
        missing = set(ph) - set(self._bus_phases[key])
        if missing or len(set(ph)) != len(ph) or not ph:
            raise ValueError(f"phases {ph} not all present (once) on bus {bus!r} {self._bus_phases[key]}")
        return ph

    def add_bus(self, name: str, v_ln: float, phases: Sequence[int] = (1, 2, 3)) -> NetworkBuilder:
        """Add a bus with nominal line-to-neutral voltage ``v_ln`` (V)."""
        key = name.lower()
        if key in self._bus_phases:
            raise ValueError(f"duplicate bus {name!r}")
        if not (math.isfinite(v_ln) and v_ln > 0):
            raise ValueError(f"bus {name!r}: v_ln must be > 0 V, got {v_ln}")
        ph = tuple(sorted(int(p) for p in phases))
        if not ph or len(set(ph)) != len(ph) or any(p < 1 for p in ph):
            raise ValueError(f"bus {name!r}: phases must be distinct numbers >= 1, got {tuple(phases)}")
        self._buses.append((key, float(v_ln), ph))
        self._bus_phases[key] = ph
        self._bus_vln[key] = float(v_ln)
        return self

    def add_line(
        self,
        name: str,
        bus1: str,
        bus2: str,
        z_ohm_3x3: np.ndarray | Sequence[Sequence[complex]],
        y_shunt_3x3: np.ndarray | Sequence[Sequence[complex]] | None = None,
        *,
        phases: Sequence[int] | None = None,
    ) -> NetworkBuilder:
        """Add a pi-model line: series impedance ``z`` (Ω, k×k) and total shunt admittance (S, half per end).

        ``phases`` defaults to the phases common to both buses; ``k`` is their number.
        """
        key = self._new_name(name)
        if phases is None:
            common = tuple(p for p in self._phases(bus1, None) if p in self._phases(bus2, None))
            ph = common
        else:
            ph = self._phases(bus1, phases)
            self._phases(bus2, phases)
        z = np.asarray(z_ohm_3x3, dtype=complex)
        k = len(ph)
        if z.shape != (k, k):
            raise ValueError(f"line {name!r}: z must be {k}x{k} for phases {ph}, got shape {z.shape}")
        if not np.all(np.isfinite(z)) or np.linalg.cond(z) > 1e12:
            raise ValueError(f"line {name!r}: z must be finite and non-singular")
        ysh = None
        if y_shunt_3x3 is not None:
            ysh = np.asarray(y_shunt_3x3, dtype=complex)
            if ysh.shape != (k, k) or not np.all(np.isfinite(ysh)):
                raise ValueError(f"line {name!r}: y_shunt must be a finite {k}x{k} matrix")
        self._elements.append((key, "line", bus1.lower(), bus2.lower(), ph, z, ysh))
        self._names.add(key)
        return self

    def add_switch(
        self,
        name: str,
        bus1: str,
        bus2: str,
        closed: bool = True,
        *,
        phases: Sequence[int] | None = None,
        r_ohm: float = 1e-3,
    ) -> NetworkBuilder:
        """Add a switch, modelled (as OpenDSS's IEEE 123 switches) as a short resistive line of ``r_ohm``."""
        if not (math.isfinite(r_ohm) and r_ohm > 0):
            raise ValueError(f"switch {name!r}: r_ohm must be > 0, got {r_ohm}")
        key = self._new_name(name)
        common = tuple(p for p in self._phases(bus1, None) if p in self._phases(bus2, None))
        ph = common if phases is None else self._phases(bus1, phases)
        if phases is not None:
            self._phases(bus2, phases)
        z = np.eye(len(ph), dtype=complex) * r_ohm
        self._elements.append((key, "switch", bus1.lower(), bus2.lower(), ph, z, None))
        self._switch_closed[key] = bool(closed)
        self._names.add(key)
        return self

    def add_load(  # noqa: PLR0917 -- positional order fixed by docs/grid-api.md
        self,
        name: str,
        bus: str,
        p_w: float,
        q_var: float,
        model: int = 1,
        conn: str = "wye",
        phases: Sequence[int] | None = None,
        *,
        v_rated: float | None = None,
    ) -> NetworkBuilder:
        """Add a ZIP load (total ``p_w``/``q_var`` shared equally between its phases).

        Wye: one branch per phase to ground, rated at the bus LN voltage. Delta: three phases give the three
        line-to-line branches, two phases one branch; rated at √3 × LN. ``v_rated`` overrides the rating (V).
        """
        key = self._new_name(name)
        ph = self._phases(bus, phases)
        if conn not in ("wye", "delta"):
            raise ValueError(f"load {name!r}: conn must be 'wye' or 'delta', got {conn!r}")
        if conn == "delta" and len(ph) not in (2, 3):
            raise ValueError(f"load {name!r}: a delta load needs 2 or 3 phases, got {ph}")
        self._loads.append((key, bus.lower(), float(p_w), float(q_var), int(model), conn, ph, v_rated))
        self._names.add(key)
        return self

    def build(self) -> Network:
        """Assemble the `Network` (validates every element)."""
        index: dict[tuple[str, int], int] = {}
        for name, _, phases in self._buses:
            for p in phases:
                index[(name, p)] = len(index)
        branches = []
        for name, kind, b1, b2, ph, z, ysh in self._elements:
            ys = np.linalg.inv(z)
            k = len(ph)
            y = np.block([[ys, -ys], [-ys, ys]])
            if ysh is not None:
                y[:k, :k] += ysh / 2
                y[k:, k:] += ysh / 2
            nodes = np.asarray([index[(b1, p)] for p in ph] + [index[(b2, p)] for p in ph], dtype=np.int64)
            branches.append(Branch(name, kind, nodes, y, is_switch=kind == "switch"))
        loads = []
        for name, bus, p_w, q_var, model, conn, ph, v_rated in self._loads:
            v_ln = self._bus_vln[bus]
            if conn == "wye":
                br = tuple((index[(bus, p)], -1) for p in ph)
                vr = v_ln if v_rated is None else v_rated
            else:
                pairs = [(ph[0], ph[1]), (ph[1], ph[2]), (ph[2], ph[0])] if len(ph) == 3 else [(ph[0], ph[1])]
                br = tuple((index[(bus, a)], index[(bus, b)]) for a, b in pairs)
                vr = math.sqrt(3.0) * v_ln if v_rated is None else v_rated
            loads.append(Load(name, bus, br, p_w, q_var, model, float(vr), conn=conn))
        return Network(self._buses, branches, loads, switch_states=self._switch_closed)
