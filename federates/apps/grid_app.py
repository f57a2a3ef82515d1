"""The grid federate: wraps ``grid.sim.GridSim`` (pure) for the bus. No physics here, only I/O.

Publishes, every ``publish_every`` steps, the local measurements of each source (``gfm/<name>``,
``gfl/<name>``, ``diesel/<name>``), the frequency and voltage of monitored buses (``bus/<bus>``), and as
they happen trips (``events/trip``) and a collapse (``events/collapse``). Subscribes to one set-point key per
GFM (default ``dac-<gfm>/pset``; ``none`` keeps the GFM at its initial set-point). The set-point visible at
a grant is applied to the step that starts there and stays in force until the next one arrives (a ``pset``
event overrides it until then).

``inputs`` makes load blocks and switches federates of their own (a load model, a protection relay, an
operator): each entry subscribes to one key, ``LoadScale`` or ``LoadPower`` for a block of loads,
``SwitchState`` for a switch. A new value visible at grant ``g > 0`` acts exactly like a scripted event
``at: g`` (in the step that ends at ``g``; by the delivery rule, a federate publishing at ``t`` in lockstep
with the grid acts at the grid's next step); an initial value (visible at grant 0) acts like an event at 0.
A value that leaves its loads or switch as they are changes nothing (no event).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from federates.apps.base import App
from federates.engine.federate import Federate, Grant, Input, Publication
from federates.engine.messages import (
    BusMeasurement,
    CollapseEvent,
    DieselMeasurement,
    GflMeasurement,
    GfmMeasurement,
    GridEvent,
    GridEvents,
    LoadPower,
    LoadScale,
    Setpoint,
    SwitchState,
    TripEvent,
    TripEvents,
)
from federates.engine.timing import parse_duration

__all__ = ["GridApp", "GridParams"]


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid")


class GfmSpec(_Spec):
    bus: str = Field(description="three-phase bus of the inverter")
    rating_kva: float = Field(gt=0, description="inverter rating, kVA")
    p0_kw: float | None = Field(None, description="initial output, kW (None: swing source in the power flow)")
    q0_kvar: float = Field(0.0, description="initial reactive output, kvar")
    v_set_pu: float = Field(1.0, gt=0, description="voltage set-point, pu")
    pset_key: str | None = Field(
        "", description="key of its set-point input; '' means dac-<name>/pset, null keeps the initial set-point"
    )
    params: dict[str, Any] = Field(default_factory=dict, description="grid.devices.gfm.GfmParams overrides")
    protection: dict[str, Any] = Field(
        default_factory=dict,
        description="its relay, grid.devices.protection.SourceProtection: {uf|of|uv|ov: [[pickup, delay_s], ...]} "
        "(Hz or pu of nominal L-N); none: unprotected",
    )


class DieselSpec(_Spec):
    bus: str = Field(description="three-phase bus of the generator")
    rating_kva: float = Field(gt=0, description="generator rating, kVA")
    p0_kw: float | None = Field(None, description="initial output, kW (None: swing source)")
    q0_kvar: float = Field(0.0, description="initial reactive output, kvar")
    v_set_pu: float = Field(1.0, gt=0, description="voltage set-point, pu")
    params: dict[str, Any] = Field(default_factory=dict, description="grid.devices.diesel.DieselParams overrides")
    protection: dict[str, Any] = Field(
        default_factory=dict,
        description="its relay, grid.devices.protection.SourceProtection: {uf|of|uv|ov: [[pickup, delay_s], ...]} "
        "(Hz or pu of nominal L-N); none: unprotected",
    )


class GflSpec(_Spec):
    bus: str = Field(description="three-phase bus of the inverter")
    rating_kva: float = Field(gt=0, description="inverter rating, kVA")
    p_ref_pu: float = Field(1.0, description="active power reference (available PV), pu of rating")
    q_ref_pu: float = Field(0.0, description="reactive power reference, pu of rating")
    params: dict[str, Any] = Field(default_factory=dict, description="grid.devices.gfl.GflParams overrides")


class EventSpec(_Spec):
    """One scheduled event. Give ``at`` and exactly one of switch / load / redispatch / gfl_ref / pset."""

    at: str = Field(description="simulated time, e.g. '1s'")
    switch: str | None = Field(None, description="switch name (OpenDSS line with switch=yes, e.g. Sw3)")
    closed: bool | None = Field(None, description="with switch: new state")
    load: str | None = Field(None, description="load name, or 'all'")
    p_scale: float | None = Field(None, ge=0, description="with load: P relative to its base value")
    q_scale: float | None = Field(None, ge=0, description="with load: Q relative to its base (default p_scale)")
    redispatch: str | None = Field(None, description="diesel name")
    p_ref_pu: float | None = Field(None, description="with redispatch or gfl_ref: new P reference, pu")
    f_ref_hz: float | None = Field(None, gt=0, description="with redispatch: new speed reference, Hz")
    gfl_ref: str | None = Field(None, description="GFL name whose references change")
    pset: str | None = Field(None, description="GFM name whose set-point is stepped (overrides its input)")
    pset_pu: float | None = Field(None, description="with pset: new set-point, pu")
    note: str = Field("", description="free text shown in logs")

    @model_validator(mode="after")
    def _one_kind(self) -> EventSpec:
        kinds = [k for k in ("switch", "load", "redispatch", "gfl_ref", "pset") if getattr(self, k) is not None]
        if len(kinds) != 1:
            raise ValueError(f"an event needs exactly one of switch, load, redispatch, gfl_ref, pset (got {kinds})")
        need = {"switch": ["closed"], "load": ["p_scale"], "pset": ["pset_pu"]}.get(kinds[0], [])
        missing = [n for n in need if getattr(self, n) is None]
        if missing:
            raise ValueError(f"a {kinds[0]} event needs {', '.join(missing)}")
        parse_duration(self.at)
        return self


class LoadInput(_Spec):
    """A load block driven by a federate: a subscription of ``LoadScale`` (signal scale) or ``LoadPower``."""

    key: str = Field(description="subscription '<federate>/<publication>'")
    loads: list[str] | Literal["all"] = Field(description="the block: OpenDSS load names, or 'all'")
    signal: Literal["scale", "power"] = Field("scale", description="scale: LoadScale (multiples of the base "
                                              "powers); power: LoadPower (kW/kvar of the whole block)")


class SwitchInput(_Spec):
    """A switch driven by a federate: a subscription of ``SwitchState``."""

    key: str = Field(description="subscription '<federate>/<publication>'")
    switch: str = Field(description="switch name (OpenDSS line with switch=yes, e.g. Sw3)")


class InputsSpec(_Spec):
    loads: list[LoadInput] = Field(default_factory=list, description="load blocks set by other federates")
    switches: list[SwitchInput] = Field(default_factory=list, description="switches set by other federates")


class GridParams(_Spec):
    feeder: str = Field("ieee123", description="'ieee123' (shipped) or a path to an OpenDSS master file")
    load_scale: float = Field(1.0, gt=0, description="multiply every load by this factor")
    switches: dict[str, bool] = Field(default_factory=dict, description="initial switch states (true = closed)")
    gfm: dict[str, GfmSpec] = Field(default_factory=dict)
    diesel: dict[str, DieselSpec] = Field(default_factory=dict)
    gfl: dict[str, GflSpec] = Field(default_factory=dict)
    events: list[EventSpec] = Field(default_factory=list)
    inputs: InputsSpec = Field(default_factory=InputsSpec, description="load blocks and switches set over the "
                               "bus by other federates (module docstring)")
    monitor_buses: list[str] = Field(default_factory=list, description="buses whose frequency is published")
    publish_every: int = Field(1, ge=1, description="publish measurements every N steps")
    load_blocks: list[dict[str, Any]] = Field(
        default_factory=list,
        description="load dynamics per block, grid.loads.LoadDynamics: {name, loads | buses, kpf, kqf, "
        "cold_load: {m0, tau_s}}; none: static ZIP loads",
    )
    f_limits_hz: tuple[float, float] = Field((45.0, 75.0), description="collapse outside this frequency range")
    max_pole_slip_deg: float | None = Field(
        360.0, gt=0.0, description="collapse once two voltage sources of one island slip apart by more than this "
        "angle (deg; one pole slip = 360); null: never"
    )
    stop_on_collapse: bool = Field(
        False, description="after a collapse, request the stop time at once instead of stepping on (the log keeps "
        "the collapse event; nothing more is published)"
    )


def _input_problems(inputs: InputsSpec, network: Any) -> list[str]:
    """Unknown loads or switches, and blocks whose base power a LoadPower cannot be shared by."""
    problems = []
    by_name = {ld.name.lower(): ld for ld in network.loads}
    for i, li in enumerate(inputs.loads):
        names = list(by_name) if li.loads == "all" else [n.lower() for n in li.loads]
        unknown = [n for n in names if n not in by_name]
        if unknown or not names:
            problems.append(f"params.inputs.loads.{i}.loads: unknown loads {unknown or '(none given)'}; the "
                            f"feeder's loads include {', '.join(sorted(by_name)[:8])}, ...")
        elif li.signal == "power" and sum(by_name[n].p_w for n in names) <= 0:
            problems.append(f"params.inputs.loads.{i}: the block has no base P to share a LoadPower by; use "
                            "signal: scale")
    switches = getattr(network, "switches", {})
    for i, si in enumerate(inputs.switches):
        if si.switch.lower() not in switches:
            problems.append(f"params.inputs.switches.{i}.switch: unknown switch {si.switch!r}; the feeder has "
                            f"{', '.join(sorted(switches))}")
    return problems


def _block_scalers(li: LoadInput, network: Any) -> list[tuple[str | None, Any]]:
    """Per load of the block (None: all at once), the function from the input's value to (p_scale, q_scale).

    A LoadPower is shared in proportion to the base powers: every load of the block gets the same scale,
    P / sum(base P) (Q by sum(base Q), or as P when q_kvar is None)."""
    by_name = {ld.name.lower(): ld for ld in network.loads}
    names: list[str | None] = [None] if li.loads == "all" else [n.lower() for n in li.loads]
    if li.signal == "scale":
        return [(n, lambda v: (v.p_scale, v.q_scale)) for n in names]
    block = list(by_name.values()) if li.loads == "all" else [by_name[n] for n in names if n is not None]
    p_base = sum(ld.p_w for ld in block)
    q_base = sum(ld.q_var for ld in block)

    def scale(v: LoadPower) -> tuple[float, float | None]:
        ps = v.p_kw * 1e3 / p_base
        if v.q_kvar is None:
            return ps, None
        if q_base <= 0:
            if v.q_kvar:
                raise ValueError(f"{li.key}: q_kvar={v.q_kvar} for a block without base Q")
            return ps, 0.0
        return ps, v.q_kvar * 1e3 / q_base

    return [(n, scale) for n in names]


_SHIPPED = Path(__file__).resolve().parents[2] / "grid" / "data" / "ieee123"


def _feeder_path(feeder: str) -> Path | None:
    """'ieee123': the shipped feeder with its tie switches Sw7 (151-300) and Sw8 (54-94) on the real buses."""
    if feeder == "ieee123":
        return _SHIPPED / "IEEE123Switches.dss"
    if feeder == "ieee123-master":
        return None
    return Path(feeder)


_BUILT: dict[tuple[str, int], Any] = {}


class GridApp(App):
    """Three-phase phasor grid (grid.sim.GridSim): sources, network, events; publishes local measurements."""

    Params = GridParams
    example_params: ClassVar[dict[str, Any]] = {
        "gfm": {"gfm1": {"bus": "93", "rating_kva": 500}},
        "diesel": {"dg1": {"bus": "76", "rating_kva": 1000, "p0_kw": 500}},
        "gfl": {"gfl1": {"bus": "89", "rating_kva": 120}}, "monitor_buses": ["76"]}

    @classmethod
    def check(cls, name: str, params: Any, scenario: Any) -> list[str]:
        p: GridParams = params
        problems = []
        path = _feeder_path(p.feeder)
        if path is not None and not path.exists():
            problems.append(f"params.feeder: {path} does not exist (use 'ieee123' or an OpenDSS master file)")
        names = [*p.gfm, *p.diesel, *p.gfl]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            problems.append(f"params: device names must be unique across gfm/diesel/gfl, repeated: {dup}")
        if not p.gfm and not p.diesel:
            problems.append("params: at least one GFM or diesel is needed to form the grid")
        from grid.checks import grid_problems

        problems += [f"params.{line}" for line in grid_problems(p.model_dump())]
        for i, ev in enumerate(p.events):
            t = parse_duration(ev.at)
            if t > scenario.stop_time:
                problems.append(f"params.events.{i}: at {ev.at} is after the stop time; remove it or extend stop_time")
            if ev.redispatch is not None and ev.redispatch not in p.diesel:
                problems.append(f"params.events.{i}.redispatch: no diesel named {ev.redispatch!r}")
            if ev.gfl_ref is not None and ev.gfl_ref not in p.gfl:
                problems.append(f"params.events.{i}.gfl_ref: no GFL named {ev.gfl_ref!r}")
            if ev.pset is not None and ev.pset not in p.gfm:
                problems.append(f"params.events.{i}.pset: no GFM named {ev.pset!r}")
        spec = scenario.federates[name]
        if problems:
            return problems
        try:
            # (absurd ratings overflow on the way to the error that names them: the error says it, not numpy)
            with np.errstate(all="ignore"):
                built = _BUILT[(p.model_dump_json(), spec.period)] = cls._build(p, spec.period)
                sim = built[0]
        except (ValueError, KeyError, RuntimeError) as exc:
            first = str(exc).strip().splitlines()  # (one line: a pydantic error would print its whole report)
            problems.append(f"params: the grid cannot be built: {' '.join(first[:3])}")
            return problems
        return problems + _input_problems(p.inputs, sim.network)

    @staticmethod
    def _build(p: GridParams, dt_ns: int) -> tuple[Any, dict[int, tuple[Any, GridEvent]]]:
        """The simulator, and each scheduled event object given to it with its record (`GridEvents`), by the
        object's id (`grid.sim.StepReport.events` reports those objects as it applies them)."""
        from grid.devices.diesel import DieselParams
        from grid.devices.gfl import GflParams
        from grid.devices.gfm import GfmParams
        from grid.devices.protection import SourceProtection
        from grid.feeder import load_feeder
        from grid.loads import LoadDynamics
        from grid.network import Network
        from grid.sim import (
            DieselSource,
            GflRefStep,
            GflSource,
            GfmSource,
            GridSim,
            LoadStep,
            PsetStep,
            Redispatch,
            SwitchEvent,
        )

        network = Network.from_feeder(load_feeder(_feeder_path(p.feeder)))
        for sw, closed in p.switches.items():
            network.set_switch(sw.lower(), closed)
        sources: list[Any] = []
        for n, g in p.gfm.items():
            sources.append(
                GfmSource(
                    n,
                    g.bus,
                    GfmParams(rated_power_va=g.rating_kva * 1e3, **g.params),
                    None if g.p0_kw is None else g.p0_kw * 1e3,
                    g.q0_kvar * 1e3,
                    g.v_set_pu,
                    protection=SourceProtection.model_validate(g.protection) if g.protection else None,
                )
            )
        for n, d in p.diesel.items():
            sources.append(
                DieselSource(
                    n,
                    d.bus,
                    DieselParams(rated_power_va=d.rating_kva * 1e3, **d.params),
                    None if d.p0_kw is None else d.p0_kw * 1e3,
                    d.q0_kvar * 1e3,
                    d.v_set_pu,
                    protection=SourceProtection.model_validate(d.protection) if d.protection else None,
                )
            )
        for n, f in p.gfl.items():
            sources.append(
                GflSource(n, f.bus, GflParams(rated_power_va=f.rating_kva * 1e3, **f.params), f.p_ref_pu, f.q_ref_pu)
            )
        events: list[Any] = []
        if p.load_scale != 1.0:
            events.append(LoadStep(0, None, p.load_scale))
        records: dict[int, tuple[Any, GridEvent]] = {}
        for ev in p.events:
            t = parse_duration(ev.at)
            if ev.switch is not None:
                assert ev.closed is not None
                events.append(SwitchEvent(t, ev.switch.lower(), ev.closed))
            elif ev.load is not None:
                assert ev.p_scale is not None
                events.append(LoadStep(t, None if ev.load == "all" else ev.load, ev.p_scale, ev.q_scale))
            elif ev.redispatch is not None:
                events.append(Redispatch(t, ev.redispatch, ev.p_ref_pu, ev.f_ref_hz))
            elif ev.gfl_ref is not None:
                events.append(GflRefStep(t, ev.gfl_ref, ev.p_ref_pu))
            elif ev.pset is not None:
                assert ev.pset_pu is not None
                events.append(PsetStep(t, ev.pset, ev.pset_pu))
            # (holding the object keeps its id from being reused by an event that arrives as an input)
            records[id(events[-1])] = (events[-1], _grid_event(ev))
        sim = GridSim(
            network,
            sources,
            dt_ns=dt_ns,
            events=events,
            monitor_buses=p.monitor_buses or None,
            f_limits_hz=p.f_limits_hz,
            max_pole_slip_deg=p.max_pole_slip_deg,
            load_dynamics=[LoadDynamics.model_validate(b) for b in p.load_blocks],
        )
        return sim, records

    def setup(self, fed: Federate) -> None:
        p: GridParams = self.params
        built = _BUILT.pop((p.model_dump_json(), fed.grid.period), None)  # checked (and built) just before
        self.sim, records = built if built is not None else self._build(p, fed.grid.period)
        self._records: dict[int, tuple[Any, GridEvent]] = records  # the scenario's events by id: (object, record)
        self.pub_gfm: dict[str, Publication[GfmMeasurement]] = {
            n: fed.publish(f"gfm/{n}", GfmMeasurement, description=f"local measurements of GFM {n}") for n in p.gfm
        }
        self.pub_gfl: dict[str, Publication[GflMeasurement]] = {
            n: fed.publish(f"gfl/{n}", GflMeasurement, description=f"output of GFL {n}") for n in p.gfl
        }
        self.pub_dg: dict[str, Publication[DieselMeasurement]] = {
            n: fed.publish(f"diesel/{n}", DieselMeasurement, description=f"diesel {n}") for n in p.diesel
        }
        self.pub_bus: dict[str, Publication[BusMeasurement]] = {
            b: fed.publish(f"bus/{b}", BusMeasurement, description=f"bus {b} frequency and voltage")
            for b in self.sim.monitor_buses
        }
        self.pub_trip: Publication[TripEvents] = fed.publish("events/trip", TripEvents,
                                                            description="every trip of a step")
        self.pub_collapse: Publication[CollapseEvent] = fed.publish("events/collapse", CollapseEvent)
        self.pub_events: Publication[GridEvents] = fed.publish(
            "events/scheduled", GridEvents, description="the scenario's events (switching, load steps, "
            "re-dispatch, set-point steps), published in the step that applies them")
        self.inputs: dict[str, Input[Setpoint]] = {}
        for n, g in p.gfm.items():
            key = f"dac-{n}/pset" if g.pset_key == "" else g.pset_key
            if key:
                self.inputs[n] = fed.subscribe(key, Setpoint)
        self.load_inputs: list[tuple[Input[Any], str | None, Any]] = []  # (input, load or None for all, scaler)
        for li in p.inputs.loads:
            model = LoadScale if li.signal == "scale" else LoadPower
            inp: Input[Any] = fed.subscribe(li.key, model)
            for name, scaler in _block_scalers(li, self.sim.network):
                self.load_inputs.append((inp, name, scaler))
        self.switch_inputs: list[tuple[Input[SwitchState], str]] = [
            (fed.subscribe(si.key, SwitchState), si.switch.lower()) for si in p.inputs.switches]
        self._all_loads = [ld.name for ld in self.sim.network.loads]
        self._held: list[Any] = []  # events from initial values (grant 0), for the first step
        self._kinds = dict(zip(self.sim.names, self.sim.kinds, strict=True))
        self.steps = 0
        self.collapse_sent = False
        self.done_early = False

    def initialize(self, fed: Federate) -> None:
        kind_code = {"gfm": 0, "gfl": 1, "diesel": 2}
        pubs: dict[str, dict[str, Publication[Any]]] = {"gfm": self.pub_gfm, "gfl": self.pub_gfl, "diesel": self.pub_dg}
        # per source, in the simulator's order: (kind, its publish_row, its index among the GFMs)
        self._plan = []
        n_gfm = 0
        for name, kind in zip(self.sim.names, self.sim.kinds, strict=True):
            self._plan.append((kind_code[kind], pubs[kind][name].publish_row, n_gfm if kind == "gfm" else -1))
            n_gfm += kind == "gfm"
        self._bus_plan = [(b, pub.publish_row) for b, pub in self.pub_bus.items()]
        self._publish()

    def step(self, fed: Federate, grant: Grant) -> None:
        from grid.sim import GridInputs

        events = self._input_events(fed.time) if self.load_inputs or self.switch_inputs else []
        if fed.time == 0:
            self._held = events  # (they act in the first step, as scripted events at 0 do)
            return  # outputs at t = 0 were published while initialising
        if self._held:
            events, self._held = [*self._held, *events], []
        # only the set-points that arrived at this grant: the simulator keeps the last one it was given
        psets = {n: inp.value.p_pu for n, inp in self.inputs.items() if inp.updated and inp.value is not None}
        rep = self.sim.advance(fed.time, GridInputs(pset_pu=psets, events=events) if psets or events else None)
        self.steps += 1
        if rep.events:  # the scenario's events among those the simulator applied in this step, in its order
            applied = [rec[1] for ev in rep.events if (rec := self._records.get(id(ev))) is not None and rec[0] is ev]
            if applied:
                self.pub_events.publish(GridEvents(events=applied))
        if rep.trips:
            self.pub_trip.publish(TripEvents(trips=[
                TripEvent(device=tr.device, kind=self._kinds[tr.device], t_s=tr.t_s, reason=tr.reason)
                for tr in rep.trips]))
        if rep.collapsed and not self.collapse_sent:
            self.collapse_sent = True
            self.pub_collapse.publish(
                CollapseEvent(t_s=(rep.collapse_t_ns or fed.time) / 1e9, cause=rep.collapse_cause or "unknown",
                              reason=rep.collapse_reason or "collapse")
            )
        if self.steps % self.params.publish_every == 0 and not rep.collapsed:
            self._publish()

    def _input_events(self, t: int) -> list[Any]:
        """The load and switch events of the inputs updated at this grant that change the load or switch,
        stamped ``t`` (for the step that ends at ``t``; initial values at grant 0 with the first step's end)."""
        from grid.sim import LoadStep, SwitchEvent

        at = t if t > 0 else self.sim.dt_ns
        sim = self.sim
        events: list[Any] = []
        for inp, load, scaler in self.load_inputs:
            if inp.updated and inp.value is not None:
                ps, qs = scaler(inp.value)
                now = (ps, ps if qs is None else qs)
                names = [load] if load is not None else self._all_loads
                if any(sim.solver.load_scale(n) != now for n in names):
                    events.append(LoadStep(at, load, ps, qs))
        for sw_inp, switch in self.switch_inputs:
            value = sw_inp.value
            if sw_inp.updated and value is not None and sim.network.switches[switch] != value.closed:
                events.append(SwitchEvent(at, switch, value.closed))
        return events

    def next_request(self, fed: Federate) -> tuple[int, bool]:
        """The next grid step; after a collapse with ``stop_on_collapse``, the end of the run (nothing more is
        published, so the others run on to the stop time without waiting for the grid)."""
        if self.collapse_sent and self.params.stop_on_collapse:
            return max(self.scenario.stop_time, fed.time + fed.grid.period), False
        return fed.time + fed.grid.period, False

    def _publish(self) -> None:
        # A GFM's local measurements are its droop's filtered p, q, v (what the DAC's algebra assumes:
        # ω = ω0 + mp(Pset − p_filtered)); publishing the unfiltered terminal power made the DAC chatter.
        # Python floats straight from the simulator (`GridSim.advance`), no GridOutputs arrays.
        sim = self.sim
        filt = sim.gfm_filtered()
        for (kind, publish_row, k), (f, p, q, v, ps), online in zip(
            self._plan, sim.source_rows(), sim.online_flags(), strict=True
        ):
            if kind == 0:
                pf, qf, vf = filt[k]
                publish_row(f, pf, qf, math.hypot(pf, qf), vf, ps)  # GfmMeasurement fields
            elif kind == 1:
                publish_row(f, p, q, v, not online)  # GflMeasurement
            else:
                publish_row(f, p, q, ps)  # DieselMeasurement
        if self._bus_plan:
            vpu = sim.monitored_voltages_pu()
            bus_f = sim.bus_frequencies()
            for b, publish_row in self._bus_plan:
                publish_row(bus_f[b], vpu[b])  # BusMeasurement


def _grid_event(ev: EventSpec) -> GridEvent:
    """The record of a scheduled event (`GridEvents`): its kind, target and what it sets."""
    at_s = parse_duration(ev.at) / 1e9
    if ev.switch is not None:
        return GridEvent(kind="switch", target=ev.switch, at_s=at_s, detail="closed" if ev.closed else "opened")
    fields = {"load": ("p_scale", "q_scale"), "redispatch": ("p_ref_pu", "f_ref_hz"), "gfl_ref": ("p_ref_pu",),
              "pset": ("pset_pu",)}
    for kind, names in fields.items():
        target = getattr(ev, kind)
        if target is not None:
            detail = ", ".join(f"{n}={getattr(ev, n)}" for n in names if getattr(ev, n) is not None)
            return GridEvent(kind=kind, target=target, at_s=at_s, detail=detail)
    raise AssertionError(f"event {ev!r} has no kind")  # (EventSpec's validator requires exactly one)
