"""``replay.source``: one recorded federate, republished from a log (see `federates.launch.replay`).

It declares the recorded federate's publications with the schemas stored in the log and, at each recorded
step, republishes exactly the recorded values (raw JSON) and targeted messages. It then requests,
uninterruptibly, the next time at which it has something to publish, so its promise is exact: a subscriber
is never held back longer than by the original federate and sees every value at the same grant.

Its endpoints are the recorded ones that sent or received a message; an endpoint that did neither in the
recording is unknown to the log, so a live federate targeting it is rejected when the run is planned.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, ClassVar

from pydantic import BaseModel, ConfigDict, Field

from federates.apps.base import App
from federates.engine.federate import Endpoint, Federate, Grant, Publication
from federates.engine.timing import INIT, SECOND
from federates.errors import ScenarioError

__all__ = ["ReplaySource"]


class ReplayParams(BaseModel):
    model_config = ConfigDict(extra="forbid")

    log: str = Field(description="path of the recorded run's .mcap log")
    federate: str = Field(description="name of the recorded federate to republish")
    speed: float | None = Field(
        None, gt=0, description="pace by the wall clock at this multiple of real time; unset: as fast as possible"
    )


class _Any(BaseModel):
    """Whatever the log holds: values are republished as raw JSON and checked by their subscribers."""

    model_config = ConfigDict(extra="allow")


class ReplaySource(App):
    """Republishes one recorded federate's values and messages at their recorded times (cosim replay)."""

    Params = ReplayParams
    io_note: ClassVar[str] = ("outputs: the publications of params.federate recorded in params.log (cosim inspect "
                              "LOG lists them); inputs: none")

    @classmethod
    def check(cls, name: str, params: Any, scenario: Any) -> list[str]:
        if not Path(params.log).is_file():
            return [f"params.log: {params.log} does not exist; pass the .mcap log of a run"]
        return []

    def setup(self, fed: Federate) -> None:
        from federates.recording.frames import frames_by_time, load_log, read_frames

        p: ReplayParams = self.params
        log = load_log(Path(p.log))
        if p.federate not in log.federates:
            raise ScenarioError(f"{p.log}: no federate {p.federate!r} recorded (have {', '.join(log.federates)})")
        pubs = log.publications(p.federate)
        topics = [f"{p.federate}/{n}" for n in pubs] + [f"{p.federate}/@time", f"{p.federate}/@msg"]
        self.frames = frames_by_time(list(read_frames(log.path, p.federate, topics)))
        self.times = sorted(t for t in self.frames if t != INIT)
        self.pubs: dict[str, Publication[Any]] = {
            n: fed.publish(n, _Any, schema=schema) for n, schema in pubs.items()
        }
        targets: dict[str, set[str]] = {}
        for fr in self.frames.values():
            for ep, dst, _ in fr.messages:
                targets.setdefault(ep, set()).add(dst)
        for ep in self._received_endpoints(log):
            targets.setdefault(ep, set())
        self.endpoints: dict[str, Endpoint[Any]] = {
            ep: fed.endpoint(ep, _Any, targets=sorted(dsts)) for ep, dsts in sorted(targets.items())
        }
        self.t0: float | None = None

    def _received_endpoints(self, log: Any) -> set[str]:
        """Endpoints of the recorded federate that other federates sent messages to."""
        import json

        from federates.recording.mcaplog import iter_raw_messages

        mine = self.params.federate + "/"
        topics = [t for t in log.schemas if t.endswith("/@msg") and not t.startswith(mine)]
        return {
            dst.partition("/")[2]
            for m in iter_raw_messages(log.path, topics, time_order=False)
            if (dst := json.loads(m.data)["destination"]).startswith(mine)
        }

    def _publish(self, t: int) -> None:
        fr = self.frames.get(t)
        if fr is None:
            return
        for name, raw in fr.values:
            self.pubs[name].publish_raw(raw)
        for ep, dst, raw in fr.messages:
            self.endpoints[ep].send_raw(dst, raw)

    def initialize(self, fed: Federate) -> None:
        self._publish(INIT)

    def step(self, fed: Federate, grant: Grant) -> None:
        speed = self.params.speed
        if speed is not None:
            now = time.monotonic()
            if self.t0 is None:
                self.t0 = now - grant.time / SECOND / speed
            wait = self.t0 + grant.time / SECOND / speed - now
            if wait > 0:
                time.sleep(wait)  # pacing by the wall clock is what --speed asks for
        self._publish(grant.time)

    def next_request(self, fed: Federate) -> tuple[int, bool]:
        import bisect

        i = bisect.bisect_right(self.times, fed.time)
        if i < len(self.times):
            return self.times[i], False
        if self.params.speed is not None:  # keep pacing to the end, so wall time matches the recorded span
            return fed.time + fed.grid.period, False
        return fed.stop_time + 1, False
