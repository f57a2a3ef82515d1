"""Phasor-domain dynamic simulation of an islanded/networked microgrid, stepped like GridLAB-D deltamode.

Per step of ``dt`` (1 ms by default), as GridLAB-D does (physics.md §3; ``gldcore/deltamode.cpp``):

1. apply the events scheduled in (t − dt, t] (switching, load steps, set-points, re-dispatch); if the network
   changed, re-solve it with the present source states, so that the predictor senses the new network (this is
   what makes GridLAB-D's first post-event sample move, see ``tests/data/gridlabd/ref_gfm_step.csv``);
2. predictor: every source takes a forward-Euler step from the terminal voltages of the latest solve;
3. network solve with the predicted Norton currents;
4. corrector: trapezoidal step using the predictor's derivatives and the new voltages;
5. network solve with the corrected Norton currents — its voltages feed the next predictor.

Sources are Norton equivalents: the GFM filter admittance and the diesel subtransient admittance are stamped
once on the bus (``NetworkSolver.set_shunt``), so the solver's LU is reused; only the injections change.
GFLs are current sources.  Bus frequency is GridLAB-D's FM_SIMPLE: the per-phase angle derivative of the bus
voltage through a first-order filter (``bus_freq_tf``), averaged over the phases.

The simulation is initialised from a power flow in which every source already is its dynamic Norton model
(balanced current behind its own admittance): sources given ``p0_w=None`` hold the positive-sequence voltage
of their bus at ``v_set`` pu, angle 0 (GridLAB-D SWING bus), the others (and all GFLs) deliver (p0, q0); the
device states are then set from that solution, which is therefore an exact equilibrium even on an unbalanced
feeder.  Collapse (no convergence, a solver exception, frequency or voltage outside physical ranges,
non-finite numbers, an energised island whose every voltage source tripped) is reported in :class:`GridOutputs`
with its `CollapseCause`, never raised, and ends the run (docs/physics.md, "Collapse").

Optional, off by default (a run without them is bit-identical): a definite-time UF/OF/UV/OV relay per GFM or
diesel (``protection=`` on its source spec, `grid.devices.protection`), checked after the corrector solve; a
trip removes the source's injection and admittance before the next step.  Frequency dependence and cold-load
pick-up of load blocks (``load_dynamics=``, `grid.loads`), set as load multipliers before each step's solves.

With ``substation=True`` the network's Vsource is a stiff 60 Hz source (constant EMF behind its admittance),
the swing of its island in the initialising power flow; opening the switch next to it islands the feeder.

Hot path: the step solves with ``NetworkSolver.solve_observed`` (voltages at the source and monitored nodes
and the load-branch voltages only; the full vector is built on demand by ``voltages()``), warm-started by
extrapolating the previous steps' solutions (so that most solves converge at their first evaluation; the
tolerance is the solver's), and the device banks run scalar kernels on Python floats (numpy's per-call overhead
dominates for a handful of devices).

Events due at t act in the step that ends at the first grid time ≥ t, so the sample at t already shows them
(as GridLAB-D's players do); GFM set-points given as ``GridInputs`` act from the first step of the call.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from grid.devices._common import W_REF
from grid.devices.diesel import DieselBank, DieselParams
from grid.devices.gfl import GflBank, GflParams
from grid.devices.gfm import GfmBank, GfmParams
from grid.devices.protection import ProtectionRelay, SourceProtection, SourceTrip, relays_for
from grid.devices.ride_through import TripEvent
from grid.loads import F0_HZ, LoadBlocks, LoadDynamics

__all__ = [
    "Collapse",
    "CollapseCause",
    "DieselSource",
    "Event",
    "GflRefStep",
    "GflSource",
    "GfmSource",
    "GridInputs",
    "GridOutputs",
    "GridSim",
    "LoadDynamics",
    "LoadStep",
    "PowerFlowError",
    "PsetStep",
    "Redispatch",
    "SourceProtection",
    "SourceTrip",
    "StepReport",
    "SubstationSource",
    "SwitchEvent",
]

NS_PER_S = 1_000_000_000

_dot = np.dot  # (for the step's small products: the same BLAS call as ``@``, without the gufunc overhead)
_BUS_FREQ_SCALAR_MAX = 12  # monitored nodes up to which the bus-frequency filter runs on Python numbers
_ZERO3 = (0j, 0j, 0j)  # the Norton current of a tripped source
_RELIMIT_MAX_PASSES = 50  # network re-solves per solve for the GFMs' current limit (`GridSim._limit_gfms`)
# an island's warm-start frame turns once its frequency is this far from 60 Hz (`GridSim._advance_frame`): at
# 0.2 Hz a phasor turns by 1.3 mrad a step in the 60 Hz frame and the cubic extrapolation's error from that turn,
# ~(Δω·dt)⁴ ≈ 3e-12 pu, is far inside the solver tolerance; nearer 60 Hz the frame stays put (no work)
_FRAME_MIN_HZ = 0.2
# consecutive steps without a turn after which the warm-start history is brought back to the 60 Hz frame (as
# many as the predictor history holds: then every stored solution is in one and the same frame, exactly)
_FRAME_SETTLE_STEPS = 4


class PowerFlowError(RuntimeError):
    """The initialising power flow did not converge (raised before the run starts)."""


# ---- source specifications ---------------------------------------------------------------------------
@dataclass(frozen=True)
class GfmSource:
    """A GFM at ``bus``; ``p0_w=None`` makes it a swing (V∠0) source in the initialising power flow."""

    name: str
    bus: str
    params: GfmParams
    p0_w: float | None = None
    q0_var: float = 0.0
    v_set_pu: float = 1.0
    v_ln: float | None = None
    """nominal L-N voltage of the bus (V); None takes the network's node voltage base"""
    protection: SourceProtection | None = None
    """under/over-frequency and -voltage relay (`grid.devices.protection`); None or no stages: unprotected"""


@dataclass(frozen=True)
class DieselSource:
    """A diesel generator at ``bus``; ``p0_w=None`` makes it a swing source in the power flow."""

    name: str
    bus: str
    params: DieselParams
    p0_w: float | None = None
    q0_var: float = 0.0
    v_set_pu: float = 1.0
    v_ln: float | None = None
    protection: SourceProtection | None = None
    """under/over-frequency and -voltage relay (`grid.devices.protection`); None or no stages: unprotected"""


@dataclass(frozen=True)
class GflSource:
    """A GFL (current source) at ``bus`` following the references p_ref_pu / q_ref_pu (pu of its rating)."""

    name: str
    bus: str
    params: GflParams
    p_ref_pu: float
    q_ref_pu: float = 0.0
    v_ln: float | None = None


Source = GfmSource | DieselSource | GflSource


@dataclass(frozen=True)
class SubstationSource:
    """The feeder's stiff substation: the network's Thevenin source (the OpenDSS ``Vsource``, ``Network.source``).

    Its EMF is constant in the 60 Hz frame (frequency exactly 60 Hz, the Vsource's angle, 0 on the IEEE 123
    feeder) behind the Vsource's series admittance, stamped on its nodes.  It is a voltage source for island
    detection (opening the switch next to it islands the feeder) and the swing of the initialising power flow
    in its island.  In ``GridOutputs`` it comes last, kind ``"substation"``, with ``p_pu``/``q_pu`` on
    ``s_base_va`` and ``pset_pu`` 0.
    """

    name: str | None = None
    """output name; None takes the Vsource's name"""
    s_base_va: float = 10e6
    """base of the per-unit outputs (VA)"""


class _SubstationBank:
    """A constant EMF behind the Vsource admittance, with the device-bank interface of the step loop."""

    def __init__(self, source: Any, name: str, s_base_va: float, v_base: float) -> None:
        self.n = 1 if source is not None else 0
        self.names: tuple[str, ...] = (name,) if self.n else ()
        self.nodes = (np.asarray(source.nodes, dtype=np.int64).reshape(1, 3) if self.n
                      else np.zeros((0, 3), dtype=np.int64))
        self.s_base = np.full(self.n, float(s_base_va))
        self.v_base = np.full(self.n, float(v_base))
        self.obs_idx = self.nodes
        if self.n:
            self._y = np.asarray(source.y, dtype=complex)
            self._yl = self._y.tolist()
            self.e = np.asarray(source.e, dtype=complex)
            self.i_norton = (self._y @ self.e).reshape(1, 3)
            self._inorton = self.i_norton[0].tolist()
        else:
            self.i_norton = np.zeros((0, 3), dtype=complex)
        self._out = (0.0, 0.0, 1.0)  # P, Q (pu), mean |V| (pu)
        self._inv_s = 1.0 / float(s_base_va)
        self._inv_3vb = 1.0 / (3.0 * float(v_base)) if v_base > 0 else 0.0

    def admittance(self, k: int) -> np.ndarray:
        return self._y.copy()

    def initialize(self, v: np.ndarray) -> None:
        self._measure(np.asarray(v, dtype=complex).reshape(1, 3))

    def _measure(self, v: np.ndarray | list[list[complex]]) -> None:
        va, vb, vc = (v if isinstance(v, list) else v.tolist())[0]
        y = self._yl
        ia, ib, ic = self._inorton
        s = 0j
        for vv, ii, row in ((va, ia, y[0]), (vb, ib, y[1]), (vc, ic, y[2])):
            s += vv * (ii - (row[0] * va + row[1] * vb + row[2] * vc)).conjugate()
        self._out = (s.real * self._inv_s, s.imag * self._inv_s,
                     (abs(va) + abs(vb) + abs(vc)) * self._inv_3vb)

    def predict(self, v: np.ndarray | list[list[complex]], dt: float) -> None:
        self._measure(v)

    def correct(self, v: np.ndarray | list[list[complex]], dt: float) -> None:
        self._measure(v)

    def out_rows(self) -> list[tuple[float, float, float, float, float]]:
        return [(60.0, *self._out, 0.0)] if self.n else []

    def norton_rows(self) -> list[list[complex]]:
        return [self._inorton] if self.n else []

    @property
    def f_hz(self) -> np.ndarray:
        return np.full(self.n, 60.0)

    @property
    def p_out(self) -> np.ndarray:
        return np.full(self.n, self._out[0])

    @property
    def q_out(self) -> np.ndarray:
        return np.full(self.n, self._out[1])

    @property
    def v_out(self) -> np.ndarray:
        return np.full(self.n, self._out[2])

    @property
    def pset(self) -> np.ndarray:
        return np.zeros(self.n)


