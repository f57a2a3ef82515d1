"""``toy.plant``: a quasi-static islanded bus with droop GFMs, for testing the controllers without ``grid/``.

This is *test physics*, not a grid model: one bus, no network, no voltages (Q = 0, V = 1 pu), no protection.
A GFL is a power source at fixed P or, with a ``pset_key``, one that follows its set-point with lag Tp. The
plant exists so that the DAC agents, the secondary controller and the attacker can be integration-tested over
the bus before the phasor solver in ``grid/`` is available. It publishes exactly the keys the real ``grid``
federate publishes (``<self>/gfm/<gfm>``, ``<self>/gfl/<gfl>``) and subscribes to each GFM's set-point from a
configurable key, so a scenario can swap one for the other.

Per GFM i (GridLAB-D ``inverter_dyn`` droop form, frequencies in Hz, powers in pu of the rating S_i)::

    f_i   = f0 + mp_i·(Pset_i − pf_i)              algebraic droop
    dθ_i  = 2π·(f_i − f0)·dt                       angle relative to the nominal rotating frame
    P_i   = b_i·(θ_i − θ_bus)                      coupling to the common bus, pu/rad
    Σ_i S_i·P_i = P_load − Σ_gfl S_g·P_g           solved for θ_bus every step
    dpf_i = (P_i − pf_i)·(1 − e^(−dt/Tp))          measured-power low-pass filter, Tp = 10 ms

In steady state every f_i is the same, f − f0 = (Σ S_i·Pset_i − P_net) / Σ (S_i/mp_i): the primary-only
frequency deviation a DAC or secondary controller must correct. The run starts in that steady state.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from federates.apps.base import App
from federates.engine.federate import Federate, Grant, Input, Publication
from federates.engine.messages import GflMeasurement, GfmMeasurement, Setpoint
from federates.engine.timing import SECOND, parse_duration
from federates.errors import SimulationError

if TYPE_CHECKING:
    from federates.scenario import Scenario

__all__ = ["Plant", "PlantParams"]


class PlantGfm(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str = Field(min_length=1, description="inverter name; publishes <plant>/gfm/<name>")
    rating_kva: float = Field(gt=0, le=1e5, allow_inf_nan=False, description="rating S_i, kVA (at most 100 MVA)")
    mp_hz_per_pu: float = Field(0.6, gt=0, le=100.0, allow_inf_nan=False,
                                description="droop gain, Hz/pu (0.6 = 1 %)")
    b_pu_per_rad: float = Field(10.0, gt=0, le=1e4, allow_inf_nan=False, description="coupling to the bus, pu/rad")
    pset0_pu: float = Field(0.5, ge=-10.0, le=10.0, allow_inf_nan=False,
                            description="set-point until one arrives, pu")
    pset_key: str | None = Field(None, description="set-point key; default 'dac-<name>/pset'")


class PlantGfl(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str = Field(min_length=1, description="inverter name; publishes <plant>/gfl/<name>")
    rating_kva: float = Field(gt=0, le=1e5, allow_inf_nan=False, description="rating, kVA (at most 100 MVA)")
    p_pu: float = Field(0.5, ge=-10.0, le=10.0, allow_inf_nan=False,
                        description="initial (or fixed) active power, pu")
    pset_key: str | None = Field(
        None, description="dispatchable: follow this set-point key (clipped to [0, 1] pu, lag Tp)")


MAX_LOAD_PER_RATING = 10.0  # the largest load (kW) per kVA of inverter rating a plant accepts


class LoadStep(BaseModel):
    model_config = ConfigDict(extra="forbid")

    at: str = Field(description="time of the step, e.g. '3s'")
    load_kw: float = Field(ge=0, allow_inf_nan=False, description="load from then on, kW")


class PlantParams(BaseModel):
    model_config = ConfigDict(extra="forbid")

    gfms: list[PlantGfm] = Field(min_length=1, description="droop grid-forming inverters on the bus")
    gfls: list[PlantGfl] = Field(default_factory=list, description="grid-following inverters at fixed P")
    load_kw: float = Field(ge=0, allow_inf_nan=False, description="initial load, kW")
    load_steps: list[LoadStep] = Field(default_factory=list, description="load changes, in time order")
    f0_hz: float = Field(60.0, gt=0, le=1000.0, allow_inf_nan=False, description="nominal frequency, Hz")
    tp_s: float = Field(0.01, gt=0, le=3600.0, allow_inf_nan=False, description="power-measurement filter Tp, s")

    @model_validator(mode="after")
    def _check(self) -> PlantParams:
        names = [g.name for g in self.gfms] + [g.name for g in self.gfls]
        if len(set(names)) != len(names):
            raise ValueError(f"inverter names must be unique, got {names}")
        times = []
        for i, s in enumerate(self.load_steps):
            try:
                times.append(parse_duration(s.at))
            except ValueError as exc:
                raise ValueError(f"load_steps[{i}].at: {exc}") from exc
        if times != sorted(times):
            raise ValueError(f"load_steps must be in time order, got {[s.at for s in self.load_steps]}")
        # a load many times the inverters' total rating is no island this model describes (its frequency
        # would leave any physical range within a step): bad input, not a run that overflows
        limit = MAX_LOAD_PER_RATING * (sum(g.rating_kva for g in self.gfms) + sum(g.rating_kva for g in self.gfls))
        loads = [("load_kw", self.load_kw)] + [(f"load_steps[{i}].load_kw", s.load_kw)
                                               for i, s in enumerate(self.load_steps)]
        for where, kw in loads:
            if kw > limit:
                raise ValueError(f"{where} = {kw:g} kW is over {MAX_LOAD_PER_RATING:g} times the inverters' total "
                                 f"rating ({limit / MAX_LOAD_PER_RATING:g} kVA)")
        return self


class Plant(App):
    """Test physics: one islanded bus, droop GFMs, fixed or dispatchable GFLs; publishes the grid's keys."""

    Params = PlantParams
    example_params: ClassVar[dict[str, Any]] = {"gfms": [{"name": "gfm1", "rating_kva": 500}], "load_kw": 250}

    @classmethod
    def check(cls, name: str, params: Any, scenario: Scenario) -> list[str]:
        p: PlantParams = params
        problems = []
        for i, g in enumerate(p.gfms):
            key = g.pset_key or f"dac-{g.name}/pset"
            src = key.partition("/")[0]
            if src not in scenario.active():
                problems.append(f"params.gfms[{i}].pset_key: {key!r} names federate {src!r}, which is not in "
                                f"the run; add it or set pset_key (e.g. 'secondary/pset/{g.name}')")
        for i, gl in enumerate(p.gfls):
            src = (gl.pset_key or "").partition("/")[0]
            if gl.pset_key and src not in scenario.active():
                problems.append(f"params.gfls[{i}].pset_key: {gl.pset_key!r} names federate {src!r}, "
                                "which is not in the run")
        return problems

    def setup(self, fed: Federate) -> None:
        p: PlantParams = self.params
        self.s = np.array([g.rating_kva for g in p.gfms])
        self.mp = np.array([g.mp_hz_per_pu for g in p.gfms])
        self.b = np.array([g.b_pu_per_rad for g in p.gfms])
        self.s_gfl = np.array([g.rating_kva for g in p.gfls])
        self.p_gfl = np.array([g.p_pu for g in p.gfls])
        self.gfl_psets: list[Input[Setpoint] | None] = [
            fed.subscribe(g.pset_key, Setpoint, default=Setpoint(p_pu=g.p_pu)) if g.pset_key else None
            for g in p.gfls
        ]
        self.steps = [(parse_duration(s.at), s.load_kw) for s in p.load_steps]
        self.out_gfm: list[Publication[GfmMeasurement]] = [
            fed.publish(f"gfm/{g.name}", GfmMeasurement, description=f"{g.name} local measurements")
            for g in p.gfms
        ]
        self.out_gfl: list[Publication[GflMeasurement]] = [
            fed.publish(f"gfl/{g.name}", GflMeasurement, description=f"{g.name} output") for g in p.gfls
        ]
        self.psets: list[Input[Setpoint]] = [
            fed.subscribe(g.pset_key or f"dac-{g.name}/pset", Setpoint, default=Setpoint(p_pu=g.pset0_pu))
            for g in p.gfms
        ]
        # Start in the primary-control steady state of the initial load and set-points.
        pset = np.array([g.pset0_pu for g in p.gfms])
        df = (self.s @ pset - (p.load_kw - self.s_gfl @ self.p_gfl)) / float(self.s @ (1.0 / self.mp))
        self.pf = pset - df / self.mp
        self.theta = self.pf / self.b  # θ_bus = 0 at the start
        self.p_elec = self.pf.copy()
        self.f = p.f0_hz + self.mp * (pset - self.pf)

    def _load_kw(self, t: int) -> float:
        load = self.params.load_kw
        for at, kw in self.steps:
            if t >= at:
                load = kw
        return float(load)

    def _publish(self, pset: np.ndarray) -> None:
        for i, pub in enumerate(self.out_gfm):
            pf = float(self.pf[i])
            pub.publish(GfmMeasurement(f_hz=float(self.f[i]), p_pu=pf, q_pu=0.0, s_pu=abs(pf), v_pu=1.0,
                                       pset_pu=float(pset[i])))
        f_bus = float(self.s @ self.f / self.s.sum())  # GFLs' PLLs track the common (rating-weighted) f
        for i, gfl_pub in enumerate(self.out_gfl):
            gfl_pub.publish(
                GflMeasurement(f_hz=f_bus, p_pu=float(self.p_gfl[i]), q_pu=0.0, v_pu=1.0, tripped=False))

    def initialize(self, fed: Federate) -> None:
        self._publish(np.array([i.get().p_pu for i in self.psets]))

    def step(self, fed: Federate, grant: Grant) -> None:
        p: PlantParams = self.params
        pset = np.array([i.get().p_pu for i in self.psets])
        if not np.all(np.isfinite(pset)):
            raise SimulationError(f"{self.name}: non-finite set-point received: {pset.tolist()}")
        if fed.time > 0:  # advance the state from the previous step to this one
            dt = fed.grid.period / SECOND
            self.theta += dt * 2.0 * math.pi * (self.f - p.f0_hz)
            lag = 1.0 - math.exp(-dt / p.tp_s)
            self.pf += (self.p_elec - self.pf) * lag
            for i, inp in enumerate(self.gfl_psets):
                if inp is not None:  # a dispatchable GFL follows its set-point with the same lag
                    target = min(1.0, max(0.0, inp.get().p_pu))
                    self.p_gfl[i] += (target - self.p_gfl[i]) * lag
        p_net = self._load_kw(fed.time) - float(self.s_gfl @ self.p_gfl)
        sb = self.s * self.b
        theta_bus = (sb @ self.theta - p_net) / sb.sum()
        self.p_elec = self.b * (self.theta - theta_bus)
        self.f = p.f0_hz + self.mp * (pset - self.pf)
        self._publish(pset)
