"""``dac``: one safety-promoting DAC agent per grid-forming inverter (paper Algorithm 1), as a federate.

The agent is decentralised on purpose: it subscribes to its own inverter's local measurements (f, P, Q) and to
the set-point P* addressed to that inverter (from the secondary controller, or the attacker in between), and
nothing else. Each step it publishes the set-point the inverter applies (``pset``) and a ``status`` record
saying whether the barrier acted, so the log shows when and how the DAC overrode P*. The algebra is
``dac.setpoint`` (pure); this module only does the I/O.

With ``enabled: false`` it forwards P* unchanged (the paper's "without DAC" case), keeping the same keys so
the two cases differ in one parameter only. ``policy: ideal`` replaces the DAC by the reference policy
`dac.ideal_setpoint` (the inverter's whole range from the first step out of band), which bounds what any
set-point controller could do.
"""

from __future__ import annotations

from typing import Any, ClassVar

from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, model_validator

from dac import Bounds, CapacityQ, DacController, DacParams, Policy
from federates.apps.base import App
from federates.engine.federate import Federate, Grant, Input, Publication
from federates.engine.messages import GfmMeasurement, Setpoint

__all__ = ["DacAgent", "DacAgentParams", "DacStatus"]


class DacStatus(BaseModel):
    """What one DAC agent decided at one step."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    acted: bool = Field(description="the set-point sent differs from P* (barrier or capacity clip)")
    barrier: str = Field(description="bound that replaced P*: none, lower or upper")
    p_star_pu: float = Field(description="incoming set-point P*, pu of rating")
    p_set_pu: float = Field(description="set-point forwarded to the inverter, pu of rating")


class DacAgentParams(BaseModel):
    model_config = ConfigDict(extra="forbid")

    gfm: str = Field(min_length=1, description="name of the grid-forming inverter this agent guards")
    grid: str = Field("grid", description="federate that publishes the measurements (for the default key)")
    meas_key: str | None = Field(None, description="its measurements; default '<grid>/gfm/<gfm>'")
    pstar_key: str | None = Field(
        None, description="where P* comes from, e.g. 'secondary/pset/gfm1'; none: P* is p_star0 throughout"
    )
    p_star0: float = Field(0.5, ge=-10.0, le=10.0, allow_inf_nan=False, description="P* until one arrives, pu of "
                           "rating")
    enabled: bool = Field(True, description="false: forward P* unchanged (the no-DAC case)")
    f0: float = Field(60.0, gt=45.0, lt=75.0, description="nominal frequency, Hz (inside the grid's valid 45-75 Hz)")
    f_min: float = Field(59.9, gt=45.0, lt=75.0, description="lower safe-frequency limit, Hz (inside 45-75 Hz)")
    f_max: float = Field(60.1, gt=45.0, lt=75.0, description="upper safe-frequency limit, Hz (inside 45-75 Hz)")
    alpha: float = Field(50.0, le=1e6, description="barrier gain, Hz^(1-q)")
    q: int = Field(3, description="barrier exponent (odd)")
    m_p: float = Field(0.6, le=100.0, description="the inverter's P-f droop gain, Hz/pu (GridLAB-D mp / 2π)")
    p_min: float = Field(0.0, ge=-10.0, le=10.0, description="lowest set-point, pu of rating")
    s_rated: float = Field(1.0, le=10.0, description="apparent-power capacity, pu of rating")
    bounds: Bounds = Field(
        "both", description="outside the band: 'both' bounds (eq. 12 as printed) or only the 'violated' side's "
        "(they differ at the inverter's power limit; dac.DacParams, docs/results.md)"
    )
    capacity_q: CapacityQ = Field(
        "measured", description="Q_inv of eq. 13's capacity limit sqrt(S² − Q_inv²): 'measured' (as printed) or "
        "'none' (P limited by S alone)"
    )
    policy: Policy = Field("dac", description="'dac' (eqs. 9-13) or 'ideal' (the reference policy: P_set = S "
                           "below the band, p_min above it, P* inside)")

    _dac: DacParams = PrivateAttr()

    @model_validator(mode="after")
    def _dac_params(self) -> DacAgentParams:
        # DacParams owns the physics validation; its ValueError becomes a field error with the YAML path.
        self._dac = DacParams(f0=self.f0, f_min=self.f_min, f_max=self.f_max, alpha=self.alpha, q=self.q,
                              m_p=self.m_p, p_min=self.p_min, s_rated=self.s_rated,
                              bounds=self.bounds, capacity_q=self.capacity_q)
        return self

    @property
    def dac(self) -> DacParams:
        return self._dac

    @property
    def measurement_key(self) -> str:
        return self.meas_key or f"{self.grid}/gfm/{self.gfm}"


class DacAgent(App):
    """Reads its own inverter's (f, P, Q) and P*, publishes ``pset`` and ``status`` every step."""

    Params = DacAgentParams
    example_params: ClassVar[dict[str, Any]] = {"gfm": "gfm1"}

    @classmethod
    def check(cls, name: str, params: Any, scenario: Any) -> list[str]:
        p: DacAgentParams = params
        problems = []
        for field, key in (("meas_key", p.measurement_key), ("pstar_key", p.pstar_key)):
            if key is None:
                continue
            src = key.partition("/")[0]
            if src not in scenario.active():
                problems.append(f"params.{field}: {key!r} names federate {src!r}, which is not in the run; "
                                f"use one of {sorted(scenario.active())}")
        return problems

    def setup(self, fed: Federate) -> None:
        p: DacAgentParams = self.params
        self.ctl = DacController(p.dac, policy=p.policy)
        self.meas: Input[GfmMeasurement] = fed.subscribe(p.measurement_key, GfmMeasurement)
        self.pstar: Input[Setpoint] | None = (
            fed.subscribe(p.pstar_key, Setpoint, default=Setpoint(p_pu=p.p_star0)) if p.pstar_key else None
        )
        self.out_pset: Publication[Setpoint] = fed.publish(
            "pset", Setpoint, description=f"set-point applied by {p.gfm}, pu of its rating")
        self.out_status: Publication[DacStatus] = fed.publish(
            "status", DacStatus, description=f"DAC decision for {p.gfm}")

    def initialize(self, fed: Federate) -> None:
        self.out_pset.publish(Setpoint(p_pu=self.params.p_star0))

    def step(self, fed: Federate, grant: Grant) -> None:
        # publish_row: the same values as publish(Setpoint(...)) / publish(DacStatus(...)) without building
        # pydantic models (~8 µs a step, on the agent that answers the grid every 1 ms)
        p: DacAgentParams = self.params
        p_star = self.pstar.get().p_pu if self.pstar is not None else p.p_star0
        m = self.meas.value
        if not p.enabled or m is None:  # disabled, or no measurement yet: nothing to guard with
            self.out_pset.publish_row(p_star)
            self.out_status.publish_row(False, "none", p_star, p_star)  # DacStatus fields in order
            return
        r = self.ctl.step(m.f_hz, m.p_pu, m.q_pu, p_star)
        self.out_pset.publish_row(r.p_set)
        self.out_status.publish_row(r.acted, r.barrier, p_star, r.p_set)
