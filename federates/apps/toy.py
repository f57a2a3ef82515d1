"""Small federates that exercise the whole loop without the grid solver.

- ``toy.area``: one area of a two-area power system (aggregate swing equation, droop, tie line to its
  neighbour, optional integral AGC, a load step). Two of them form the classic textbook two-area model.
- ``toy.counter``: publishes its step count and logs exactly what it saw at each grant, for delivery tests.
"""

from __future__ import annotations

import json
import math
import os
import signal
import time
from typing import Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field

from federates.apps.base import App
from federates.engine.federate import Federate, Grant, Input, Publication
from federates.engine.messages import Scalar
from federates.engine.timing import SECOND, parse_duration

__all__ = ["Area", "Counter"]


class AreaParams(BaseModel):
    """Bounds: what a power system area can be (H of real machines is 2-10 s, droop 2-10 %, a load step is a
    fraction of the area's rating); beyond them the model's numbers overflow instead of describing an area."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    neighbour: str = Field(description="federate name of the other area")
    h_s: float = Field(5.0, gt=0, le=100, description="inertia constant H, s")
    d_pu: float = Field(1.0, ge=0, le=100, description="load damping D, pu power per pu frequency")
    r_pu: float = Field(0.05, gt=0, le=1, description="governor droop R, pu frequency per pu power")
    t_tie_pu: float = Field(2.0, gt=0, le=100, description="synchronising coefficient of the tie line, pu/rad")
    t_gov_s: float = Field(0.5, gt=0, le=100, description="governor-turbine time constant, s")
    ki_agc: float = Field(0.0, ge=0, le=10, description="integral AGC gain on the area control error, 1/s")
    bias_pu: float = Field(20.0, gt=0, le=1000, description="frequency bias B of the area control error, pu/pu")
    load_step_pu: float = Field(0.0, ge=-1, le=1, description="load step, pu of area rating")
    load_step_at: str = Field("1s", description="time of the load step")
    f0_hz: float = Field(60.0, gt=0, le=1000, description="nominal frequency, Hz")


class Area(App):
    """One area: 2H dΔf/dt = ΔPm − ΔPload − D Δf − Ptie, Ptie = T (δ_self − δ_other), Δf in pu."""

    Params = AreaParams
    example_params: ClassVar[dict[str, Any]] = {"neighbour": "area2"}

    def setup(self, fed: Federate) -> None:
        p: AreaParams = self.params
        self.out_f: Publication[Scalar] = fed.publish("f_hz", Scalar, description="area frequency, Hz")
        self.out_delta: Publication[Scalar] = fed.publish("delta_rad", Scalar, description="area angle, rad")
        self.out_tie: Publication[Scalar] = fed.publish("p_tie_pu", Scalar, description="tie export, pu")
        self.other: Input[Scalar] = fed.subscribe(f"{p.neighbour}/delta_rad", Scalar, default=Scalar(value=0.0))
        self.df = 0.0
        self.delta = 0.0
        self.pm = 0.0
        self.agc = 0.0
        self.t_step = parse_duration(p.load_step_at)

    def initialize(self, fed: Federate) -> None:
        self.out_delta.publish(Scalar(value=0.0))

    def step(self, fed: Federate, grant: Grant) -> None:
        p: AreaParams = self.params
        dt = fed.grid.period / SECOND
        load = p.load_step_pu if fed.time >= self.t_step else 0.0
        p_tie = p.t_tie_pu * (self.delta - self.other.get().value)
        if fed.time > 0:
            ace = p_tie + p.bias_pu * self.df
            self.agc -= p.ki_agc * ace * dt
            self.pm += dt / p.t_gov_s * (self.agc - self.df / p.r_pu - self.pm)
            self.df += dt / (2 * p.h_s) * (self.pm - load - p.d_pu * self.df - p_tie)
            self.delta += dt * 2 * math.pi * p.f0_hz * self.df
        self.out_f.publish(Scalar(value=p.f0_hz * (1 + self.df)))
        self.out_delta.publish(Scalar(value=self.delta))
        self.out_tie.publish(Scalar(value=p_tie))


class CounterParams(BaseModel):
    model_config = ConfigDict(extra="forbid")

    listen: list[str] = Field(default_factory=list, description="keys '<federate>/count' to subscribe to")
    log: bool = Field(True, description="write <out>/<name>.seen.json with every update seen per grant")
    interruptible: bool = Field(False, description="make next-event requests instead of stepping")
    request_every: str | None = Field(None, description="with interruptible: the request horizon")
    crash_at: str | None = Field(None, description="for failure tests: misbehave at this simulated time")
    crash_how: Literal["kill", "stop", "raise"] = Field("kill", description="SIGKILL, SIGSTOP or raise")


class Counter(App):
    """Publishes ``count`` = number of steps taken; records (grant time, key, value time, value) it saw."""

    Params = CounterParams

    def setup(self, fed: Federate) -> None:
        p: CounterParams = self.params
        self.pub: Publication[Scalar] = fed.publish("count", Scalar)
        self.inputs = [fed.subscribe(k, Scalar) for k in p.listen]
        self.n = 0
        self.seen: list[list[Any]] = []

    def initialize(self, fed: Federate) -> None:
        self.pub.publish(Scalar(value=-1))

    def step(self, fed: Federate, grant: Grant) -> None:
        p: CounterParams = self.params
        if p.crash_at is not None and fed.time >= parse_duration(p.crash_at):
            (self.out_dir / f"{self.name}.crash").write_text(str(time.time_ns()))
            if p.crash_how == "raise":
                raise RuntimeError(f"{self.name} raised on purpose at t={fed.time} ns")
            os.kill(os.getpid(), signal.SIGKILL if p.crash_how == "kill" else signal.SIGSTOP)
        for u in grant.updates:
            assert isinstance(u.value, Scalar)
            self.seen.append([grant.time, u.key, u.t, u.value.value])
        self.pub.publish(Scalar(value=self.n))
        self.n += 1

    def next_request(self, fed: Federate) -> tuple[int, bool]:
        p: CounterParams = self.params
        if p.interruptible:
            horizon = parse_duration(p.request_every) if p.request_every else fed.stop_time + 1
            return fed.time + horizon, True
        return fed.time + fed.grid.period, False

    def finish(self, fed: Federate, ok: bool) -> None:
        if self.params.log:
            path = self.out_dir / f"{self.name}.seen.json"
            # published: init value + one per step (the recorder's exactly-once check counts against it)
            record = {"ok": ok, "final_time": fed.time, "published": self.n + 1, "seen": self.seen}
            path.write_text(json.dumps(record))