# ---- events ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SwitchEvent:
    """Open or close a network switch at ``t_ns``."""

    t_ns: int
    switch: str
    closed: bool


@dataclass(frozen=True)
class LoadStep:
    """Scale a load (``None``: all loads) relative to its base value at ``t_ns``."""

    t_ns: int
    load: str | None
    p_scale: float
    q_scale: float | None = None


@dataclass(frozen=True)
class PsetStep:
    """New GFM droop set-point (pu of the GFM rating) from ``t_ns`` on."""

    t_ns: int
    device: str
    pset_pu: float


@dataclass(frozen=True)
class Redispatch:
    """Diesel re-dispatch: a new power reference and/or speed reference (``f_ref_hz=60`` restores 60 Hz)."""

    t_ns: int
    device: str
    p_ref_pu: float | None = None
    f_ref_hz: float | None = None


@dataclass(frozen=True)
class GflRefStep:
    """New GFL references (e.g. the available PV power changed)."""

    t_ns: int
    device: str
    p_ref_pu: float | None = None
    q_ref_pu: float | None = None


Event = SwitchEvent | LoadStep | PsetStep | Redispatch | GflRefStep


@dataclass(frozen=True)
class GridInputs:
    """Inputs for one ``GridSim.step`` call: set-points take effect in the first sub-step of the call."""

    pset_pu: Mapping[str, float] = field(default_factory=dict)
    """GFM droop set-points (pu of each GFM's rating)"""
    diesel_p_ref_pu: Mapping[str, float] = field(default_factory=dict)
    """diesel re-dispatch: power at the speed reference (droop governors), pu of the rating"""
    diesel_f_ref_hz: Mapping[str, float] = field(default_factory=dict)
    """diesel re-dispatch: speed reference; 60.0 is the "re-dispatch to 60 Hz" action"""
    gfl_p_ref_pu: Mapping[str, float] = field(default_factory=dict)
    """GFL active-power references (available PV power), pu of each GFL's rating"""
    events: Sequence[Event] = ()
    """events to schedule (must not lie in the past)"""


class CollapseCause(enum.Enum):
    """Why a simulation collapsed (machine-readable; `Collapse.reason` says it in words)."""

    ALL_SOURCES_TRIPPED = "all_sources_tripped"
    """every voltage source (GFM, diesel) of an energised island tripped: nothing forms its voltage"""
    FREQUENCY_OUT_OF_RANGE = "frequency_out_of_range"
    """a voltage source's frequency left ``f_limits_hz`` (or is not finite)"""
    VOLTAGE_OUT_OF_RANGE = "voltage_out_of_range"
    """a voltage source's terminal voltage left (``v_collapse_pu``, ``v_max_pu``)"""
    SOLVER_DIVERGED = "solver_diverged"
    """the network solve did not converge, failed or returned non-finite voltages"""
    DEVICE_MODEL_FAILED = "device_model_failed"
    """a device model's arithmetic failed (overflow, division by zero) on its inputs"""
    LOSS_OF_SYNCHRONISM = "loss_of_synchronism"
    """two voltage sources of one energised island slipped a pole: their relative angle moved by more than
    ``max_pole_slip_deg`` since the island formed"""


@dataclass(frozen=True)
class Collapse:
    """The end of a run: the model has left the range in which it is valid (docs/physics.md)."""

    cause: CollapseCause
    t_ns: int
    """end of the step in which it was detected"""
    reason: str
    """the human-readable account (which source, which value, which limit)"""

    @property
    def t_s(self) -> float:
        """``t_ns`` in seconds."""
        return self.t_ns / NS_PER_S


class StepReport(NamedTuple):
    """What `GridSim.advance` reports: the trips and the events applied in the call, and whether (when, why)
    the grid collapsed."""

    trips: tuple[TripEvent, ...]
    collapsed: bool
    collapse_t_ns: int | None
    collapse_reason: str | None
    collapse_cause: str | None = None
    """`CollapseCause` value ("all_sources_tripped", ...), None while running"""
    events: tuple[Event, ...] = ()
    """the scheduled events applied in the call, in the order applied (the objects given to the simulator)"""


@dataclass(frozen=True)
class GridOutputs:
    """State of the grid at ``t_ns``.

    Arrays are in the order of ``names``: the GFMs, then the diesels, then the GFLs, each group in the order
    the sources were given, then the substation if there is one (``index(name)`` finds one).
    """

    t_ns: int
    names: tuple[str, ...]
    kinds: tuple[str, ...]
    f_hz: np.ndarray
    """source frequency from its own state (GFM droop, diesel rotor speed, GFL PLL), Hz"""
    p_w: np.ndarray
    q_var: np.ndarray
    p_pu: np.ndarray
    q_pu: np.ndarray
    s_pu: np.ndarray
    v_pu: np.ndarray
    pset_pu: np.ndarray
    """GFM droop set-point / diesel power reference / GFL P reference (pu)"""
    online: np.ndarray
    """False for a source tripped by its protection (GFL ride-through, `SourceProtection`)"""
    bus_freq_hz: dict[str, float]
    trips: tuple[TripEvent, ...]
    """trips that happened during this call (GFL ride-through and voltage-source protection)"""
    collapsed: bool
    collapse_t_ns: int | None
    collapse_reason: str | None
    collapse_cause: str | None = None
    """`CollapseCause` value, None while running"""

    def index(self, name: str) -> int:
        """Position of a source in the arrays."""
        return self.names.index(name)


