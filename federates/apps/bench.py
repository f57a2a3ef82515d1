"""Benchmark federates: one hub publishing a value per agent each step, agents replying with one value."""

from __future__ import annotations

import time
from typing import Any, ClassVar

from pydantic import BaseModel, ConfigDict, Field

from federates.apps.base import App
from federates.engine.federate import Federate, Grant
from federates.engine.messages import Scalar

__all__ = ["Agent", "Hub"]


class HubParams(BaseModel):
    model_config = ConfigDict(extra="forbid")
    agents: list[str] = Field(description="agent federate names")


class Hub(App):
    """Publishes ``to/<agent>`` each step and reads every agent's ``reply``."""

    Params = HubParams
    example_params: ClassVar[dict[str, Any]] = {"agents": ["agent1", "agent2"]}

    def setup(self, fed: Federate) -> None:
        self.outs = [fed.publish(f"to/{a}", Scalar) for a in self.params.agents]
        self.ins = [fed.subscribe(f"{a}/reply", Scalar) for a in self.params.agents]
        self.checksum = 0.0

    def step(self, fed: Federate, grant: Grant) -> None:
        for u in grant.updates:
            assert isinstance(u.value, Scalar)
            self.checksum += u.value.value
        # publish_row: the fast API for a flat model (as HELICS's publishDouble on the other side of the benchmark)
        value = fed.time * 1e-9
        for o in self.outs:
            o.publish_row(value)


class AgentParams(BaseModel):
    model_config = ConfigDict(extra="forbid")
    hub: str = "hub"
    work_us: int = Field(
        default=0, ge=0, le=1_000_000, description="CPU time each step spends computing (µs of the thread's CPU "
        "time), standing in for a model: how framework costs compare with a step that does real work"
    )


class Agent(App):
    """Replies to the hub's value with value + 1."""

    Params = AgentParams

    def setup(self, fed: Federate) -> None:
        self.inp = fed.subscribe(f"{self.params.hub}/to/{fed.name}", Scalar, default=Scalar(value=0.0))
        self.out = fed.publish("reply", Scalar)

    def step(self, fed: Federate, grant: Grant) -> None:
        if self.params.work_us:
            until = time.thread_time_ns() + self.params.work_us * 1000
            while time.thread_time_ns() < until:
                pass
        self.out.publish_row(self.inp.get().value + 1.0)
