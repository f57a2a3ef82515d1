"""The recorder federate: every publication, targeted message and time grant of the run into one MCAP file.

It joins like any federate, and the coordinator makes every other federate send it all of its frames
(batched, so recording costs few bus messages). It writes them in a deterministic order — by simulated time,
then federate name — releasing a frame only once every federate has promised not to send anything earlier,
so the same scenario and seed give the same file content (``publish_time`` is wall clock and differs).

Topics: ``<federate>/<publication>`` (the bus keys), ``<federate>/@time`` (its granted time and promise,
one per step), ``<federate>/@msg`` (targeted messages it sent), ``<federate>/@security`` (forged or replayed
messages it dropped). Metadata: the scenario, run id, seed,
versions, wall-clock start/stop and the exit status.
"""

from __future__ import annotations

import json
import platform
import time
from importlib import metadata as md
from typing import Any, ClassVar

from pydantic import BaseModel, Field

from ..errors import FederateFailed
from ..federate import Federate
from .base import App

__all__ = ["Recorder", "TimeRecord"]


class TimeRecord(BaseModel):
    """One step of one federate: the time it was at and the promise it made when it finished."""

    t_ns: int = Field(description="time of the step, ns (-1: initialisation)")
    next_ns: int = Field(description="promise: none of its later values is stamped before this, ns")


class MessageRecord(BaseModel):
    """A targeted message between endpoints."""

    source: str = Field(description="sending endpoint <federate>/<endpoint>")
    destination: str = Field(description="receiving endpoint")
    value: dict[str, Any] = Field(description="the message")


class SecurityEvent(BaseModel):
    """A message a federate dropped because it did not come from a legitimate stream (forged, replayed)."""

    t_ns: int = Field(description="the federate's time when it dropped the message, ns")
    key: str = Field(description="zenoh key the message arrived on")
    sender: str = Field(description="sender chunk of the key")
    issue: str = Field(description="what was wrong")


def _versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for pkg in ("cosim", "eclipse-zenoh", "mcap", "numpy", "scipy", "pydantic"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


class Recorder(App):
    """Records every message of the run to <out>/run.mcap (added automatically when `record: true`)."""

    role: ClassVar[str] = "recorder"
    custom_loop: ClassVar[bool] = True

    def run(self, fed: Federate) -> None:
        from ..mcaplog import McapLog, schema_for

        fed.enter_initializing_mode()
        path = self.out_dir / "run.mcap"
        log = McapLog(path, overwrite=True)
        status = "ok"
        count = 0
        try:
            chans: dict[str, int] = {}
            for name, info in sorted(fed.plan["federates"].items()):
                if name == fed.name:
                    continue
                for pub, schema in sorted(info["pubs"].items()):
                    chans[f"{name}/{pub}"] = log.register_channel(f"{name}/{pub}", schema.get("title", "Value"), schema)
                chans[f"{name}/@time"] = log.register_channel(f"{name}/@time", "TimeRecord", schema_for(TimeRecord))
                chans[f"{name}/@msg"] = log.register_channel(f"{name}/@msg", "MessageRecord", schema_for(MessageRecord))
                chans[f"{name}/@security"] = log.register_channel(
                    f"{name}/@security", "SecurityEvent", schema_for(SecurityEvent)
                )
            log.add_metadata(
                "run",
                {
                    "run_id": fed.run_id,
                    "scenario": self.scenario.name,
                    "seed": str(self.scenario.seed),
                    "stop_time_ns": str(self.scenario.stop_time),
                    "start_wall_ns": str(time.time_ns()),
                },
            )
            log.add_metadata("versions", _versions())
            resolved = json.dumps(self.scenario.model_dump(mode="json"), sort_keys=True)
            log.add_metadata("scenario", {"resolved_json": resolved})
            log.add_attachment("scenario.json", resolved.encode(), "application/json")
            for src, fr in fed.records():
                t = fr["t"]
                log_t = max(t, 0)
                wall = int(fr.get("w", 0))
                for pub, value in fr.get("v", {}).items():
                    log.write(chans[f"{src}/{pub}"], log_t, wall, json.dumps(value).encode())
                    count += 1
                for ep, dst, value in fr.get("m", []):
                    log.write(
                        chans[f"{src}/@msg"],
                        log_t,
                        wall,
                        json.dumps({"source": f"{src}/{ep}", "destination": dst, "value": value}).encode(),
                    )
                    count += 1
                log.write(chans[f"{src}/@time"], log_t, wall, f'{{"t_ns":{t},"next_ns":{fr["next"]}}}'.encode())
                for event in fr.get("s", []):
                    log.write(chans[f"{src}/@security"], log_t, wall, json.dumps(event).encode())
        except FederateFailed as exc:
            status = f"aborted: {exc}"
            raise
        except BaseException as exc:
            status = f"recorder failed: {exc!r}"
            raise
        finally:
            log.add_metadata("end", {"status": status, "stop_wall_ns": str(time.time_ns()), "messages": str(count)})
            log.close()