# ---- simulation --------------------------------------------------------------------------------------
class GridSim:
    """Fixed-step predictor–corrector simulation of sources on a network (``step(t_ns, inputs)``)."""

    def __init__(
        self,
        network: Any,
        sources: Sequence[Source],
        *,
        solver: Any | None = None,
        dt_ns: int = 1_000_000,
        t0_ns: int = 0,
        events: Sequence[Event] = (),
        monitor_buses: Sequence[str] | None = None,
        bus_freq_tf: float = 0.01,
        f_limits_hz: tuple[float, float] = (45.0, 75.0),
        v_collapse_pu: float = 0.2,
        v_max_pu: float = 2.0,
        max_pole_slip_deg: float | None = 360.0,
        substation: bool | SubstationSource = False,
        load_dynamics: Sequence[LoadDynamics] = (),
    ) -> None:
        """``substation``: True (or a `SubstationSource`) connects the network's Vsource as a stiff 60 Hz source
        (grid-connected operation until the switch next to it opens).  ``load_dynamics``: frequency dependence
        and cold-load pick-up of load blocks (`grid.loads`); blocks that change nothing are ignored."""
        if not isinstance(dt_ns, int) or dt_ns <= 0:
            raise ValueError(f"dt_ns must be a positive integer number of nanoseconds, got {dt_ns!r}")
        if not bus_freq_tf > 0:
            raise ValueError(f"bus_freq_tf must be positive, got {bus_freq_tf}")
        if not isinstance(t0_ns, int):
            raise ValueError(f"t0_ns must be an integer number of nanoseconds, got {t0_ns!r}")
        if not f_limits_hz[0] < 60.0 < f_limits_hz[1]:
            raise ValueError(f"f_limits_hz must bracket 60 Hz, got {f_limits_hz}")
        if not 0.0 < v_collapse_pu < 1.0 < v_max_pu:
            raise ValueError(f"need 0 < v_collapse_pu < 1 < v_max_pu, got {v_collapse_pu}, {v_max_pu}")
        if max_pole_slip_deg is not None and not (math.isfinite(max_pole_slip_deg) and max_pole_slip_deg > 0.0):
            raise ValueError(f"max_pole_slip_deg must be a positive number of degrees or None, got "
                             f"{max_pole_slip_deg}")
        names = [s.name for s in sources]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise ValueError(f"source names must be unique, duplicated: {dupes}")
        sub_spec = SubstationSource() if substation is True else substation or None
        if sub_spec is not None and getattr(network, "source", None) is None:
            raise ValueError("substation=True needs a network with a source (the OpenDSS Vsource)")
        if sub_spec is None and not any(isinstance(s, GfmSource | DieselSource) for s in sources):
            raise ValueError("at least one voltage source (GFM or diesel) is needed to form the grid")
        if solver is None:
            from grid.solver import NetworkSolver  # (lazy) only when no solver is injected

            solver = NetworkSolver(network)
        self.network = network
        self.solver = solver
        # (before the first solve: constant-Z loads of the blocks join the solver's iteration)
        active = LoadBlocks.resolve(load_dynamics, network)  # (validates every block, enabled or not)
        blocks = LoadBlocks(active, network, solver) if active else None
        self._ld = blocks if blocks is not None and blocks.n else None
        self._ld_groups: tuple[list[list[tuple[int, float]]], np.ndarray | None] | None = None  # `_load_groups`
        self.dt_ns = dt_ns
        self.dt = dt_ns / NS_PER_S
        self.t0_ns = t0_ns
        self.t_ns = t0_ns
        self.f_limits_hz = f_limits_hz
        self.v_collapse_pu = v_collapse_pu
        self.v_max_pu = v_max_pu
        self.max_pole_slip_deg = max_pole_slip_deg
        # loss of synchronism: per island with two or more voltage sources, (reference row, [(row, relative
        # angle rad)]); rebuilt (angles from 0) whenever the topology changes
        self._slip_lim = None if max_pole_slip_deg is None else math.radians(max_pole_slip_deg)
        self._slip_groups: list[tuple[int, list[list[Any]]]] | None = None
        self._slip_t0_ns = t0_ns
        self.n_nodes = int(network.n_nodes)

        gfms = [s for s in sources if isinstance(s, GfmSource)]
        dgs = [s for s in sources if isinstance(s, DieselSource)]
        gfls = [s for s in sources if isinstance(s, GflSource)]
        self._specs: list[Source] = [*gfms, *dgs, *gfls]
        src = network.source if sub_spec is not None else None
        sub_name = (sub_spec.name or src.name) if sub_spec is not None and src is not None else ""
        if sub_spec is not None:
            if not (math.isfinite(sub_spec.s_base_va) and sub_spec.s_base_va > 0):
                raise ValueError(f"substation s_base_va must be positive, got {sub_spec.s_base_va}")
            if sub_name in names:
                raise ValueError(f"source names must be unique, {sub_name!r} is the substation's")
        self.names = tuple(s.name for s in self._specs) + ((sub_name,) if src is not None else ())
        self.kinds = tuple("gfm" if isinstance(s, GfmSource) else "diesel" if isinstance(s, DieselSource)
                           else "gfl" for s in self._specs) + (("substation",) if src is not None else ())
        self.gfm = GfmBank([s.params for s in gfms], [self._nodes(s.bus) for s in gfms],
                           [self._v_ln(s) for s in gfms], [s.name for s in gfms])
        self.diesel = DieselBank([s.params for s in dgs], [self._nodes(s.bus) for s in dgs],
                                 [self._v_ln(s) for s in dgs], [s.name for s in dgs])
        self.gfl = GflBank([s.params for s in gfls], [self._nodes(s.bus) for s in gfls],
                           [self._v_ln(s) for s in gfls], [s.name for s in gfls])
        v_base_src = 0.0
        if src is not None:
            vb_arr = getattr(network, "v_base", None)
            v_base_src = float(np.asarray(vb_arr)[np.asarray(src.nodes)].mean()) if vb_arr is not None else 0.0
            if not v_base_src > 0:
                v_base_src = float(np.abs(src.e).mean())
        self.sub = _SubstationBank(src, sub_name, sub_spec.s_base_va if sub_spec else 1.0, v_base_src)
        self._banks = [b for b in (self.gfm, self.diesel, self.gfl, self.sub) if b.n]
        self._vs_banks = [b for b in (self.gfm, self.diesel, self.sub) if b.n]
        self._s_base = np.concatenate([b.s_base for b in self._banks])
        self._where: dict[str, tuple[Any, int]] = {}
        for bank in (self.gfm, self.diesel, self.gfl):
            for k, name in enumerate(bank.names):
                self._where[name] = (bank, k)
        self._src_nodes = np.concatenate([b.nodes.ravel() for b in self._banks])
        self._unique_nodes = len(set(self._src_nodes.tolist())) == self._src_nodes.size
        self._vs_nodes = np.concatenate([b.nodes.ravel() for b in (self.gfm, self.diesel, self.sub) if b.n])
        # voltage-source protection: a relay per source given enabled settings (none: the step never looks)
        vspecs: list[GfmSource | DieselSource] = [*gfms, *dgs]
        relays = relays_for([(s.name, "gfm" if isinstance(s, GfmSource) else "diesel", s.protection)
                             for s in vspecs], dt_ns)
        self._relays: list[tuple[ProtectionRelay, Any, int, int, float]] = []  # relay, bank, k, row, 1/V_base
        self._vs_rows: list[tuple[int, Any, int]] = []  # (row in `names` order, bank, k) of every GFM and diesel
        for i0, bank in ((0, self.gfm), (self.gfm.n, self.diesel)):
            for k, name in enumerate(bank.names):
                self._vs_rows.append((i0 + k, bank, k))
                if name in relays:
                    self._relays.append((relays[name], bank, k, i0 + k, 1.0 / float(bank.v_base[k])))
        self._dg_trips: list[SourceTrip] = []
        self._off_rows: set[int] = set()  # rows of tripped voltage sources
        self._off_z: dict[int, tuple[Any, int, list[list[complex]]]] = {}  # row: bank, k, Norton impedance (Ω)

        self.monitor_buses = tuple(monitor_buses) if monitor_buses is not None else tuple(
            dict.fromkeys([*(s.bus for s in self._specs), *([src.bus] if src is not None else [])]))
        self._mon_nodes = [np.asarray(network.bus_nodes(b), dtype=np.int64) for b in self.monitor_buses]
        self._bus_freq_tf = bus_freq_tf
        self._events: list[Event] = []
        for ev in events:
            self._schedule(ev)
        self._pending_trips: list[TripEvent] = []
        self._applied: list[Event] = []  # events applied in the current `advance` call
        self._dirty = False
        self.collapsed = False
        self.collapse_t_ns: int | None = None
        self.collapse_reason: str | None = None
        self.collapse_cause: str | None = None
        """`CollapseCause` value of the collapse, None while running"""

        self._energized = self._read_only(network.energized(self._vs_nodes))
        if self._ld is not None:
            self._ld.energised(None, self._energized)
        v = self._initialize(gfms, dgs, gfls)
        # the step works on the observed nodes (sources, monitored buses) and the load-branch voltages only;
        # the full node voltages are computed on demand (``voltages``)
        obs = np.concatenate([self._src_nodes, *self._mon_nodes]) if self._mon_nodes else self._src_nodes
        # (each node once: the monitored buses are mostly the source buses)
        obs = np.array(list(dict.fromkeys(obs.tolist())), dtype=np.int64)
        # (the fast path only for a solver whose ``solve`` it reproduces; a customised ``solve`` is honoured)
        self._fast = hasattr(solver, "solve_observed") and getattr(
            type(solver), "solve", None) is getattr(type(solver), "observed_solve_base", object())
        pos: dict[int, int] = {}
        for i, node in enumerate(obs.tolist()):
            pos.setdefault(node, i)
        for b in (self.gfm, self.diesel, self.gfl, self.sub):
            b.obs_idx = np.array([[pos[x] for x in row] for row in b.nodes.tolist()], dtype=np.int64).reshape(
                b.n, 3) if self._fast else b.nodes
        self._mon_obs = np.array([pos[x] for nd in self._mon_nodes for x in nd.tolist()], dtype=np.int64)
        # the step hands the solver the Norton currents at the source nodes only (in ``_src_nodes`` order)
        self._compact = self._fast and self._unique_nodes
        # solve_observed options of every step: compact source injections, or the full vector with the
        # promise that currents enter only at shunt nodes; step() already suppresses fp warnings
        self._solve_opts: dict[str, bool] = (
            {"compact": True, "fp_errstate": False} if self._compact
            else {"shunt_nodes_only": True, "fp_errstate": False}
        )
        # (compact: the positional entry, unless a solver subclass customises ``solve_observed``)
        self._solve_src: Any = getattr(solver, "solve_observed_src", None) if self._compact and getattr(
            type(solver), "solve_observed", None) is getattr(type(solver), "observed_src_base", object()) else None
        # the warm starts live in the solver's coordinates (`BranchSolution.x`, `basis`): per-unit voltages of
        # the live load branches, valid while the factorisation is (`_solve_obs` converts on a change)
        self._basis: Any = None
        if self._fast:
            solver.observe(obs, sources=self._src_nodes if self._compact else None)
            self._basis = solver.observed_basis(self._energized)
            vb = solver.branch_voltages(v)
            self._vb = vb if self._basis is None else self._basis.from_volts(vb)
            self._vo = v[obs]
        else:
            self._vb = v
            self._vo = v
            self._mon_obs = np.concatenate(self._mon_nodes) if self._mon_nodes else np.zeros(0, np.int64)
        self._vb_prev = self._vb
        self._vl = self._vo.tolist()
        self._rows: list[tuple[float, float, float, float, float]] | None = None
        self._all_online = np.ones(len(self.names), dtype=bool)
        self._all_online_tuple = (True,) * len(self.names)
        self._s_base2 = np.vstack([self._s_base, self._s_base])  # (p and q in one multiplication)
        i0 = self.gfm.n + self.diesel.n
        self._gfl_span = slice(i0, i0 + self.gfl.n) if self.gfl.n else None
        # each bank's terminal voltages as rows of Python complex numbers, picked from ``vo.tolist()``
        # (one list for all banks, built once per solve; each bank gets its slice, the GFLs' slice also serves
        # the ride-through check)
        self._obs_rows = [(int(i), int(j), int(k)) for b in self._banks for i, j, k in b.obs_idx.tolist()]
        self._bank_rows: list[tuple[Any, int, int]] = []
        for b in self._banks:
            i0 = self._bank_rows[-1][2] if self._bank_rows else 0
            self._bank_rows.append((b, i0, i0 + b.n))
        g0 = self.gfm.n + self.diesel.n
        self._gfl_span_rows = (g0, g0 + self.gfl.n)
        self._vrows = self._rows_of(self._vl)
        self._frame: tuple[np.ndarray, list[tuple[list[int], list[float]]]] | None = None  # `_init_frame`
        self._frame_phi: list[float] = []
        self._frame_still = 0
        self._init_warm_start()
        self._v_full: np.ndarray | None = v
        self._sol: Any = None
        self._init_bus_freq()
        self._outputs: GridOutputs | None = self._make_outputs()
        self._initialized = True

    # ---- set-up helpers ------------------------------------------------------------------------------
    @staticmethod
    def _read_only(energized: Any) -> np.ndarray:
        """A read-only copy of an energised mask (lets the solver recognise an unchanged mask by identity)."""
        en = np.array(energized, dtype=bool)
        en.flags.writeable = False
        return en

    def _nodes(self, bus: str) -> np.ndarray:
        nodes = np.asarray(self.network.bus_nodes(bus), dtype=np.int64)
        if nodes.shape != (3,):
            raise ValueError(f"source bus {bus!r} must have three phases, has nodes {nodes.tolist()}")
        return nodes

    def _v_ln(self, spec: Source) -> float:
        """Nominal L-N voltage of the source bus: the spec's, else the network's node voltage base."""
        if spec.v_ln is not None:
            return spec.v_ln
        v_base = getattr(self.network, "v_base", None)
        v = float(np.asarray(v_base)[self._nodes(spec.bus)].mean()) if v_base is not None else 0.0
        if not v > 0:
            raise ValueError(f"source {spec.name!r}: bus {spec.bus!r} has no voltage base; give v_ln")
        return v

    def _schedule(self, ev: Event) -> None:
        if not isinstance(ev.t_ns, int):
            raise ValueError(f"event times are integer nanoseconds, got {ev!r}")
        # an event due at t acts in the step that ends at the first grid time ≥ t (GridLAB-D: the sample
        # at t already shows it); before the run, events at t0 are allowed and act in the first step
        started = self.t_ns != self.t0_ns or getattr(self, "_initialized", False)
        if ev.t_ns < self.t0_ns or (started and ev.t_ns <= self.t_ns):
            raise ValueError(f"event {ev!r} lies in the past (now {self.t_ns} ns)")
        self._validate_event(ev)
        self._events.append(ev)
        self._events.sort(key=lambda e: e.t_ns)

    def _validate_event(self, ev: Event) -> None:
        """Reject an event now rather than fail in the middle of the run when it falls due."""
        problems = []
        dev = getattr(ev, "device", None)
        if dev is not None:
            bank, k = self._where.get(dev, (None, 0))
            want = {PsetStep: self.gfm, Redispatch: self.diesel, GflRefStep: self.gfl}[type(ev)]
            if bank is not want:
                raise ValueError(f"event {ev!r}: no {type(ev).__name__} target named {dev!r}")
            if isinstance(ev, PsetStep) and not (math.isfinite(ev.pset_pu) and abs(ev.pset_pu) <= 10.0):
                problems.append("pset_pu must be finite and within ±10 pu")
            if isinstance(ev, GflRefStep):
                for val in (ev.p_ref_pu, ev.q_ref_pu):
                    if val is not None and not (math.isfinite(val) and abs(val) <= 1.0):
                        problems.append("GFL references must be within ±1 pu")
            if isinstance(ev, Redispatch):
                if ev.p_ref_pu is None and ev.f_ref_hz is None:
                    problems.append("give p_ref_pu and/or f_ref_hz")
                if ev.f_ref_hz is not None and not 55.0 <= ev.f_ref_hz <= 65.0:
                    problems.append("f_ref_hz must be within 55–65 Hz")
                if ev.p_ref_pu is not None and not (self.diesel.sel_pe[k] or self.diesel.sel_valve[k]):
                    problems.append(f"{dev} is isochronous: it follows the load, give f_ref_hz only")
        elif isinstance(ev, SwitchEvent):
            known = getattr(self.network, "switches", None)
            if known is not None and ev.switch.lower() not in known:
                problems.append(f"unknown switch {ev.switch!r}")
        elif isinstance(ev, LoadStep):
            scales = (ev.p_scale, ev.p_scale if ev.q_scale is None else ev.q_scale)
            if not all(math.isfinite(x) and x >= 0 for x in scales):
                problems.append("load scales must be finite and ≥ 0")
            loads = getattr(self.network, "loads", None)
            if ev.load is not None and loads is not None and ev.load.lower() not in {
                    ld.name.lower() for ld in loads}:
                problems.append(f"unknown load {ev.load!r}")
        if problems:
            raise ValueError(f"event {ev!r}: " + "; ".join(problems))

    def _initialize(
        self, gfms: list[GfmSource], dgs: list[DieselSource], gfls: list[GflSource]
    ) -> np.ndarray:
        """Power flow with the sources' own Norton admittances, then states consistent with it.

        Every source is a *balanced* Norton current J·(1, a², a) behind its admittance Y (as the dynamic
        models are), so the solution is an exact equilibrium of the dynamics even on an unbalanced feeder:

        - PQ sources (``p0_w`` given, and every GFL): S = Σ V·conj(J·a − Y·V) fixes
          conj(J) = (S + Σ V·conj(Y·V)) / (3·V₁);
        - swing sources: J is corrected by Y₁·(V_set − V₁) until the terminal positive-sequence voltage V₁ is
          ``v_set_pu``∠0 (GridLAB-D's SWING bus, seen through the source impedance).

        Returns the node voltages (V).
        """
        solver = self.solver
        self._check_swing_per_island([*gfms, *dgs])
        entries: list[tuple[Any, int, Source]] = []  # bank, index, spec
        groups: list[tuple[Any, Sequence[Source]]] = [(self.gfm, gfms), (self.diesel, dgs), (self.gfl, gfls)]
        for bank, specs in groups:
            for k, spec in enumerate(specs):
                entries.append((bank, k, spec))
        for bank, k, spec in entries:
            if isinstance(spec, GflSource):
                bank.set_refs(k, spec.p_ref_pu, spec.q_ref_pu)
            # (a zero "shunt" for a GFL registers its nodes as injection nodes with the solver, whose fast
            # path covers only nodes that carry a shunt; electrically it changes nothing)
            solver.set_shunt(spec.name, bank.nodes[k], bank.admittance(k))
        sub = self.sub
        if sub.n:  # the substation: a fixed EMF behind its admittance (the power flow's swing in its island)
            solver.set_shunt(f"substation:{sub.names[0]}", sub.nodes[0], sub.admittance(0))
        y_dev = [bank.admittance(k) for bank, k, _ in entries]
        y1 = [complex((y @ _BAL)[0]) for y in y_dev]  # positive-sequence admittance (phase-a referred)
        s_pq: list[complex | None] = []
        for _, _, spec in entries:
            if isinstance(spec, GflSource):
                rating = spec.params.rated_power_va
                s_pq.append(complex(spec.p_ref_pu * rating, spec.q_ref_pu * rating))
            else:
                s_pq.append(None if spec.p0_w is None else complex(spec.p0_w, spec.q0_var))
        v = np.zeros(self.n_nodes, dtype=complex)
        j = np.zeros(len(entries), dtype=complex)
        for e, (bank, k, spec) in enumerate(entries):
            v_t = bank.v_base[k] * getattr(spec, "v_set_pu", 1.0)
            v[bank.nodes[k]] = v_t * _BAL
            j[e] = y1[e] * v_t  # no-load EMF (swing) / first guess
        if sub.n:
            v[sub.nodes[0]] = sub.e
        ok = False
        for _ in range(300):
            j_old = j.copy()
            for e, (bank, k, spec) in enumerate(entries):
                vn = v[bank.nodes[k]]
                v1 = (vn @ _BAL.conj()) / 3.0
                if s_pq[e] is None and not isinstance(spec, GflSource):
                    j[e] += y1[e] * (bank.v_base[k] * spec.v_set_pu - v1)
                elif abs(v1) > 0:
                    j[e] = np.conj((s_pq[e] + vn @ np.conj(y_dev[e] @ vn)) / (3.0 * v1))
            inj = np.zeros(self.n_nodes, dtype=complex)
            for e, (bank, k, _) in enumerate(entries):
                inj[bank.nodes[k]] += j[e] * _BAL
            if sub.n:
                inj[sub.nodes[0]] += sub.i_norton[0]
            res = solver.solve(inj, energized=self._energized, v0=v)
            if not res.converged or not np.all(np.isfinite(res.v)):
                raise PowerFlowError(f"initial power flow: network solve failed (residual {res.residual:g})")
            dv = np.abs(res.v - v).max() / max(np.abs(res.v).max(), 1.0)
            dj = np.abs(j - j_old).max() / max(np.abs(j).max(), 1e-300)
            v = res.v
            if dv < 1e-12 and dj < 1e-12:
                ok = True
                break
        if not ok:
            raise PowerFlowError("initial power flow did not converge in 300 source iterations")
        # device states from the solution (terminal current = J·a − Y·V)
        for bank in (self.gfm, self.diesel):
            if bank.n:
                i_term = np.zeros((bank.n, 3), dtype=complex)
                for e, (b, k, _) in enumerate(entries):
                    if b is bank:
                        i_term[k] = j[e] * _BAL - y_dev[e] @ v[bank.nodes[k]]
                bank.initialize(v[bank.nodes], i_term)
        if self.gfl.n:
            self.gfl.initialize(v[self.gfl.nodes])
        if sub.n:
            sub.initialize(v[sub.nodes])
        res = solver.solve(self._injections(), energized=self._energized, v0=v)
        if not res.converged:
            raise PowerFlowError("network solve with the initialised Norton sources failed")
        return res.v

    def _check_swing_per_island(self, vsources: list[GfmSource | DieselSource]) -> None:
        """Every island with sources needs a swing source (``p0_w=None``) to fix its voltage and angle.

        The substation is the swing of its island, where the GFMs and diesels must then be dispatched (p0_w).
        """
        islands = getattr(self.network, "islands", None)
        if islands is None:
            return
        label = np.asarray(islands())
        sub_island = {int(label[self.sub.nodes[0, 0]])} if self.sub.n else set()
        double = sorted(s.name for s in vsources if s.p0_w is None and int(label[self._nodes(s.bus)[0]])
                        in sub_island)
        if double:
            raise ValueError(f"sources {double} are swing sources (p0_w=None) in the substation's island: the "
                             "substation is its swing, give them a dispatch p0_w")
        swing = {int(label[self._nodes(s.bus)[0]]) for s in vsources if s.p0_w is None} | sub_island
        # (a GFL in an island without any voltage source is fine: that island is simply de-energised)
        bad = sorted({s.name for s in vsources if int(label[self._nodes(s.bus)[0]]) not in swing})
        if bad:
            raise ValueError(f"sources {bad} are in an island without a swing source: give one GFM or diesel "
                             "of each island p0_w=None")

    # ---- stepping ------------------------------------------------------------------------------------
    def _injections(self) -> np.ndarray:
        inj = np.zeros(self.n_nodes, dtype=complex)
        if self._off_rows:  # (a tripped voltage source injects nothing)
            np.add.at(inj, self._src_nodes, np.array(self._norton_flat(), dtype=complex))
        elif self._unique_nodes:  # one gather of every bank's currents (Python numbers), one scatter
            rows: list[Any] = []
            for b in self._banks:
                rows += b.norton_rows()
            inj[self._src_nodes] = np.array(rows, dtype=complex).ravel()
        else:
            for b in self._banks:
                np.add.at(inj, b.nodes.ravel(), b.i_norton.ravel())
        return inj

    def _norton_flat(self) -> list[complex]:
        """The Norton currents at ``_src_nodes`` as a flat list, zero for a tripped voltage source."""
        flat: list[complex] = []
        off = self._off_rows
        i = 0
        for b in self._banks:
            for row in b.norton_rows():
                flat += _ZERO3 if i in off else row
                i += 1
        return flat

    def _injections_src(self) -> list[complex]:
        """The Norton currents at ``_src_nodes`` (the compact injection vector of the fast path), as a flat list
        (the solver copies it into its own vector: one conversion; a flat list converts ~2x faster than rows)."""
        if self._off_rows:
            return self._norton_flat()
        flat: list[complex] = []
        for b in self._banks:
            for row in b.norton_rows():
                flat += row
        return flat

    @property
    def _v(self) -> np.ndarray:
        """Node voltages of the latest solve (computed on demand from the latest branch solution)."""
        if self._v_full is None:
            self._v_full = self._sol.full() if self._fast else self._sol
        return self._v_full

    def _gfm_rows(self, rows: list[list[complex]]) -> list[list[complex]]:
        """The GFMs' terminal voltages from every bank's rows (a tripped GFM sees its open-circuit voltage: no
        terminal current, nothing to limit)."""
        n = self.gfm.n
        return self._open_circuit(rows)[:n] if self._off_rows else rows[:n]

    def _limit_gfms(self, sol: Any, refine: bool) -> tuple[Any, list[list[complex]]]:
        """Solve again after `GfmBank.relimit` lowered a GFM's current, until the GFMs' current limit holds at the
        network solution: (solution, every bank's terminal-voltage rows as `_rows_of`), (None, []) on collapse.

        GridLAB-D re-applies a GFM's Imax at every Newton-Raphson iteration of the network solve, so that
        |I_i| ≤ Imax holds at the solved voltage (physics.md §11.5).  The step checks the GFMs' currents at each
        solution (`GfmBank.relimit`, which also scales any current above Imax back at its angle); only when that
        changed a current does it call this, which re-solves from the last solution and checks again.  Each pass
        shrinks the excess by about |Z_th·Y_f| (the network's Thevenin impedance at the terminal times the filter
        admittance): a few passes on the steps where a limit binds.
        """
        fast = self._fast
        gfm = self.gfm
        for _ in range(_RELIMIT_MAX_PASSES):
            if not fast:
                sol = self._solve_obs(sol, None, refine)
            else:
                # warm start: the last solution moved by the network's response to the current change
                # (`NetworkSolver.shifted_warm_start`; the GFMs' nodes come first in the compact injections)
                x0 = None
                if self._solve_src is not None:
                    x0 = self.solver.shifted_warm_start(sol.x, np.array(gfm.relimit_delta))
                sol = self._solve_obs(sol.x if x0 is None else x0, None, refine)
            if sol is None:
                return None, []
            rows = self._rows_of((sol.v_obs if fast else sol).tolist())
            if not self.gfm.relimit(self._gfm_rows(rows)):
                return sol, rows
        self._collapse(f"GFM current limit not met at the network solution after {_RELIMIT_MAX_PASSES} re-solves",
                       CollapseCause.SOLVER_DIVERGED)
        return None, []

    def _solve_obs(self, vb0: np.ndarray, retry: Any = None, refine: bool = True) -> Any:
        """The step's network solve: observed node voltages and branch voltages, warm-started from vb0.

        Returns the solver's `BranchSolution` (or, for a solver without ``solve_observed``, the full node
        voltages, which then serve as both), None on collapse.  ``retry``: a second warm start (or a function
        giving it), tried if the iteration from vb0 (an extrapolation) does not converge, before that counts as
        a collapse; ``refine``: whether the warm-start history needs ``BranchSolution.vb_ref`` refined.
        """
        if not self._fast:
            if retry is not None:
                try:
                    res = self.solver.solve(self._injections(), energized=self._energized, v0=vb0)
                except (ArithmeticError, np.linalg.LinAlgError, RuntimeError):
                    res = None
                if res is not None and res.converged and np.all(np.isfinite(res.v)):
                    return res.v
                vb0 = retry() if callable(retry) else retry
            return self._solve(vb0)
        basis = self._basis
        try:
            solve_src = self._solve_src
            if solve_src is not None:  # (the usual case: compact injections, positional entry, called directly)
                inj_l: list[complex] = []
                if self._off_rows:
                    inj_l = self._norton_flat()
                else:
                    for b in self._banks:  # (as `_injections_src`)
                        for row in b.norton_rows():
                            inj_l += row
                en = self._energized
                res = solve_src(inj_l, en, vb0, basis, refine)
                if not res.converged and retry is not None:
                    res = solve_src(inj_l, en, retry() if callable(retry) else retry, basis, refine)
            else:
                # (every source node carries a shunt, GFLs a zero one; step() already suppresses fp warnings)
                inj = self._injections_src() if self._compact else self._injections()
                opts, solver, energized = self._solve_opts, self.solver, self._energized

                def attempt(v0: Any) -> Any:
                    return solver.solve_observed(inj, energized=energized, vb0=v0, basis=basis, refine=refine, **opts)
                res = attempt(vb0)
                if not res.converged and retry is not None:
                    res = attempt(retry() if callable(retry) else retry)
        except (ArithmeticError, np.linalg.LinAlgError, RuntimeError) as exc:  # e.g. a singular factor
            self._collapse(f"network solve failed: {exc}", CollapseCause.SOLVER_DIVERGED)
            return None
        if not res.converged:
            self._collapse(f"network solve did not converge (residual {res.residual:.3g})",
                           CollapseCause.SOLVER_DIVERGED)
            return None
        if res.basis is not basis:
            self._rebase(res.basis)
        return res

    def _rebase(self, basis: Any) -> None:
        """The solver's coordinates changed (a new factorisation): convert the latest solutions, restart the
        warm-start histories."""
        old = self._basis
        for name in ("_vb", "_vb_prev"):
            x = getattr(self, name)
            setattr(self, name, basis.from_volts(x if old is None else old.to_volts(x)))
        self._basis = basis
        if self._hist.shape[1:] != self._vb.shape:
            self._init_warm_start()
        self._hn = self._dn = 0

    def _linear_start(self) -> np.ndarray:
        """The plain predictor warm start: linear extrapolation of the last two step solutions."""
        return 2.0 * self._vb - self._vb_prev

    def _solve(self, v0: np.ndarray | None = None) -> np.ndarray | None:
        """Network solve with the present Norton currents, warm-started from v0 (default: last step)."""
        try:
            res = self.solver.solve(self._injections(), energized=self._energized,
                                    v0=self._v if v0 is None else v0)
        except (ArithmeticError, np.linalg.LinAlgError, RuntimeError) as exc:  # e.g. a singular factor
            self._collapse(f"network solve failed: {exc}", CollapseCause.SOLVER_DIVERGED)
            return None
        if not res.converged:
            self._collapse(f"network solve did not converge (residual {res.residual:.3g})",
                           CollapseCause.SOLVER_DIVERGED)
            return None
        if not np.all(np.isfinite(res.v)):
            self._collapse("network solve returned non-finite voltages", CollapseCause.SOLVER_DIVERGED)
            return None
        return res.v

    def _collapse(self, reason: str, cause: CollapseCause) -> None:
        if not self.collapsed:
            self.collapsed = True
            self.collapse_t_ns = self.t_ns + self.dt_ns
            self.collapse_reason = reason
            self.collapse_cause = cause.value

    @property
    def collapse(self) -> Collapse | None:
        """The collapse (cause, time, reason), None while the run is valid."""
        if not self.collapsed:
            return None
        assert self.collapse_t_ns is not None and self.collapse_reason is not None
        return Collapse(CollapseCause(self.collapse_cause), self.collapse_t_ns, self.collapse_reason)

    @property
    def dg_trips(self) -> tuple[SourceTrip, ...]:
        """Every voltage source (diesel, GFM) tripped by its protection so far, in order."""
        return tuple(self._dg_trips)

    def outcome(self) -> dict[str, Any]:
        """The run's protection and collapse outcome as JSON-ready fields (for a summary): ``collapse_cause``
        (`CollapseCause` value or None), ``collapse_t_s`` (s or None), ``collapse_reason`` (str or None),
        ``dg_trips`` (`SourceTrip.as_dict` of each voltage-source trip, in order)."""
        c = self.collapse
        return {"collapse_cause": None if c is None else c.cause.value,
                "collapse_t_s": None if c is None else c.t_s,
                "collapse_reason": None if c is None else c.reason,
                "dg_trips": [t.as_dict() for t in self._dg_trips]}

    # ---- load dynamics ---------------------------------------------------------------------------------
    def _update_loads(self, t_end: int, rows: list[tuple[float, float, float, float, float]]) -> None:
        """Load multipliers for the step ending at ``t_end``, from the sources' frequencies of the latest step.

        The frequency of a load is that of its island: the rating-weighted mean of the frequencies of its
        untripped voltage sources (GFMs, diesels, the substation), one step behind (explicit, as the bus
        frequency); a load in an island without one sees 60 Hz (it is de-energised anyway).
        """
        ld = self._ld
        assert ld is not None
        dfn: float | np.ndarray = 0.0
        if ld.frequency_dependent:
            groups = self._ld_groups
            if groups is None:
                groups = self._ld_groups = self._load_groups()
            members, gid = groups
            fg = [sum(w * rows[i][0] for i, w in grp) for grp in members]
            if gid is None:  # (every load in the one island with sources)
                dfn = (fg[0] - F0_HZ) * (1.0 / F0_HZ)
            else:
                fg.append(F0_HZ)
                dfn = (np.array(fg)[gid] - F0_HZ) * (1.0 / F0_HZ)
        ld.multipliers(t_end / NS_PER_S, dfn)

    def _load_groups(self) -> tuple[list[list[tuple[int, float]]], np.ndarray | None]:
        """Per island with voltage sources: its (row, normalised rating) members; per load branch: its island's
        group (``len(members)``: none), None when there is one group and every branch is in it."""
        assert self._ld is not None
        labels, by_label = self._source_islands()
        order = list(by_label)
        members = []
        for lab in order:
            tot = sum(w for _, w in by_label[lab])
            members.append([(i, w / tot) for i, w in by_label[lab]])
        pos = {lab: j for j, lab in enumerate(order)}
        gid = np.array([pos.get(int(labels[nd]), len(order)) for nd in self._ld.node.tolist()], dtype=np.int64)
        return members, (None if len(order) == 1 and not gid.any() else gid)

    # ---- voltage-source protection -------------------------------------------------------------------
    def _live_vs_nodes(self) -> np.ndarray:
        """Terminal nodes of the voltage sources that have not tripped (they define the energised islands)."""
        if not self._off_rows:
            return self._vs_nodes
        nodes = [b.nodes[k] for i, b, k in self._vs_rows if i not in self._off_rows]
        if self.sub.n:
            nodes.append(self.sub.nodes[0])
        return np.concatenate(nodes) if nodes else np.zeros(0, dtype=np.int64)

    def _check_relays(self, t_end: int, vrows: list[list[complex]]) -> None:
        """Step every relay with its source's frequency and lowest/highest phase voltage (pu); trip the due."""
        for relay, bank, k, i, inv_vb in self._relays:
            if relay.tripped:
                continue
            va, vb, vc = vrows[i]
            ma, mb, mc = abs(va) * inv_vb, abs(vb) * inv_vb, abs(vc) * inv_vb
            trip = relay.update(t_end, bank.out_rows()[k][0], min(ma, mb, mc), max(ma, mb, mc))
            if trip is not None:
                self._trip_source(trip, bank, k, i)

    def _trip_source(self, trip: SourceTrip, bank: Any, k: int, i: int) -> None:
        """Take a voltage source off the network: no Norton current, no admittance (its shunt is zeroed, one new
        factorisation), islands re-detected without it; the last one of an energised island collapses the run.

        The tripped unit's own model keeps running unloaded: it is fed its open-circuit voltage (Norton
        impedance × Norton current, so its terminal current is zero); it is skipped by the collapse checks.
        """
        self._dg_trips.append(trip)
        self._pending_trips.append(TripEvent(trip.device, trip.t_s, trip.reason))
        self._off_rows.add(i)
        self._off_z[i] = (bank, k, np.linalg.inv(bank.admittance(k)).tolist())
        self.solver.set_shunt(trip.device, bank.nodes[k], np.zeros((3, 3), dtype=complex))
        self._all_online[i] = False
        self._all_online_tuple = tuple(self._all_online.tolist())
        live = self._live_vs_nodes()
        self._energized = self._read_only(self.network.energized(live) if live.size
                                          else np.zeros(self.n_nodes, dtype=bool))
        if self._ld is not None:
            self._ld.energised(trip.t_s, self._energized)
            self._ld_groups = None
        self._slip_groups = None
        self._dirty = True  # injections and the network changed: re-solve before the next predictor
        islands = getattr(self.network, "islands", None)
        labels = np.asarray(islands()) if islands is not None else np.zeros(self.n_nodes, dtype=np.int64)
        mine = set(labels[bank.nodes[k]].tolist())  # (each phase node: phases of a bus may be separate islands)
        if mine - set(labels[live].tolist()):
            gone = [self.names[j] for j, b, kk in self._vs_rows if mine & set(labels[b.nodes[kk]].tolist())]
            self._collapse(f"every voltage source of the island of {trip.device} tripped ({', '.join(gone)}; "
                           f"last: {trip.device} {trip.reason})", CollapseCause.ALL_SOURCES_TRIPPED)

    def _open_circuit(self, rows: list[list[complex]]) -> list[list[complex]]:
        """``rows`` with each tripped source's terminal voltages replaced by its open-circuit voltage."""
        rows = list(rows)
        for i, (bank, k, z) in self._off_z.items():
            ja, jb, jc = bank.norton_rows()[k]
            rows[i] = [z[0][0] * ja + z[0][1] * jb + z[0][2] * jc, z[1][0] * ja + z[1][1] * jb + z[1][2] * jc,
                       z[2][0] * ja + z[2][1] * jb + z[2][2] * jc]
        return rows

    def _mask_tripped(self, rows: list[tuple[float, float, float, float, float]]
                      ) -> list[tuple[float, float, float, float, float]]:
        """Output rows of tripped sources: their own frequency and set-point, no power, the network's terminal
        voltage (mean phase magnitude, pu) in place of the open-circuit voltage their model is fed."""
        vrows = self._vrows
        for i, (bank, k, _) in self._off_z.items():
            f, _, _, _, ps = rows[i]
            va, vb, vc = vrows[i]
            rows[i] = (f, 0.0, 0.0, (abs(va) + abs(vb) + abs(vc)) / (3.0 * float(bank.v_base[k])), ps)
        return rows

    def _apply_events(self, t_end: int) -> bool:
        """Apply events due in (t − dt, t_end]; True if the network itself changed."""
        changed = False
        while self._events and self._events[0].t_ns <= t_end:
            ev = self._events.pop(0)
            self._applied.append(ev)
            if isinstance(ev, SwitchEvent):
                self.network.set_switch(ev.switch, ev.closed)
                live = self._live_vs_nodes()
                self._energized = self._read_only(self.network.energized(live) if live.size
                                                  else np.zeros(self.n_nodes, dtype=bool))
                if self._ld is not None:
                    self._ld.energised(t_end / NS_PER_S, self._energized)  # (starts cold-load pick-ups)
                    self._ld_groups = None
                self._slip_groups = None
                changed = True
            elif isinstance(ev, LoadStep):
                self.solver.set_load_scale(ev.load, ev.p_scale, ev.q_scale)
                changed = True
            elif isinstance(ev, PsetStep):
                self.gfm.set_pset(self._where[ev.device][1], ev.pset_pu)
            elif isinstance(ev, Redispatch):
                self.diesel.redispatch(self._where[ev.device][1], p_ref_pu=ev.p_ref_pu, f_ref_hz=ev.f_ref_hz)
            else:
                self.gfl.set_refs(self._where[ev.device][1], ev.p_ref_pu, ev.q_ref_pu)
        return changed

    def step(self, t_ns: int, inputs: GridInputs | None = None) -> GridOutputs:
        """Advance to ``t_ns`` (a whole number of steps ahead) and return the state there."""
        self.advance(t_ns, inputs)
        out = self._outputs = self._make_outputs()
        return out

    def advance(self, t_ns: int, inputs: GridInputs | None = None) -> StepReport:
        """`step` without assembling `GridOutputs`: for a caller that reads a few Python numbers every step.

        A co-simulation adapter stepping 1 ms at a time publishes `source_rows`, `online_flags`,
        `gfm_filtered`, `bus_frequencies` and `monitored_voltages_pu` (Python floats, the same numbers as in
        `outputs`), and skips building and unpacking `GridOutputs`' arrays (~15-20 µs a step). `outputs` is
        still there, built when first read.
        """
        if not isinstance(t_ns, int):
            raise TypeError(f"t_ns must be an int (nanoseconds), got {type(t_ns).__name__}")
        if t_ns < self.t_ns or (t_ns - self.t_ns) % self.dt_ns:
            raise ValueError(f"t_ns={t_ns} must be ≥ now ({self.t_ns}) by a multiple of dt ({self.dt_ns} ns)")
        if inputs is not None:
            for ev in inputs.events:  # all-or-nothing: reject bad events before applying anything
                self._validate_event(ev)
                if ev.t_ns <= self.t_ns:
                    raise ValueError(f"event {ev!r} lies in the past (now {self.t_ns} ns)")
            for name, value in inputs.pset_pu.items():
                bank, k = self._where.get(name, (None, 0))
                if bank is not self.gfm:
                    raise ValueError(f"Pset given for {name!r}, which is not a GFM of this grid")
                pset = float(value)
                # (the federate passes the set-point every step: an unchanged one is not set again; NaN differs,
                # and a zero is always set, keeping its sign)
                if pset != self.gfm._pset[k] or not pset:
                    self.gfm.set_pset(k, pset)
            for name in ({*inputs.diesel_p_ref_pu, *inputs.diesel_f_ref_hz}
                         if inputs.diesel_p_ref_pu or inputs.diesel_f_ref_hz else ()):
                bank, k = self._where.get(name, (None, 0))
                if bank is not self.diesel:
                    raise ValueError(f"re-dispatch given for {name!r}, which is not a diesel of this grid")
                self.diesel.redispatch(k, p_ref_pu=inputs.diesel_p_ref_pu.get(name),
                                       f_ref_hz=inputs.diesel_f_ref_hz.get(name))
            for name, value in inputs.gfl_p_ref_pu.items():
                bank, k = self._where.get(name, (None, 0))
                if bank is not self.gfl:
                    raise ValueError(f"P reference given for {name!r}, which is not a GFL of this grid")
                self.gfl.set_refs(k, float(value))
            for ev in inputs.events:
                self._schedule(ev)
        self._pending_trips = []
        self._applied = []
        # overflow/invalid values during a collapse become NaN and are reported by _check_collapse
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            while self.t_ns < t_ns and not self.collapsed:
                try:
                    self._one_step()
                except (OverflowError, ZeroDivisionError, ValueError) as exc:
                    # the scalar device kernels (Python floats) raise where numpy would return inf/NaN
                    self._collapse(f"device model failed: {exc}", CollapseCause.DEVICE_MODEL_FAILED)
        self._outputs = None
        return StepReport(tuple(self._pending_trips), self.collapsed, self.collapse_t_ns, self.collapse_reason,
                          self.collapse_cause, tuple(self._applied) if self._applied else ())

    # ---- warm starts ---------------------------------------------------------------------------------
    # The solutions change smoothly from step to step (phasors turning at the off-nominal frequency in the
    # 60 Hz frame), so polynomial extrapolation of the latest predictor solutions gives the next predictor
    # solve a start within ~1e-9 pu, and the corrector solve starts from its predictor solution plus the
    # extrapolated predictor-to-corrector difference.  The iteration still runs to the solver's tolerance:
    # only the number of iterations changes.  Histories restart after every discontinuity (events, trips).
    _P_COEF = ((), (1.0,), (2.0, -1.0), (3.0, -3.0, 1.0), (4.0, -6.0, 4.0, -1.0))
    _D_COEF = ((), (1.0,), (2.0, -1.0))

    def _init_warm_start(self) -> None:
        shape = np.shape(self._vb)
        self._hist = np.zeros((4, *shape), dtype=complex)  # predictor solutions, ring buffer
        self._dhist = np.zeros((2, *shape), dtype=complex)  # corrector − predictor solutions, ring buffer
        self._hn = self._hi = self._dn = self._di = 0
        # coefficient vectors over the ring slots, per (number of points, next slot)
        self._pcoef = [[self._ring_coef(self._P_COEF[q], 4, i) for i in range(4)] for q in range(5)]
        self._dcoef = [[self._ring_coef(self._D_COEF[q], 2, i) for i in range(2)] for q in range(3)]

    @staticmethod
    def _ring_coef(c: Sequence[float], size: int, nxt: int) -> np.ndarray:
        out = np.zeros(size, dtype=complex)
        for j, cj in enumerate(c):
            out[(nxt - 1 - j) % size] = cj
        return out

    # The phasors of an island turn at its frequency in the 60 Hz frame: at 65 Hz by 1.8° a step, and the cubic
    # extrapolation of such a turn misses by ~(Δω·dt)⁴ ≈ 1e-6 pu, so the solves would need a second evaluation.
    # The histories are therefore stored in a frame turning with each island (the rating-weighted frequency of
    # its voltage sources, the latest step's): a solution x of step n is kept as x·e^{-jΦ_n}, Φ_n the frame's
    # angle, the extrapolation runs there and its result is turned back by e^{jΦ_{n+1}}.  Only the warm starts
    # change, never the fixed point the solver iterates to.
    def _frame_elements(self) -> np.ndarray | None:
        """The node of each element of the warm-start vectors (a load branch's first node on the fast path, the
        node itself otherwise); None if that is not known (a solver without `load_branch_nodes`)."""
        if not self._fast:
            return np.arange(self.n_nodes)
        nodes = getattr(self.solver, "load_branch_nodes", None)
        if nodes is None:
            return None
        live = getattr(self._basis, "live", None)
        return np.asarray(nodes if live is None else nodes[live])

    def _init_frame(self) -> tuple[None, None]:
        """(Re)start the warm-start frames with the histories (after a discontinuity or a new factorisation):
        per element its island, per island its voltage sources (rows) and rating weights; every angle 0."""
        self._frame = None
        self._frame_phi = []
        self._frame_still = 0
        nodes = self._frame_elements()
        if nodes is None or nodes.size != np.size(self._vb) or not nodes.size:
            return None, None
        labels, by_label = self._source_islands()
        el_lab = labels[nodes].tolist()
        isl = [lab for lab in dict.fromkeys(el_lab) if lab in by_label]
        if not isl:
            return None, None
        index = {lab: i for i, lab in enumerate(isl)}
        # (an element of an island without a voltage source, if any, stays in the 60 Hz frame: index len(isl))
        el = np.array([index.get(lab, len(isl)) for lab in el_lab], dtype=np.int64)
        groups = []
        for lab in isl:
            members = by_label[lab]
            total = sum(w for _, w in members)
            groups.append(([i for i, _ in members], [w / total for _, w in members]))
        self._frame = (el, groups)
        self._frame_phi = [0.0] * len(groups)
        return None, None

    def _frame_phasors(self, phi: list[float]) -> np.ndarray:
        """e^{jΦ} per element for the islands' angles ``phi`` (1 for an element outside them)."""
        assert self._frame is not None
        e = np.array([*(complex(math.cos(a), math.sin(a)) for a in phi), 1.0 + 0.0j])
        return e[self._frame[0]]

    def _advance_frame(self, f_rows: list[tuple[float, float, float, float, float]]
                       ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Turn each island's frame by its frequency over one step: (e^{jΦ}, e^{-jΦ}) per element for this step,
        (None, None) while every frame is the 60 Hz one.

        An island within ``_FRAME_MIN_HZ`` of 60 Hz does not turn; once no island has turned for
        ``_FRAME_SETTLE_STEPS`` steps the stored histories are turned back into the 60 Hz frame (exact: they
        were all stored at the same angles) and the frames return to angle 0, so a grid near 60 Hz pays nothing.
        """
        fr = self._frame
        if fr is None:
            return None, None
        phi = self._frame_phi
        w = 2.0 * math.pi * self.dt
        turned = False
        for i, (members, weights) in enumerate(fr[1]):
            df = sum(f_rows[r][0] * c for r, c in zip(members, weights, strict=True)) - F0_HZ
            if abs(df) >= _FRAME_MIN_HZ:  # (NaN does not turn: the collapse check reports it)
                phi[i] = math.remainder(phi[i] + w * df, 2.0 * math.pi)
                turned = True
        if turned:
            self._frame_still = 0
        else:
            self._frame_still += 1
            if self._frame_still >= _FRAME_SETTLE_STEPS and any(phi):
                e = self._frame_phasors(phi)
                self._hist *= e
                self._dhist *= e
                phi[:] = [0.0] * len(phi)
        if not any(phi):
            return None, None
        ph = self._frame_phasors(phi)
        return ph, ph.conj()

    def _rows_of(self, vl: list[complex]) -> list[list[complex]]:
        """Every bank's terminal voltages (rows of three Python complex numbers) from the observed ones."""
        return [[vl[i], vl[j], vl[k]] for i, j, k in self._obs_rows]

    def _one_step(self) -> None:
        dt = self.dt
        t_end = self.t_ns + self.dt_ns
        fast = self._fast
        f_rows = self.source_rows()  # (the latest step's frequencies: loads, the warm-start frame)
        self._rows = None
        changed = self._apply_events(t_end)
        if self._ld is not None:
            self._update_loads(t_end, f_rows)
        if changed or self._dirty:
            self._dirty = False
            sol = self._solve_obs(self._vb)
            if sol is None:
                return
            vrows = self._rows_of((sol.v_obs if fast else sol).tolist())
            if self.gfm.n and self.gfm.relimit(self._gfm_rows(vrows)):
                sol, vrows = self._limit_gfms(sol, True)
                if sol is None:
                    return
            self._vb = self._vb_prev = sol.x if fast else sol  # (no extrapolation across a discontinuity)
            self._vo = sol.v_obs if fast else sol
            self._vl = self._vo.tolist()  # (every observed node; `vrows` holds the sources' terminals)
            self._vrows = vrows
            self._hn = self._dn = 0
        rows = self._vrows  # (the terminal voltages of the latest solve as Python complex numbers)
        if self._off_rows:
            rows = self._open_circuit(rows)
        for b, i0, i1 in self._bank_rows:
            b.predict(rows[i0:i1], dt)
        # predictor warm start: extrapolation of the last predictor solutions (cubic once there are four),
        # else, as the first steps after a discontinuity, linear extrapolation of the last two solutions; the
        # histories are kept in each island's rotating frame (`_advance_frame`): ph turns a stored solution
        # into the 60 Hz frame of this step, phc back (None: every island in the 60 Hz frame)
        hn = self._hn
        basis = self._basis
        ph, phc = self._advance_frame(f_rows) if hn else self._init_frame()
        if hn >= 2:
            x0 = _dot(self._pcoef[min(hn, 4)][self._hi], self._hist)
            if ph is not None:
                x0 *= ph
            sol = self._solve_obs(x0, self._linear_start)
        else:
            sol = self._solve_obs(self._linear_start())
        if sol is None:
            return
        rows = self._rows_of((sol.v_obs if fast else sol).tolist())
        gfm = self.gfm
        if gfm.n and gfm.relimit(rows[:gfm.n] if not self._off_rows else self._gfm_rows(rows)):
            sol, rows = self._limit_gfms(sol, True)
            if sol is None:
                return
        if self._basis is not basis:  # (a new factorisation: `_solve_obs` restarted the histories)
            hn = 0
            basis = self._basis
            ph = phc = None
        vb_p = sol.x if fast else sol
        ref_p = sol.x_ref if fast else sol
        if self._off_rows:
            rows = self._open_circuit(rows)
        for b, i0, i1 in self._bank_rows:
            b.correct(rows[i0:i1], dt)
        # corrector warm start: the predictor's solution plus the extrapolated corrector − predictor difference
        # (its solution needs no refinement: the difference's extrapolation damps the errors it feeds back)
        dn = self._dn
        if dn:
            vb0 = _dot(self._dcoef[min(dn, 2)][self._di], self._dhist)
            if ph is not None:
                vb0 *= ph
            vb0 += ref_p
            sol = self._solve_obs(vb0, vb_p, refine=False)
        else:
            sol = self._solve_obs(vb_p, refine=False)
        if sol is None:
            return
        vl = (sol.v_obs if fast else sol).tolist()
        rows = self._rows_of(vl)
        if gfm.n and gfm.relimit(rows[:gfm.n] if not self._off_rows else self._gfm_rows(rows)):
            sol, rows = self._limit_gfms(sol, False)
            if sol is None:
                return
            vl = (sol.v_obs if fast else sol).tolist()
        vb_c = sol.x if fast else sol
        if self._basis is basis:
            hi, di = self._hi, self._di
            np.subtract(vb_c, ref_p, out=self._dhist[di])
            if phc is None:
                self._hist[hi] = ref_p
            else:
                np.multiply(ref_p, phc, out=self._hist[hi])
                self._dhist[di] *= phc
            self._hi, self._hn = (hi + 1) % 4, hn + 1
            self._di, self._dn = (di + 1) % 2, dn + 1
        self._vb_prev = self._vb
        self._vb = vb_c
        self._vo = vo = sol.v_obs if fast else sol
        self._vl = vl
        self._vrows = rows
        self._sol = sol
        self._v_full = None
        if self.gfl.n:
            g0, g1 = self._gfl_span_rows
            trips = self.gfl.check_ride_through(t_end / NS_PER_S, dt, rows[g0:g1])
            if trips:
                self._pending_trips.extend(trips)
                self._dirty = True  # injections changed: re-solve before the next predictor
        if self._relays:
            self._check_relays(t_end, rows)
        if self._bf_scalar:
            self._update_bus_freq_scalar(vl)
        else:
            self._update_bus_freq(vo)
        self._check_collapse()
        self.t_ns = t_end

    def _check_collapse(self) -> None:
        """Frequency or terminal voltage of a voltage source outside physical ranges (NaN included).

        Keeps the banks' output rows of this step for `_make_outputs`.
        """
        lo, hi = self.f_limits_hz
        v_lo, v_hi = self.v_collapse_pu, self.v_max_pu
        gfl = self.gfl
        off = self._off_rows
        rows: list[tuple[float, float, float, float, float]] = []
        for b in self._banks:
            r = b.out_rows()
            i0 = len(rows)
            rows += r
            if b is gfl:
                continue
            # (a Python loop beats numpy reductions on a handful of values; NaN fails the comparison)
            for k, (f, _, _, vm, _) in enumerate(r):
                if off and i0 + k in off:  # (a tripped source runs unloaded, off the network)
                    continue
                if not lo < f < hi:
                    self._collapse(f"frequency of {b.names[k]} is {f:.3f} Hz, outside [{lo}, {hi}] Hz",
                                   CollapseCause.FREQUENCY_OUT_OF_RANGE)
                    return
                if not v_lo < vm < v_hi:
                    self._collapse(f"voltage at {b.names[k]} is {vm:.3f} pu (collapse limits "
                                   f"{self.v_collapse_pu}–{self.v_max_pu} pu)", CollapseCause.VOLTAGE_OUT_OF_RANGE)
                    return
        if self._slip_lim is not None:
            if self._slip_groups is None:
                self._slip_groups = self._sync_groups()
                self._slip_t0_ns = self.t_ns
            if self._slip_groups and self._check_sync(rows):
                return
        self._rows = self._mask_tripped(rows) if off else rows

    def _sync_groups(self) -> list[tuple[int, list[list[Any]]]]:
        """Per energised island with two or more untripped voltage sources (GFMs, diesels, the substation): its
        first source as the reference and every other one with its relative angle (rad) set to 0."""
        return [(g[0][0], [[i, 0.0] for i, _ in g[1:]]) for g in self._source_islands()[1].values() if len(g) > 1]

    def _source_islands(self) -> tuple[np.ndarray, dict[int, list[tuple[int, float]]]]:
        """The network's island label per node, and per label the untripped voltage sources in that island as
        (row in `names` order, rating VA), in row order with the substation last."""
        islands = getattr(self.network, "islands", None)
        labels = np.asarray(islands()) if islands is not None else np.zeros(self.n_nodes, dtype=np.int64)
        by_label: dict[int, list[tuple[int, float]]] = {}
        # (per node: without a line the phases of a bus are islands of their own)
        for i, b, k in self._vs_rows:
            if i not in self._off_rows:
                for lab in dict.fromkeys(labels[b.nodes[k]].tolist()):
                    by_label.setdefault(int(lab), []).append((i, float(b.s_base[k])))
        if self.sub.n:
            for lab in dict.fromkeys(labels[self.sub.nodes[0]].tolist()):
                by_label.setdefault(int(lab), []).append((len(self.names) - 1, float(self.sub.s_base[0])))
        return labels, by_label

    def _check_sync(self, rows: list[tuple[float, float, float, float, float]]) -> bool:
        """Integrate each voltage source's angle relative to its island's reference over the step; collapse
        (True) once one moved by more than ``max_pole_slip_deg``.

        The sources of one island share one frequency in any synchronous state, so their relative angle stays
        bounded (tens of degrees in a transient).  A relative angle that keeps growing is a pole slip: the
        power between them beats at the slip frequency, and the quasi-static 60 Hz phasor network no longer
        describes the island.
        """
        lim = self._slip_lim
        assert lim is not None
        w = 2.0 * math.pi * self.dt
        for ref, others in self._slip_groups or ():
            f_ref = rows[ref][0]
            for m in others:
                ang = m[1] + w * (rows[m[0]][0] - f_ref)
                m[1] = ang
                if abs(ang) > lim:
                    i = m[0]
                    self._collapse(
                        f"{self.names[i]} lost synchronism with {self.names[ref]}: relative angle "
                        f"{math.degrees(ang):+.0f}° since {self._slip_t0_ns / NS_PER_S:g} s (limit "
                        f"{self.max_pole_slip_deg:g}°; {rows[i][0]:.2f} Hz against {f_ref:.2f} Hz)",
                        CollapseCause.LOSS_OF_SYNCHRONISM)
                    return True
        return False

    # ---- bus frequency (GridLAB-D FM_SIMPLE) ---------------------------------------------------------
    def _init_bus_freq(self) -> None:
        self._mon_all = np.concatenate(self._mon_nodes) if self._mon_nodes else np.zeros(0, dtype=np.int64)
        self._mon_bus = np.repeat(np.arange(len(self._mon_nodes)), [len(n) for n in self._mon_nodes])
        self._mon_inv = 1.0 / np.maximum(np.array([len(n) for n in self._mon_nodes], dtype=float), 1.0)
        self._prev_v = self._vo[self._mon_obs]
        ends = np.cumsum([len(n) for n in self._mon_nodes]).tolist()
        self._mon_ranges = [(name, i1 - len(nd), i1, float(inv)) for name, nd, i1, inv in zip(
            self.monitor_buses, self._mon_nodes, ends, self._mon_inv, strict=True)]
        self._f_node: np.ndarray | list[float] = np.full(self._mon_all.size, W_REF / (2 * math.pi))
        self._mon_vbase: np.ndarray | None = None
        # a handful of monitored nodes: the filter runs on Python numbers (numpy's per-call overhead dominates)
        self._bf_scalar = 0 < self._mon_all.size <= _BUS_FREQ_SCALAR_MAX
        if self._bf_scalar:
            self._f_node = self._f_node.tolist()
            self._prev_l = self._prev_v.tolist()
            self._mon_obs_l = self._mon_obs.tolist()
            self._bf_c = (1.0 / (2 * math.pi * self.dt), W_REF / (2 * math.pi), self.dt / self._bus_freq_tf)

    def _update_bus_freq_scalar(self, vl: list[complex]) -> None:
        """`_update_bus_freq` on Python numbers (``vl``: the observed voltages as a list), same arithmetic."""
        c1, c2, a = self._bf_c
        fn: Any = self._f_node
        prev = self._prev_l
        atan2 = math.atan2
        for j, i in enumerate(self._mon_obs_l):
            v = vl[i]
            z = v * prev[j].conjugate()
            f = fn[j]
            fn[j] = f + a * ((atan2(z.imag, z.real) * c1 + c2) - f)
            prev[j] = v

    def _update_bus_freq(self, vo: np.ndarray) -> None:
        """FM_SIMPLE: f_raw = (Δangle/dt + ω_ref)/2π per phase, first-order filter (explicit Euler).

        ``vo``: the observed voltages of the latest solve (``self._mon_obs`` picks the monitored nodes).
        """
        if not self._mon_all.size:
            return
        vm = vo[self._mon_obs]
        z = vm * self._prev_v.conj()
        d = np.arctan2(z.imag, z.real)  # (= np.angle) wrapped angle change over the step; 0 on dead nodes
        a = self.dt / self._bus_freq_tf
        f_raw = d * (1.0 / (2 * math.pi * self.dt)) + W_REF / (2 * math.pi)
        self._f_node += a * (f_raw - self._f_node)
        self._prev_v = vm

    # ---- outputs -------------------------------------------------------------------------------------
    def _make_outputs(self) -> GridOutputs:
        rows = self.source_rows()
        n = len(rows)
        # one block for all (built from Python floats: cheaper than concatenating per-bank arrays; the columns
        # of the rows, flattened, go straight into the block, which saves a transpose and a copy); the outputs
        # are its rows
        flat: list[float] = []
        for col in zip(*rows, strict=True):
            flat += col
        blk = np.empty(8 * n)
        blk[:5 * n] = flat
        b2 = blk.reshape(8, n)  # (slices of the 2-D block and its rows: fewer views than 1-D slices)
        np.multiply(b2[1:3], self._s_base2, out=b2[5:7])
        f, p_pu, q_pu, v_pu, pset, p_w, q_var, s_pu = b2
        np.hypot(p_pu, q_pu, out=s_pu)
        online = self._all_online.copy()
        if self._gfl_span is not None and not self.gfl.ride._quiet:  # (quiet: every GFL online)
            online[self._gfl_span] = self.gfl.ride.online
        bus_f = self.bus_frequencies()
        # (the frozen dataclass's __init__ sets its 18 fields one object.__setattr__ at a time; it has no
        # validation, so the instance is filled in one dict update: the same object, ~4x cheaper)
        out = object.__new__(GridOutputs)
        out.__dict__.update(
            t_ns=self.t_ns, names=self.names, kinds=self.kinds, f_hz=f,
            p_w=p_w, q_var=q_var, p_pu=p_pu, q_pu=q_pu, s_pu=s_pu, v_pu=v_pu,
            pset_pu=pset, online=online,
            bus_freq_hz=bus_f, trips=tuple(self._pending_trips),
            collapsed=self.collapsed, collapse_t_ns=self.collapse_t_ns, collapse_reason=self.collapse_reason,
            collapse_cause=self.collapse_cause,
        )
        return out

    @property
    def outputs(self) -> GridOutputs:
        """Outputs of the latest step (or of the initial state)."""
        out = self._outputs
        if out is None:
            out = self._outputs = self._make_outputs()
        return out

    # ---- per-step numbers without GridOutputs (see `advance`) -------------------------------------------
    def source_rows(self) -> list[tuple[float, float, float, float, float]]:
        """(f Hz, p pu, q pu, v pu, set-point pu) per source, in the order of ``names``: `outputs`' columns
        ``f_hz``, ``p_pu``, ``q_pu``, ``v_pu``, ``pset_pu`` as Python floats."""
        rows = self._rows  # (the latest step's, kept by the collapse check)
        if rows is None:
            rows = []
            for b in self._banks:
                rows += b.out_rows()
            if self._off_rows:
                rows = self._mask_tripped(rows)
        return rows

    def online_flags(self) -> tuple[bool, ...]:
        """`outputs.online` as a tuple (False: a GFL tripped by its ride-through protection)."""
        if self._gfl_span is None or self.gfl.ride._quiet:
            return self._all_online_tuple
        online = self._all_online.copy()
        online[self._gfl_span] = self.gfl.ride.online
        return tuple(online.tolist())

    def gfm_filtered(self) -> list[list[float]]:
        """The GFMs' filtered p, q, v (pu; the droop's own measurements), one [p, q, v] per GFM (``gfm.filt``)."""
        return [x[0:3] for x in self.gfm._x]

    def bus_frequencies(self) -> dict[str, float]:
        """`outputs.bus_freq_hz`: FM_SIMPLE frequency (Hz) of each monitored bus."""
        fl = self._f_node if isinstance(self._f_node, list) else self._f_node.tolist()
        return {name: sum(fl[i0:i1]) * inv for name, i0, i1, inv in self._mon_ranges}

    def voltages(self) -> np.ndarray:
        """Node voltages (V) of the latest solve."""
        return self._v.copy()

    def monitored_voltages_pu(self) -> dict[str, float]:
        """Mean phase-voltage magnitude (pu of the node's base) at each monitored bus, after the latest solve.

        From the solve's observed voltages, so without the full node-voltage product `voltages` needs (~17 µs
        on the IEEE 123 islands); 0.0 for a bus without nodes.
        """
        if self._mon_vbase is None:
            vb = np.asarray(self.network.v_base, dtype=float)[self._mon_all]
            self._mon_vbase = np.where(vb > 0, vb, 1.0)
        m = (np.abs(self._vo[self._mon_obs]) / self._mon_vbase).tolist()
        return {name: sum(m[i0:i1]) / (i1 - i0) if i1 > i0 else 0.0 for name, i0, i1, _ in self._mon_ranges}


_BAL = np.exp(-2j * np.pi / 3 * np.arange(3))
