"""The wire protocol's JSON messages as models: their JSON Schemas are the protocol's specification.

docs/protocol.md prints `schemas()` (``python -m federates.engine.wire --write docs/protocol.md`` regenerates
that section; tests/unit/test_protocol_doc.py checks the doc equals the code). The coordinator validates every
registration with `Reg` (a federate written in another language gets a precise error), and the test checks
that the frames and control messages the engine writes (hand-built JSON text, for speed) fit these schemas.

Every message is a JSON object whose ``k`` names its kind. Times are integer nanoseconds; ``-1`` stamps values
published while initialising and ``2**62`` is "never" (`federates.engine.timing`).
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from federates.engine.protocol import PROTOCOL_VERSION

__all__ = ["MESSAGES", "Reg", "doc_section", "schemas", "write_doc"]

Ns = int
_NAME = r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$"
_PUB = r"^[A-Za-z0-9_.\-]+(/[A-Za-z0-9_.\-]+)*$"


class _Wire(BaseModel):
    model_config = ConfigDict(extra="forbid")


class _Open(BaseModel):
    model_config = ConfigDict(extra="allow")


# ---------------------------------------------------------------- federate -> coordinator (f/<name>/_coord)
class Reg(_Wire):
    """Join the run: what this federate publishes, subscribes to and its time grid. Sent once the
    federate's publisher to ``f/<name>/_coord`` has a matching subscriber (the coordinator)."""

    k: Literal["reg"]
    proto: int = Field(description=f"wire protocol version; this coordinator speaks {PROTOCOL_VERSION} and "
                       "refuses any other (the run aborts naming the federate and both versions)")
    name: str = Field(pattern=_NAME, description="federate name, the sender chunk of its keys")
    role: Literal["federate", "recorder"] = Field("federate", description="'recorder' only for cosim's recorder")
    period: Ns = Field(gt=0, description="time step of its grid offset + k*period, ns")
    offset: Ns = Field(0, ge=0, description="phase of its grid, ns")
    same_time: bool = Field(False, description="sees values stamped at its grant time from publishers without "
                            "the flag (HELICS wait_for_current_time_update)")
    pubs: dict[str, dict[str, Any]] = Field(description="publication name -> JSON Schema of its values (recorded "
                                            "in the log); names match " + _PUB)
    subs: list[str] = Field(description="'<publisher>/<publication>' keys it subscribes to")
    endpoints: dict[str, list[str]] = Field(default_factory=dict,
                                            description="endpoint name -> the '<federate>/<endpoint>' targets it may "
                                            "send to")


class Ready(_Wire):
    """Every subscriber named in the plan is reachable (each publisher to it has a match): ready to start."""

    k: Literal["ready"]
    name: str


class Progress(_Wire):
    """Optional, at most a few per second: the federate's current grant, for progress bars."""

    k: Literal["progress"]
    name: str
    t: Ns


class Done(_Open):
    """The federate finished (after its final frames). The coordinator answers ``ack``. CPU figures are
    optional (`federates.engine.coordinator` reports them in summary.json); other fields are ignored."""

    k: Literal["done"]
    name: str
    t: Ns = Field(description="its last grant")
    status: str = Field("ok")
    cpu_s: float | None = Field(None, description="process CPU seconds while executing")
    main_cpu_s: float | None = Field(None, description="main thread CPU seconds while executing")


class Error(_Wire):
    """The federate failed: the coordinator aborts the run naming it and this reason."""

    k: Literal["error"]
    name: str
    reason: str
    t: Ns


# ---------------------------------------------------------------- coordinator -> federate (f/_coord/<name>)
class PlanEntry(_Wire):
    """One federate as the plan describes it."""

    period: Ns
    offset: Ns
    same_time: bool
    role: str
    pubs: dict[str, dict[str, Any]]
    publishers: list[str] = Field(description="the federates whose frames this one receives (its input streams)")
    subscribers: dict[str, list[str] | None] = Field(
        description="destination -> the publications it wants from this federate (sorted), [] when it only takes "
        "targeted messages; null for the recorder, which gets every publication in binary batches"
    )


class Plan(_Wire):
    """Sent to every federate once all joined: the whole federation and the stop time."""

    k: Literal["plan"]
    run_id: str
    stop_time: Ns = Field(description="the last grant of the run; a request past it ends the federate")
    federates: dict[str, PlanEntry]


class Go(_Wire):
    """Every federate is ready: initialise (publish initial values, stamped -1) and request time 0."""

    k: Literal["go"]


