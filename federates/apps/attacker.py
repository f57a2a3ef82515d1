"""``attacker``: a man-in-the-middle between the secondary controller and the inverters' set-point inputs.

It subscribes to the source's ``pset/<agent>`` for every agent it relays and republishes each as its own
``pset/<agent>``: unchanged for non-targets and outside the window, forged per ``dac.attack`` inside it
(mask, bias, scale, freeze, replay, delay, drop). Every attacked message is logged on ``record/<agent>`` as an
``AttackRecord`` (original and forged value). One record publication per target, not one shared ``record``:
a publication carries one value per step, so two targets attacked at the same instant would overwrite each
other on a single key.

It is event-driven: it makes interruptible (next-event) requests, so it wakes when a set-point arrives or when
a delayed message falls due (``Attack.next_due_ns``), instead of stepping every period.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, model_validator

from dac.attack import Attack, AttackMode, AttackSpec, Emission, Tamper
from federates.apps.base import App
from federates.engine.federate import Federate, Grant, Input, Publication
from federates.engine.messages import AttackRecord, Setpoint
from federates.engine.timing import parse_duration
from federates.errors import SimulationError

if TYPE_CHECKING:
    from federates.scenario import Scenario

__all__ = ["Attacker", "AttackerParams"]


_MODE_PARAM: dict[str, str | None] = {"mask": None, "freeze": None, "drop": None, "bias": "bias_pu",
                                      "scale": "scale", "replay": "replay_offset", "delay": "delay"}


def _ns(v: str | None) -> int | None:
    return None if v is None else parse_duration(v)


class AttackerParams(BaseModel):
    model_config = ConfigDict(extra="forbid")

    agents: list[str] = Field(min_length=1, description="agents whose set-points are relayed")
    targets: list[str] = Field(min_length=1, description="the attacked agents (a subset of agents)")
    source: str = Field("secondary", description="federate whose 'pset/<agent>' is relayed")
    in_keys: dict[str, str] = Field(default_factory=dict,
                                    description="input key per agent; default '<source>/pset/<agent>'")
    start: str = Field(description="attack window start (inclusive), e.g. '2s'")
    end: str = Field(description="attack window end (exclusive), e.g. '8s'")
    mode: AttackMode = Field(description="mask | bias | scale | freeze | replay | delay | drop")
    bias_pu: float | None = Field(None, ge=-10.0, le=10.0, description="bias: added to the set-point, pu "
                                  "(within the ±10 pu a set-point may take)")
    scale: float | None = Field(None, ge=-10.0, le=10.0, description="scale: factor on the set-point")
    replay_offset: str | None = Field(None, description="replay: forward the value in force this long ago")
    delay: str | None = Field(None, description="delay: hold each message this long")

    _spec: AttackSpec = PrivateAttr()

    @model_validator(mode="after")
    def _build(self) -> AttackerParams:
        problems = []
        if len(set(self.agents)) != len(self.agents):
            problems.append(f"duplicate agents in {self.agents}")
        stray = sorted(set(self.targets) - set(self.agents))
        if stray:
            problems.append(f"targets {stray} are not relayed agents; add them to agents")
        stray = sorted(set(self.in_keys) - set(self.agents))
        if stray:
            problems.append(f"in_keys {stray} are not agents")
        try:
            start, end = parse_duration(self.start), parse_duration(self.end)
            if end <= start:
                problems.append(f"need start < end, got start={self.start!r}, end={self.end!r}")
            for optional in (self.replay_offset, self.delay):
                _ns(optional)
        except ValueError as exc:
            problems.append(str(exc))
        # the mode's parameter, named as in the scenario (AttackSpec would name its own ns fields)
        needed = _MODE_PARAM[self.mode]
        if needed is not None and getattr(self, needed) is None:
            problems.append(f"mode {self.mode!r} needs {needed}")
        unused = set(_MODE_PARAM.values()) - {None, needed}
        stray = sorted(str(n) for n in unused if getattr(self, str(n)) is not None)
        if stray:
            problems.append(f"mode {self.mode!r} does not use {stray}; remove them")
        if problems:
            raise ValueError("; ".join(problems))
        self._spec = AttackSpec(
            targets=[self.in_key(a) for a in self.targets], t_start_ns=parse_duration(self.start),
            t_end_ns=parse_duration(self.end), mode=self.mode, bias_pu=self.bias_pu, scale=self.scale,
            replay_offset_ns=_ns(self.replay_offset), delay_ns=_ns(self.delay),
        )
        return self

    def in_key(self, agent: str) -> str:
        return self.in_keys.get(agent, f"{self.source}/pset/{agent}")

    @property
    def spec(self) -> AttackSpec:
        return self._spec


class Attacker(App):
    """Relays set-points, forging the targets' inside the window; logs every attacked message."""

    Params = AttackerParams
    example_params: ClassVar[dict[str, Any]] = {"agents": ["gfm1", "gfm2"], "targets": ["gfm2"], "start": "5s",
                                                "end": "10s", "mode": "mask"}

    @classmethod
    def check(cls, name: str, params: Any, scenario: Scenario) -> list[str]:
        p: AttackerParams = params
        problems = []
        for a in p.agents:
            src = p.in_key(a).partition("/")[0]
            if src not in scenario.active():
                problems.append(f"params: input {p.in_key(a)!r} names federate {src!r}, not in the run; "
                                "set params.source or params.in_keys")
        if p.spec.t_start_ns >= scenario.stop_time:
            problems.append("params.start: the window starts at or after stop_time; the attack never runs")
        return problems

    def setup(self, fed: Federate) -> None:
        p: AttackerParams = self.params
        self.attack = Attack(p.spec)
        self.agent_of = {p.in_key(a): a for a in p.agents}
        self.inputs: list[Input[Setpoint]] = [fed.subscribe(p.in_key(a), Setpoint) for a in p.agents]
        self.outs: dict[str, Publication[Setpoint]] = {
            a: fed.publish(f"pset/{a}", Setpoint, description=f"set-point relayed (or forged) for {a}, pu")
            for a in p.agents
        }
        self.records: dict[str, Publication[AttackRecord]] = {
            a: fed.publish(f"record/{a}", AttackRecord, description=f"attacked set-point messages for {a}")
            for a in p.targets
        }

    def step(self, fed: Federate, grant: Grant) -> None:
        emissions: list[Emission] = []
        tampers: list[Tamper] = []
        for u in grant.updates:  # in (t, key) order
            assert isinstance(u.value, Setpoint)
            res = self.attack.process(u.t, u.key, u.value.p_pu)
            emissions += res.emissions
            if res.tamper is not None:
                tampers.append(res.tamper)
        emissions += self.attack.release(grant.time)
        latest: dict[str, float] = {}
        for e in sorted(emissions, key=lambda e: e.t_ns):  # a set-point is a level: the newest one counts
            latest[e.key] = e.value_pu
        for key, v in latest.items():
            self.outs[self.agent_of[key]].publish(Setpoint(p_pu=v))
        seen: set[str] = set()
        for t in tampers:
            agent = self.agent_of[t.key]
            if agent in seen:
                raise SimulationError(
                    f"{self.name}: two attacked messages for {agent} in one step at t={grant.time} ns; one "
                    "would be missing from the log; give the attacker a period no longer than its source's")
            seen.add(agent)
            self.records[agent].publish(AttackRecord(target=t.key, mode=t.mode, original_pu=t.original_pu,
                                                     forged_pu=t.forged_pu))

    def next_request(self, fed: Federate) -> tuple[int, bool]:
        due = self.attack.next_due_ns()
        return (due if due is not None and due > fed.time else fed.stop_time + fed.grid.period), True
