"""``secondary``: the leader-follower consensus secondary controller (``dac.consensus``) as a federate.

Runs at its own period Ts (the federate's ``period``, default 100 ms, which is also the controller's Ts). Each
step it reads the latest measurement of every agent (f and P in pu), runs one consensus update and publishes
``pset/<agent>`` for every agent, plus ``live_links`` (the number of live links, so a loss shows in
the log). Equations, gains and their validation: ``docs/secondary-control.md``.

A scheduled communication-link loss (``link_loss``) removes a link at a given time, as a real outage would;
whether the graph stays connected is checked before the run (``cosim validate``) unless ``allow_partition``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Any, ClassVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from dac.consensus import (
    AgentMeasurement,
    AgentSpec,
    ConsensusController,
    ConsensusParams,
    TopologyError,
)
from federates.apps.base import App
from federates.engine.federate import Federate, Grant, Input, Publication
from federates.engine.messages import GflMeasurement, GfmMeasurement, Scalar, Setpoint
from federates.engine.timing import SECOND, format_time, parse_duration

if TYPE_CHECKING:
    from federates.scenario import Scenario

__all__ = ["Secondary", "SecondaryParams"]


class LinkLoss(BaseModel):
    model_config = ConfigDict(extra="forbid")

    at: str = Field(description="when the link fails, e.g. '5s'")
    a: str = Field(description="one end (agent name)")
    b: str = Field(description="the other end (agent name)")

    @field_validator("at")
    @classmethod
    def _at(cls, v: str) -> str:
        parse_duration(v)
        return v

    @property
    def at_ns(self) -> int:
        return parse_duration(self.at)


class SecondaryParams(BaseModel):
    model_config = ConfigDict(extra="forbid")

    agents: list[AgentSpec] = Field(min_length=1, description="participating inverters (name, rating, kind, "
                                    "limits, initial P*)")
    edges: list[tuple[str, str]] = Field(description="undirected communication links")
    leaders: dict[str, Annotated[float, Field(gt=0, le=1e4, allow_inf_nan=False)]] = Field(
        min_length=1, description="pinned agents with their gain g_i in (0, 1e4]")
    c_f: float = Field(4.0, le=1e4, description="frequency gain, pu/(Hz·s)")
    c_p: float = Field(2.0, le=1e4, description="power-sharing gain, 1/s")
    f_ref: float = Field(60.0, gt=45.0, lt=75.0, description="frequency to restore, Hz (inside the grid's valid "
                         "45-75 Hz)")
    grid: str = Field("grid", description="federate publishing the measurements (for the default keys)")
    meas_keys: dict[str, str] = Field(
        default_factory=dict, description="measurement key per agent; default '<grid>/<kind>/<agent>'"
    )
    link_loss: list[LinkLoss] = Field(default_factory=list, description="scheduled communication-link losses")
    allow_partition: bool = Field(False, description="accept a loss that cuts agents off (they hold P*)")

    def key_for(self, agent: AgentSpec) -> str:
        return self.meas_keys.get(agent.name, f"{self.grid}/{agent.kind}/{agent.name}")

    def consensus(self, period_ns: int) -> ConsensusParams:
        """The pure controller's parameters, with Ts = this federate's period (raises ValueError)."""
        return ConsensusParams(agents=self.agents, edges=self.edges, leaders=self.leaders, c_f=self.c_f,
                               c_p=self.c_p, ts_s=period_ns / SECOND, f_ref=self.f_ref)


class Secondary(App):
    """Consensus update every period from all agents' measurements; publishes ``pset/<agent>``."""

    Params = SecondaryParams
    example_params: ClassVar[dict[str, Any]] = {
        "agents": [{"name": "gfm1", "rating_kva": 500, "kind": "gfm"},
                   {"name": "gfm2", "rating_kva": 400, "kind": "gfm"}],
        "edges": [["gfm1", "gfm2"]], "leaders": {"gfm1": 1.0}}

    @classmethod
    def check(cls, name: str, params: Any, scenario: Scenario) -> list[str]:
        p: SecondaryParams = params
        spec = scenario.federates[name]
        try:
            ctl = ConsensusController(p.consensus(spec.period))
        except ValidationError as exc:  # the pure library's checks, one problem each
            ts = f"(Ts is the federate's period, {format_time(spec.period)})"
            return [f"params: {e['msg'].removeprefix('Value error, ')} {ts}" for e in exc.errors()]
        problems = []
        names = {a.name for a in p.agents}
        stray = sorted(set(p.meas_keys) - names)
        if stray:
            problems.append(f"params.meas_keys: {stray} are not agents; use names from {sorted(names)}")
        for a in p.agents:
            src = p.key_for(a).partition("/")[0]
            if src not in scenario.active():
                problems.append(f"params: measurement key {p.key_for(a)!r} of {a.name} names federate "
                                f"{src!r}, not in the run; set params.grid or params.meas_keys.{a.name}")
        for i, loss in enumerate(sorted(p.link_loss, key=lambda x: x.at_ns)):
            try:
                ctl.drop_link(loss.a, loss.b, allow_partition=p.allow_partition)
            except (TopologyError, ValueError) as exc:
                problems.append(f"params.link_loss[{i}]: {exc}")
        return problems

    def setup(self, fed: Federate) -> None:
        p: SecondaryParams = self.params
        self.ctl = ConsensusController(p.consensus(fed.grid.period))
        self.losses = sorted(p.link_loss, key=lambda x: x.at_ns)
        self.inputs: dict[str, Input[Any]] = {}
        for a in p.agents:
            model: type[GfmMeasurement] | type[GflMeasurement] = GfmMeasurement if a.kind == "gfm" \
                else GflMeasurement
            self.inputs[a.name] = fed.subscribe(p.key_for(a), model)
        self.outs: dict[str, Publication[Setpoint]] = {
            a.name: fed.publish(f"pset/{a.name}", Setpoint, description=f"secondary P* for {a.name}, pu")
            for a in p.agents
        }
        self.out_links: Publication[Scalar] = fed.publish(
            "live_links", Scalar, description="number of live communication links (shows link losses)")

    def _publish(self, p_star: dict[str, float]) -> None:
        for n, pub in self.outs.items():
            pub.publish(Setpoint(p_pu=p_star[n]))
        self.out_links.publish(Scalar(value=len(self.ctl.links)))

    def initialize(self, fed: Federate) -> None:
        self._publish(self.ctl.p_star)

    def step(self, fed: Federate, grant: Grant) -> None:
        p: SecondaryParams = self.params
        while self.losses and self.losses[0].at_ns <= fed.time:
            loss = self.losses.pop(0)
            self.ctl.drop_link(loss.a, loss.b, allow_partition=p.allow_partition)
        if any(i.value is None for i in self.inputs.values()):  # nothing measured yet: hold the dispatch
            self._publish(self.ctl.p_star)
            return
        values = {n: i.value for n, i in self.inputs.items()}
        meas = {n: AgentMeasurement(f_hz=v.f_hz, p_pu=v.p_pu) for n, v in values.items() if v is not None}
        self._publish(self.ctl.step(meas))