class Ack(_Wire):
    """The coordinator has the federate's ``done``: it may close (its liveliness token may now vanish)."""

    k: Literal["ack"]


class End(_Wire):
    """Every federate is done: the run is over (the recorder waits for it before closing the log)."""

    k: Literal["end"]


class Abort(_Wire):
    """The run is aborted: every federate stops at once and exits non-zero."""

    k: Literal["abort"]
    federate: str = Field(description="the culprit ('_coord' for the coordinator itself)")
    reason: str


class Reject(_Wire):
    """The registration is refused (not a federate of this run, a malformed ``reg``, another protocol
    version); ``reason`` says how to fix it."""

    k: Literal["reject"]
    reason: str


# ---------------------------------------------------------------- federate -> federate (f/<src>/<dst>)
class Frame(_Wire):
    """A federate's end-of-step message to one subscriber: the values of this step it subscribed to, targeted
    messages for it, and the promise ``next``. One is sent to every subscriber every step (without ``v`` and
    ``m`` when there is nothing for it), numbered per (sender, receiver) from 0 without gaps."""

    k: Literal["f"]
    src: str = Field(description="the sender; must equal the sender chunk of the key")
    seq: int = Field(ge=0, description="number of this frame in the stream src -> dst, from 0, no gaps")
    t: Ns = Field(ge=-1, description="the time of the step the values were published at (-1: initialising)")
    next: Ns = Field(description="the promise: no later frame of src carries values stamped below this (>= t)")
    v: dict[str, Any] = Field(default_factory=dict, description="publication name -> JSON value (the "
                              "publication's schema), only those the receiver subscribed to")
    m: list[list[Any]] = Field(default_factory=list, description="targeted messages: [endpoint, "
                               "'<dst>/<endpoint>', JSON value]")
    fin: bool = Field(False, description="the sender's last frame (next is then 2**62)")


# ---------------------------------------------------------------- recorder -> federate (f/<recorder>/<name>)
class Rack(_Wire):
    """The recorder has the federate's batches up to ``seq`` (sent for its last batch): it may close."""

    k: Literal["rack"]
    seq: int = Field(ge=0)


#: every JSON message of the protocol, by direction, in the order docs/protocol.md lists them
MESSAGES: dict[str, type[BaseModel]] = {
    "reg": Reg, "ready": Ready, "progress": Progress, "done": Done, "error": Error,
    "plan": Plan, "go": Go, "ack": Ack, "end": End, "abort": Abort, "reject": Reject,
    "f": Frame, "rack": Rack,
}  # fmt: skip


def schemas() -> dict[str, dict[str, Any]]:
    """The JSON Schema of every message kind (`MESSAGES`)."""
    return {kind: model.model_json_schema() for kind, model in MESSAGES.items()}


_BEGIN = "<!-- schemas: generated by `python -m federates.engine.wire --write docs/protocol.md`; do not edit -->"
_END = "<!-- end of schemas -->"


def doc_section() -> str:
    """The schemas as the markdown section of docs/protocol.md (between its markers)."""
    parts = [_BEGIN, ""]
    for kind, schema in schemas().items():
        parts += [f"#### `{kind}`", "", "```json", json.dumps(schema, indent=1, sort_keys=True), "```", ""]
    parts.append(_END)
    return "\n".join(parts)


def doc_schemas(text: str) -> dict[str, dict[str, Any]]:
    """The schemas printed in a protocol document (its generated section), by kind."""
    start, end = text.find(_BEGIN), text.find(_END)
    if start < 0 or end < start:
        raise ValueError("the document has no generated schema section")
    found = re.findall(r"#### `([a-z]+)`\n\n```json\n(.*?)\n```", text[start:end], flags=re.S)
    return {kind: json.loads(body) for kind, body in found}


def write_doc(path: Path) -> None:
    """Replace the generated section of ``path`` with `doc_section`."""
    text = path.read_text(encoding="utf-8")
    start, end = text.find(_BEGIN), text.find(_END)
    if start < 0 or end < start:
        raise SystemExit(f"{path}: no section between {_BEGIN!r} and {_END!r}")
    path.write_text(text[:start] + doc_section() + text[end + len(_END) :], encoding="utf-8")


if __name__ == "__main__":  # pragma: no cover - a maintainer's command
    if len(sys.argv) == 3 and sys.argv[1] == "--write":
        write_doc(Path(sys.argv[2]))
    else:
        print(doc_section())
