"""The ``Federate``: HELICS-style lifecycle and conservative time advance over a ``Transport``.

Lifecycle: construct (connects) → declare publications / subscriptions / endpoints →
``enter_initializing_mode()`` (registers with the coordinator, receives the run plan, opens one stream per
subscriber) → publish initial values → ``enter_executing_mode()`` (granted time 0) → ``request_time(t)`` … →
``finalize()``. Use it as a context manager: leaving the block finalises, or on an exception tells the
coordinator what went wrong and closes the session.

Why no coordinator round trip per step: each federate's end-of-step frame to a subscriber carries a promise
(no future value from me is stamped earlier than ``next``). A federate may take grant ``g`` as soon as every
publisher it listens to has promised ``>= g`` (``> g`` for the same-time option), which it learns from frames
it receives anyway. The coordinator is needed for joining, the plan, liveliness and termination only.

The ``Federate`` does the declarations, the lifecycle and the I/O; its collaborators hold the rest:
`federates.engine.grants.TimeKeeper` decides the grants from its inputs' promises and frames (no transport),
`federates.engine.screening.Screen` checks every wire message, `federates.engine.recorder_link.RecorderLink`
batches its steps for the recorder, and the recorder (role ``recorder``) reads every federate's batches with
`federates.engine.record_stream.RecordStream` (`record_stream`).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Generic, TypeVar

import orjson
from pydantic import BaseModel, ValidationError

from federates.engine.finite import non_finite
from federates.engine.grants import InputStream, TimeKeeper
from federates.engine.protocol import (
    COORD,
    MAX_WIRE_BYTES,
    PROTOCOL_VERSION,
    alive_key,
    encode,
    frame_key,
    inbox_expr,
    valid_name,
    valid_pub_name,
)
from federates.engine.record_stream import RecordStream
from federates.engine.recorder_link import RecorderLink
from federates.engine.sched import time_slice_ns
from federates.engine.screening import LOCAL, Screen
from federates.engine.timing import INIT, MS, NEVER, TimeGrid, format_time
from federates.engine.transport import Sender, Transport
from federates.errors import FederateFailed, ScenarioError, SimulationError, TransportError, WaitTimeout
from federates.recording.batch import BatchFrame, Segment, burst_frames, channel_ids, sender_channels

__all__ = ["Endpoint", "Federate", "Grant", "Input", "Message", "Publication", "Update"]

M = TypeVar("M", bound=BaseModel)
_log = logging.getLogger("cosim.security")
PROGRESS_SECONDS = 0.25


@dataclass(frozen=True, slots=True)
class Update:
    """One value that became visible at a grant: ``key`` is ``<publisher>/<publication>``."""

    key: str
    t: int
    value: BaseModel


@dataclass(frozen=True, slots=True)
class Message:
    """A targeted message delivered to one of this federate's endpoints."""

    source: str
    destination: str
    t: int
    value: BaseModel


@dataclass(frozen=True, slots=True)
class Grant:
    """The result of a time request: the granted time, and what became visible with it."""

    time: int
    updates: tuple[Update, ...] = ()
    messages: tuple[Message, ...] = ()
    done: bool = False


def _update(key: str, t: int, value: BaseModel) -> Update:
    return Update(key, t, value)


def _grant(t: int, updates: tuple[Update, ...], messages: tuple[Message, ...]) -> Grant:
    return Grant(t, updates, messages, False)


class Publication(Generic[M]):
    """A typed output; ``publish`` stamps the value with the federate's current time."""

    def __init__(
        self, fed: Federate, name: str, model: type[M], description: str, schema: dict[str, Any] | None = None
    ) -> None:
        self.fed, self.name, self.model, self.description = fed, name, model, description
        self.schema = schema
        self.key = f"{fed.name}/{name}"
        self._row: _RowEncoder | None = None
        if _RowEncoder.fits(model):
            self._row = _RowEncoder(model)
            # the per-publication function generated for the model replaces the method (same arguments)
            self.publish_row = self._row.stager(fed, name, self._publish_row_checked)  # type: ignore[method-assign]

    def publish(self, value: M) -> None:
        """Stage ``value`` for this step; a non-finite number in it (JSON has none) raises ``SimulationError``
        here, in the publisher, naming the field."""
        if not isinstance(value, self.model):
            raise TypeError(f"{self.key} publishes {self.model.__name__}, got {type(value).__name__}")
        text = value.model_dump_json()
        if "null" in text and (bad := non_finite(value)):  # (pydantic writes NaN and inf as null)
            raise SimulationError(f"{self.key}: cannot publish a non-finite number ({', '.join(bad)}) at "
                                  f"t={format_time(self.fed.time)}; check {self.fed.name}'s inputs and parameters")
        self.fed._stage_value(self.name, text)

    def publish_raw(self, json_text: str) -> None:
        """Publish one JSON value as given, unchecked (replay republishes recorded values byte for byte)."""
        self.fed._stage_value(self.name, json_text)

    def publish_row(self, *values: float | bool | str) -> None:
        """Publish a flat model of float/bool/str fields from its field values in declaration order.

        The same value as ``publish(Model(...))`` without building the model: pydantic's construct-validate-dump
        costs ~4 µs a message and the grid federate publishes ~10 per 1 ms step. Each value must be a finite
        float (an int is taken as a float), a bool for a bool field, a str for a str field; anything else falls
        back to the validated path, which raises the usual error. For such a model this method is replaced, per
        publication, by a function generated for it (`_RowEncoder.stager`), which stages the text itself.
        """
        if self._row is None:
            self._row = _RowEncoder(self.model)  # raises TypeError: not a flat float/bool/str model
        self._publish_row_checked(values)

    def _publish_row_checked(self, values: tuple[Any, ...]) -> None:
        """The general path of `publish_row`: ints, large floats, too few values, a closed federate."""
        row = self._row
        assert row is not None
        values = tuple(v for v in values if v is not _MISSING)
        text = row.encode(values)
        if text is None:
            self.publish(self.model(**dict(zip(row.names, values, strict=False))))
            return
        self.fed._stage_value(self.name, text)


_MISSING: Any = object()  # default of the generated publish_row's parameters: a value not given
_OPEN_STATES = frozenset(("initializing", "executing"))


class _RowEncoder:
    """JSON text of a flat float/bool/str model straight from its field values (see `Publication.publish_row`).

    The common case (every value of its field's exact type, the floats finite) is one call of a function
    generated for the model: exact-type checks, a finiteness check on the sum of the floats, and orjson on the
    dict it builds (a dict(zip(...)) costs twice as much, and Python's float repr is slower than orjson's).
    """

    _KINDS: ClassVar[dict[type, str]] = {float: "f", bool: "b", str: "s"}

    @classmethod
    def fits(cls, model: type[BaseModel]) -> bool:
        """A model of float/bool/str fields only (what a row can publish)."""
        return all(f.annotation in cls._KINDS for f in model.model_fields.values())

    def __init__(self, model: type[BaseModel]) -> None:
        kinds = self._KINDS
        self.names = tuple(model.model_fields)
        odd = [n for n, f in model.model_fields.items() if f.annotation not in kinds]
        if odd:
            raise TypeError(f"publish_row needs a model of float/bool/str fields only; {model.__name__} has {odd}")
        self.model_name = model.__name__
        self.types: tuple[type, ...] = tuple(f.annotation for f in model.model_fields.values())  # type: ignore[misc]
        self.kinds = "".join(kinds[t] for t in self.types)
        self.n = len(self.names)
        args = ", ".join(f"a{i}" for i in range(self.n))
        self._items = ", ".join(f"{n!r}: a{i}" for i, n in enumerate(self.names))
        self._typed = " or ".join(f"a{i}.__class__ is not {t.__name__}" for i, t in enumerate(self.types)) or "False"
        self._floats = " + ".join(f"a{i}" for i, k in enumerate(self.kinds) if k == "f") or "0.0"
        # one generated function: exact types, then the sum of the floats, not finite if any is inf/NaN (or,
        # rarely, if the sum overflows: then the slower path), then the dict for orjson
        code = (f"def enc({args}):\n    if {self._typed}:\n        return None\n    s = {self._floats}\n"
                f"    if s - s != 0.0:\n        return None\n    return dumps({{{self._items}}}).decode()\n")
        scope: dict[str, Any] = {"dumps": orjson.dumps}
        exec(compile(code, f"<row encoder for {model.__name__}>", "exec"), scope)  # names are identifiers
        self._enc = scope["enc"]

    def stager(self, fed: Any, name: str, checked: Callable[[tuple[Any, ...]], None]) -> Callable[..., None]:
        """``publish_row`` of one publication as one generated function: checks, encodes and stages the value
        in ``fed`` itself (~40 % cheaper than the method's call chain; the grid publishes nine rows a step).
        Anything but the common case (see the class) goes to ``checked`` with the values as a tuple."""
        params = ", ".join(f"a{i}=_M" for i in range(self.n))
        tup = "(" + "".join(f"a{i}, " for i in range(self.n)) + ")"
        code = (f"def publish_row({params}):\n"
                f"    if {self._typed} or fed.state not in _OPEN:\n        return checked({tup})\n"
                f"    s = {self._floats}\n"
                f"    if s - s != 0.0:\n        return checked({tup})\n"
                f"    fed._staged[{name!r}] = dumps({{{self._items}}}).decode()\n")
        scope: dict[str, Any] = {"dumps": orjson.dumps, "fed": fed, "checked": checked, "_M": _MISSING,
                                 "_OPEN": _OPEN_STATES}
        exec(compile(code, f"<publish_row of {name} ({self.model_name})>", "exec"), scope)
        fn: Callable[..., None] = scope["publish_row"]
        return fn

    def encode(self, values: tuple[float | bool | str, ...]) -> str | None:
        if len(values) == self.n:
            text: str | None = self._enc(*values)
            if text is not None:
                return text
        return self._encode_mixed(values)

    def _encode_mixed(self, values: tuple[float | bool | str, ...]) -> str | None:
        """Ints for float fields (taken as floats, as pydantic does) and large finite floats; None otherwise."""
        if len(values) != len(self.names):
            return None
        fixed: list[float | bool | str] = []
        for kind, v in zip(self.kinds, values, strict=True):
            tv = type(v)
            if kind == "f":
                if tv is int:
                    fixed.append(float(v))  # 1 -> 1.0, as pydantic
                    continue
                if tv is not float or v - v != 0.0:  # type: ignore[operator]  # inf or NaN: let pydantic decide
                    return None
            elif tv is not (bool if kind == "b" else str):
                return None
            fixed.append(v)
        return orjson.dumps(dict(zip(self.names, fixed, strict=True))).decode()


class Input(Generic[M]):
    """A typed subscription to ``<publisher>/<publication>``; holds the latest visible value."""

    def __init__(self, key: str, model: type[M], default: M | None) -> None:
        self.key, self.model = key, model
        self.value: M | None = default
        self.updated = False
        self.last_time: int | None = None
        # = model.model_validate (its defaults), without the classmethod's Python frame: once per value received
        # (a model still waiting for model_rebuild keeps model_validate, which rebuilds it)
        complete = getattr(model, "__pydantic_complete__", False)
        self.validate: Callable[[Any], M] = (
            model.__pydantic_validator__.validate_python if complete else model.model_validate
        )

    def get(self) -> M:
        if self.value is None:
            raise SimulationError(f"no value has arrived yet on {self.key} and it has no default")
        return self.value


class Endpoint(Generic[M]):
    """A named mailbox; ``send`` targets ``<federate>/<endpoint>`` among the declared targets."""

    def __init__(self, fed: Federate, name: str, model: type[M], targets: Sequence[str]) -> None:
        self.fed, self.name, self.model = fed, name, model
        self.key = f"{fed.name}/{name}"
        self.targets = tuple(targets)
        self.inbox: list[Message] = []

    def send(self, destination: str, value: M) -> None:
        if not isinstance(value, self.model):
            raise TypeError(f"{self.key} sends {self.model.__name__}, got {type(value).__name__}")
        self.send_raw(destination, value.model_dump_json())

    def send_raw(self, destination: str, json_text: str) -> None:
        """Send one JSON message as given, unchecked (for replay)."""
        if destination not in self.targets:
            raise ValueError(f"{self.key} may only send to its declared targets {list(self.targets)}")
        self.fed._stage_message(self.name, destination, json_text)


@dataclass(slots=True)
class _Out:
    """This federate's stream of frames to one subscriber."""

    dst: str
    sender: Sender
    wanted: tuple[str, ...]  # the publications it subscribed to, sorted
    seq: int = 0


class Federate:
    """A participant in a cosim run. See the module docstring for the lifecycle."""

    def __init__(
        self,
        name: str,
        *,
        run_id: str,
        transport: Transport,
        period: int = MS,
        offset: int = 0,
        same_time: bool = False,
        timeout: float = 30.0,
        role: str = "federate",
        join_timeout: float | None = None,
    ) -> None:
        if not valid_name(name):
            raise ScenarioError(
                f"federate name {name!r} is not allowed: use letters, digits, '_', '.', '-' (max 64), "
                "starting with a letter or digit"
            )
        if not valid_name(run_id):
            raise ScenarioError(f"run id {run_id!r} is not allowed: use letters, digits, '_', '.', '-'")
        if timeout <= 0:
            raise ScenarioError(f"timeout must be > 0 s, got {timeout}")
        self.name, self.run_id, self.role = name, run_id, role
        self.grid = TimeGrid(period, offset)
        self.same_time = same_time
        self.timeout = timeout
        # start-up (coordinator, plan, subscribers, go) waits for the slowest federate of the run to start:
        # the launcher's bound grows with the federation (federates.launch.topology.join_timeout_s)
        self.join_timeout = max(timeout, join_timeout or 0.0)
        self.time = INIT
        self.stop_time = NEVER
        self.state = "created"
        self.plan: dict[str, Any] = {}
        self._t = transport
        self._publications: dict[str, Publication[Any]] = {}
        self._inputs: dict[str, Input[Any]] = {}
        self._endpoints: dict[str, Endpoint[Any]] = {}
        self._keeper = TimeKeeper(self.grid, same_time=same_time)
        self._add_frame = self._keeper.add
        self._take = self._keeper.take
        self._wire = Screen(name, run_id, batches=role == "recorder", clock=lambda: self.time)
        self._screen = self._wire.screen
        self._updated_inputs: list[Input[Any]] = []
        self._outs: list[_Out] = []
        self._rec: RecorderLink | None = None  # where this federate's frames are recorded (from the plan)
        self._record_stream: RecordStream | None = None  # the recorder's: every federate's batches
        self._created = time.monotonic()
        self._last_progress = self._created
        self._staged: dict[str, str] = {}
        self._staged_msgs: list[tuple[str, str, str]] = []
        self._ctl = transport.sender(frame_key(run_id, name, COORD))
        self._inbox = transport.inbox(inbox_expr(run_id, name))
        self._inbox_nonblocking = getattr(self._inbox, "nonblocking", False)
        self._pending_ctl: deque[dict[str, Any]] = deque()
        self._early_batches: list[tuple[str, dict[str, Any]]] = []
        transport.declare_token(alive_key(run_id, name))
        transport.watch_tokens(alive_key(run_id, COORD), self._on_coordinator_token)
        self._coordinator_seen = False
        self._closed = False
        self._cpu0 = (time.process_time(), time.thread_time())  # reset when executing starts

    @property
    def dropped(self) -> int:
        """Messages dropped by wire screening (`federates.engine.screening`), security events included."""
        return self._wire.dropped

    @property
    def security_events(self) -> list[dict[str, Any]]:
        """Forged or replayed messages this federate dropped: ``t_ns``, ``key``, ``sender``, ``issue`` each."""
        return self._wire.events

    @property
    def record_stream(self) -> RecordStream:
        """The recorder's stream of every federate's batches (role ``recorder``, once initialising)."""
        if self._record_stream is None:
            raise SimulationError(f"{self.name}: the record stream is the recorder's, after enter_initializing_mode")
        return self._record_stream

    # ----------------------------------------------------------------- declarations
    def publish(
        self, name: str, model: type[M], *, description: str = "", schema: dict[str, Any] | None = None
    ) -> Publication[M]:
        """Declare a typed publication ``<self>/<name>``.

        ``schema`` replaces the JSON Schema generated from ``model`` in the registration (and so in the log):
        replay declares recorded publications with the schemas stored in the log and `Publication.publish_raw`.
        """
        self._require_state("created", "declare publications")
        if not valid_pub_name(name) or name in self._publications:
            raise ScenarioError(f"{self.name}: publication name {name!r} is invalid or declared twice")
        pub = Publication(self, name, model, description, schema)
        self._publications[name] = pub
        return pub

    def subscribe(self, key: str, model: type[M], *, default: M | None = None) -> Input[M]:
        """Subscribe to ``<publisher>/<publication>``; values arrive with the grants."""
        self._require_state("created", "declare subscriptions")
        src, _, pub = key.partition("/")
        if not valid_name(src) or not valid_pub_name(pub) or src == self.name:
            raise ScenarioError(f"{self.name}: subscription {key!r} must be '<other federate>/<publication>'")
        inp = Input(key, model, default)
        self._inputs[key] = inp
        return inp

    def endpoint(self, name: str, model: type[M], *, targets: Sequence[str] = ()) -> Endpoint[M]:
        """Declare an endpoint ``<self>/<name>`` that may send to the given ``<federate>/<endpoint>`` targets."""
        self._require_state("created", "declare endpoints")
        if not valid_pub_name(name) or name in self._endpoints:
            raise ScenarioError(f"{self.name}: endpoint name {name!r} is invalid or declared twice")
        ep = Endpoint(self, name, model, targets)
        self._endpoints[name] = ep
        return ep

    @property
    def inputs(self) -> dict[str, Input[Any]]:
        return dict(self._inputs)

    # ----------------------------------------------------------------- lifecycle
    def enter_initializing_mode(self) -> None:
        """Register, wait for the plan of the whole run, and open the outgoing streams."""
        self._require_state("created", "enter initializing mode")
        deadline = time.monotonic() + self.join_timeout
        while not self._ctl.matched():
            if time.monotonic() > deadline:
                raise WaitTimeout(
                    f"{self.name}: no coordinator for run '{self.run_id}' within {self.join_timeout:.0f} s; start "
                    "`cosim coordinator` (or use `cosim run`) and check --connect"
                )
            time.sleep(0.005)  # polling the bus for a peer to appear, not synchronising a test
        reg = {
            "k": "reg",
            "proto": PROTOCOL_VERSION,
            "name": self.name,
            "role": self.role,
            "period": self.grid.period,
            "offset": self.grid.offset,
            "same_time": self.same_time,
            "pubs": {
                n: p.schema if p.schema is not None else _schema(p.model, p.description)
                for n, p in self._publications.items()
            },
            "subs": sorted(self._inputs),
            "endpoints": {n: sorted(e.targets) for n, e in self._endpoints.items()},
        }
        self._ctl.put(encode(reg))
        plan = self._wait_ctl("plan", "the run plan from the coordinator (are all federates started?)",
                              self.join_timeout)
        self.plan = plan
        self.stop_time = int(plan["stop_time"])
        feds = plan["federates"]
        me = feds[self.name]
        for src in me["publishers"]:
            self._keeper.listen(src, publisher_same_time=feds[src]["same_time"])
            self._wire.expect(src)
        if self.role == "recorder":
            self._wire.channels = sender_channels(channel_ids(feds, self.name))
            acks = {src: self._t.sender(frame_key(self.run_id, self.name, src)) for src in me["publishers"]}
            self._record_stream = RecordStream(
                self.name, list(me["publishers"]), screen=self._wire, acks=acks, receive=self._next_screened,
                handle_ctl=self._handle_ctl,
            )  # fmt: skip
        for dst, wanted in sorted(me["subscribers"].items()):
            sender = self._t.sender(frame_key(self.run_id, self.name, dst))
            if wanted is None:  # the recorder: every publication, batched
                self._rec = RecorderLink(self.name, dst, sender, channel_ids(feds, dst)[self.name], self._created)
                self._wire.recorder, self._wire.on_event = dst, self._rec.security_event
            else:
                self._outs.append(_Out(dst, sender, tuple(sorted(wanted))))
        unmatched: list[_Out | RecorderLink] = [*self._outs, *([self._rec] if self._rec else [])]
        while unmatched:
            unmatched = [o for o in unmatched if not o.sender.matched()]
            if unmatched and time.monotonic() > deadline:
                names = ", ".join(o.dst for o in unmatched)
                raise WaitTimeout(f"{self.name}: subscribers {names} not reachable on the bus")
            if unmatched:
                time.sleep(0.002)
        self._ctl.put(encode({"k": "ready", "name": self.name}))
        self._wait_ctl("go", "the start signal from the coordinator", self.join_timeout)
        self.state = "initializing"

    def enter_executing_mode(self) -> Grant:
        """Send the initial values and take the first grant, at time 0."""
        self._require_state("initializing", "enter executing mode")
        self.state = "executing"
        self._cpu0 = (time.process_time(), time.thread_time())
        return self.request_time(0)

    def request_time(self, t: int, *, interruptible: bool = False) -> Grant:
        """Finish the current step and block until granted.

        ``t`` is rounded up to this federate's time grid. Uninterruptible (default): granted exactly that time.
        ``interruptible=True`` is a next-event request: granted earlier if a value becomes visible earlier.
        Times past the run's stop time return ``Grant(done=True)``.
        """
        if self.state != "executing":
            raise SimulationError(f"{self.name}: request_time in state {self.state}")
        if not isinstance(t, int) or isinstance(t, bool):
            raise TypeError(f"time must be integer nanoseconds, got {type(t).__name__}")
        if t <= self.time:
            raise ValueError(f"{self.name}: requested time {t} is not after the current time {self.time}")
        target = self.grid.ceil(t) if self.time >= 0 or t > 0 else 0
        if target > self.stop_time:
            target = NEVER
        keeper = self._keeper
        # the promise of this step: the target itself, or what a next-event request can still be woken at
        promise = target if not interruptible else keeper.lower_bound(target)
        self._send_step(promise, final=target >= NEVER and not interruptible)
        polled = False
        while True:
            g, blockers = keeper.next_grant(target, self.stop_time, interruptible)
            if blockers is None:
                break
            if not blockers:
                if polled:
                    break
                # Take what already arrived (_receive below does when it waits): an abort must reach a
                # federate that never waits for anyone, and the arrivals may make an earlier grant visible.
                self._poll()
                polled = True
                continue
            if interruptible:
                lb = keeper.lower_bound(target)
                if lb > promise:
                    promise = lb
                    self._send_null(promise)
            self._receive(blockers, g)
            polled = True
        if g > self.stop_time:
            self.time = self.stop_time
            self.state = "done"
            if interruptible:
                self._send_step(NEVER, final=True)
            return Grant(time=self.stop_time, done=True)
        self.time = g
        now = time.monotonic()
        if now - self._last_progress >= PROGRESS_SECONDS:
            self._last_progress = now
            self._ctl.put(f'{{"k":"progress","name":"{self.name}","t":{g}}}'.encode())
        return self._take_visible(g)

    def request_next_step(self) -> Grant:
        """Request the next time on this federate's grid."""
        return self.request_time(self.grid.ceil(self.time + 1) if self.time >= 0 else 0)

    def finalize(self, status: str = "ok") -> None:
        """Tell subscribers and the coordinator that this federate is done, then close the session."""
        if self._closed:
            return
        try:
            if self.state in ("executing", "initializing"):
                self._send_step(NEVER, final=True)
            elif self.state == "done" and self._rec is not None:
                self._rec.flush(force=True)
            if self.state != "created":
                # CPU used while executing, so a run's summary shows which federate bounds its speed
                # (process = all threads, zenoh's included; main = the thread that runs the federate's code)
                p0, m0 = self._cpu0
                self._ctl.put(encode({"k": "done", "name": self.name, "status": status, "t": self.time,
                                      "cpu_s": round(time.process_time() - p0, 3),
                                      "main_cpu_s": round(time.thread_time() - m0, 3),
                                      "nice": _niceness(), "sched": _sched_class(), "cpus": _cpus(),
                                      "slice_us": time_slice_ns() / 1000}))
                self._await_ack(recorder=True)
            self.state = "finalized"
        finally:
            self.close()

    def _await_ack(self, *, recorder: bool) -> None:
        # Closing drops our liveliness token; the coordinator must have our "done" before it sees that. And
        # closing the session drops whatever zenoh has not yet written to its links: a last batch still queued
        # for a recorder that reads slowly (niced, on a busy machine) was lost that way, so with a recorder we
        # also wait for its acknowledgement of our last batch (bounded: a dead recorder is the coordinator's
        # to report, and a slow one reports the missing frames itself).
        coord = False
        link = self._rec if recorder else None
        deadline = time.monotonic() + min(self.timeout, 5.0)
        rec_deadline = time.monotonic() + self.timeout
        while not (coord and (link is None or link.acked >= link.want)):
            now = time.monotonic()
            left = (rec_deadline if coord else deadline) - now
            if left <= 0:
                if coord:
                    _log.warning("%s: the recorder did not confirm our last batch within %.0f s; closing anyway",
                                 self.name, self.timeout)
                return
            got = self._inbox.recv(left)
            if got is None:
                continue
            screened = self._screen(*got)
            if screened is None:
                continue
            kind = screened[0]["k"]
            if kind == "rack" and link is not None:
                link.note_ack(screened[0])
            elif kind in ("ack", "end"):
                coord = True
            elif kind in ("abort", "lost"):
                return

    def _await_recorder(self, limit: float) -> None:
        """After an abort: give the recorder up to ``limit`` s to confirm our last batch before closing."""
        link = self._rec
        if link is None:
            return
        deadline = time.monotonic() + limit
        while link.acked < link.want and (left := deadline - time.monotonic()) > 0:
            got = self._inbox.recv(left)
            if got is None:
                continue
            screened = self._screen(*got)
            if screened is not None and screened[0]["k"] == "rack":
                link.note_ack(screened[0])

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._t.close()

    def __enter__(self) -> Federate:
        return self

    def __exit__(self, exc_type: object, exc: BaseException | None, tb: object) -> None:
        if exc is None:
            self.finalize()
            return
        try:
            if not isinstance(exc, FederateFailed) and self.state not in ("created", "finalized"):
                reason = "".join(traceback.format_exception_only(exc)).strip()
                if isinstance(exc, KeyboardInterrupt):
                    reason = "interrupted (SIGINT/SIGTERM)"
                self._ctl.put(encode({"k": "error", "name": self.name, "reason": reason, "t": self.time}))
            if self._rec is not None:
                self._rec.flush(force=True, end=True)
            self._await_recorder(1.0)  # (the recorder drains for up to 1 s after an abort)
        except Exception:  # the bus may already be gone; closing matters more
            pass
        finally:
            self.close()

    # ----------------------------------------------------------------- recorder role
    def records(self) -> Iterator[tuple[str, BatchFrame]]:
        """For the recorder and tools: yield ``(src, frame)`` in deterministic (t, src) order until all finish
        (the recorder's own loop takes `record_bursts` and writes windows of time,
        `federates.recording.batch.assemble`).

        A frame (`federates.recording.batch.BatchFrame`) gives its messages as ``(channel id, JSON bytes)`` with
        ``frame.records()``; channel ids are those of `federates.recording.batch.recorder_topics`.
        On an abort it keeps draining for up to 1 s, until every surviving federate has sent its last batch,
        then yields everything it holds (still in order) and raises the abort, so the log keeps all of it.
        After `interrupt` it does the same and raises ``KeyboardInterrupt``.
        """
        for segments in self.record_bursts():
            yield from burst_frames(segments)

    def record_bursts(self) -> Iterator[list[Segment]]:
        """`records` in runs (`RecordStream.bursts` of `record_stream`): every frame that became safe to write
        at once, as segments ``(src, batch, i, j)`` of the batches."""
        if self.role != "recorder":
            raise SimulationError("records() is for the recorder federate")
        if self._record_stream is None:  # (no plan yet: no federate to record)
            return iter(())
        return self._record_stream.bursts()

    def interrupt(self) -> None:
        """For the recorder, safe in a signal handler: make `records` drain the last batches, then stop.

        A ``KeyboardInterrupt`` raised into the recorder's loop could hit it between two writes and lose the
        frames it still holds; a message to its own inbox is handled at a clean point instead.
        """
        with contextlib.suppress(Exception):
            self._inbox.wake(frame_key(self.run_id, LOCAL, self.name), encode({"k": "interrupt"}))

    def _next_screened(self, what: Callable[[], str], deadline: float | None) -> tuple[str, dict[str, Any]] | None:
        """The recorder's next message that passes screening, batches that came before the start first
        (`record_stream.Receive`)."""
        if self._early_batches:
            return self._early_batches.pop(0)
        while True:
            if deadline is None:
                key, payload = self._recv_or_timeout(what)
            else:
                left = deadline - time.monotonic()
                got = self._inbox.recv(left) if left > 0 else None
                if got is None:
                    return None
                key, payload = got
            screened = self._screen(key, payload)
            if screened is not None:
                return key, screened[0]

    def wait_end(self) -> dict[str, Any]:
        """For the recorder: wait for the coordinator's end (or abort) after all frames were drained."""
        return self._wait_ctl("end", "the end of the run from the coordinator")

    # ----------------------------------------------------------------- internals: sending
    def _require_state(self, state: str, what: str) -> None:
        if self.state != state:
            raise SimulationError(f"{self.name}: cannot {what} in state '{self.state}' (expected '{state}')")

    def _stage_value(self, name: str, raw: str) -> None:
        if self.state not in ("initializing", "executing"):
            raise SimulationError(f"{self.name}: publish before enter_initializing_mode() or after the end")
        self._staged[name] = raw

    def _stage_message(self, ep: str, dst: str, raw: str) -> None:
        if self.state != "executing":
            raise SimulationError(f"{self.name}: messages can be sent only in executing mode")
        self._staged_msgs.append((ep, dst, raw))

    def _send_step(self, promise: int, *, final: bool) -> None:
        staged, msgs = self._staged, self._staged_msgs
        if staged:
            self._staged = {}
        if msgs:
            self._staged_msgs = []
        t = self.time
        head_tail = f',"t":{t},"next":{promise}'
        fin = ',"fin":true' if final else ""
        for out in self._outs:
            body = ""
            if staged:
                vals = [f'"{n}":{staged[n]}' for n in out.wanted if n in staged]
                if vals:
                    body = ',"v":{' + ",".join(vals) + "}"
            if msgs:
                ms = [f'["{ep}","{dst}",{raw}]' for ep, dst, raw in msgs if dst.partition("/")[0] == out.dst]
                if ms:
                    body += ',"m":[' + ",".join(ms) + "]"
            frame = f'{{"k":"f","src":"{self.name}","seq":{out.seq}{head_tail}{body}{fin}}}'.encode()
            if len(frame) > MAX_WIRE_BYTES:  # (the receiver would drop it, and then fail on the gap)
                raise SimulationError(
                    f"{self.name}: its frame to {out.dst} at t={format_time(t)} is {len(frame)} bytes, over the "
                    f"bus's limit of {MAX_WIRE_BYTES} bytes per message; publish less per step"
                )
            out.sender.put(frame)
            out.seq += 1
        link = self._rec
        if link is not None:
            link.record(t, promise, staged, msgs, final)

    def _send_null(self, promise: int) -> None:
        for out in self._outs:
            out.sender.put(_frame_text(self.name, out.seq, self.time, promise, "", [], False).encode())
            out.seq += 1

    # ----------------------------------------------------------------- internals: receiving
    def _receive(self, blockers: list[InputStream], g: int) -> None:
        def what() -> str:
            who = ", ".join(f"{s.src} (promised up to {format_time(s.promise)})" for s in blockers)
            return f"{who} to reach {format_time(min(g, self.stop_time))}"

        key, payload = self._recv_or_timeout(what)
        while True:
            screened = self._screen(key, payload, True)
            if screened is not None:
                msg, fr = screened
                if fr is not None:
                    self._add_frame(fr)
                else:
                    self._handle_ctl(msg, key)
            got = self._inbox.recv(0.0) if self._inbox_nonblocking else None
            if got is None:
                return
            key, payload = got

    def poll(self) -> None:
        """Take what has arrived, without waiting (on a transport whose inbox reads without blocking, as zenoh's
        does); raises `FederateFailed` if the run was aborted. For an app that waits on something outside the run
        (another co-simulation's broker) in bounded slices."""
        self._poll()

    def _poll(self) -> None:
        # Take whatever already arrived (an abort must reach federates that never wait for anyone).
        if not self._inbox_nonblocking:
            return
        while (got := self._inbox.recv(0.0)) is not None:
            key, payload = got
            screened = self._screen(key, payload, True)
            if screened is None:
                continue
            msg, fr = screened
            if fr is not None:
                self._add_frame(fr)
            else:
                self._handle_ctl(msg, key)

    def _recv_or_timeout(self, what: str | Callable[[], str], limit: float | None = None) -> tuple[str, bytes]:
        # what already arrived first (most steps: the peer's frame is there), without the deadline's clock reads
        if self._inbox_nonblocking:
            got = self._inbox.recv(0.0)
            if got is not None:
                return got
        limit = self.timeout if limit is None else limit
        deadline = time.monotonic() + limit
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                text = what() if callable(what) else what
                raise WaitTimeout(f"{self.name}: waited {limit:.0f} s for {text}")
            got = self._inbox.recv(min(left, 1.0))
            if got is not None:
                return got

    def _take_visible(self, g: int) -> Grant:
        updates: list[Update] = []
        messages: list[Message] = []
        if self._updated_inputs:
            for stale in self._updated_inputs:
                stale.updated = False
            self._updated_inputs = []
        if self._endpoints:
            for box in self._endpoints.values():
                if box.inbox:
                    box.inbox = []
        inputs = self._inputs
        for fr in self._take(g):  # (by publisher, each one's in time order)
            prefix = fr.src + "/"
            for name, raw in fr.values.items():
                key = prefix + name
                inp = inputs.get(key)
                if inp is None:
                    continue
                try:
                    value = inp.validate(raw)
                except ValidationError as exc:
                    raise TransportError(
                        f"{self.name}: {fr.src} sent a value on {key} that does not fit {inp.model.__name__} "
                        f"({_first_error(exc)}); the sender {fr.src} is at fault"
                    ) from exc
                updates.append(_update(key, fr.t, value))
            for item in fr.messages:
                ep_name, dst, raw = item
                ep = self._endpoints.get(dst.partition("/")[2])
                if ep is None:
                    continue
                try:
                    value = ep.model.model_validate(raw)
                except ValidationError as exc:
                    raise TransportError(
                        f"{self.name}: {fr.src} sent a message to {dst} that does not fit {ep.model.__name__} "
                        f"({_first_error(exc)}); the sender {fr.src} is at fault"
                    ) from exc
                messages.append(Message(prefix + ep_name, dst, fr.t, value))
        if len(updates) > 1:
            updates.sort(key=_update_order)
        if len(messages) > 1:
            messages.sort(key=_message_order)
        for u in updates:
            inp = inputs[u.key]
            inp.value, inp.updated, inp.last_time = u.value, True, u.t
            self._updated_inputs.append(inp)
        for m in messages:
            self._endpoints[m.destination.partition("/")[2]].inbox.append(m)
        return _grant(g, tuple(updates), tuple(messages))

    def _wait_ctl(self, kind: str, what: str, limit: float | None = None) -> dict[str, Any]:
        for i, msg in enumerate(self._pending_ctl):
            if msg["k"] == kind:
                del self._pending_ctl[i]
                return msg
        while True:
            key, payload = self._recv_or_timeout(what, limit)
            screened = self._screen(key, payload, True)
            if screened is None:
                continue
            msg, fr = screened
            if msg["k"] == kind:
                return msg
            if msg["k"] == "fb":
                self._early_batches.append((key, msg))
            elif fr is not None:
                self._add_frame(fr)
            else:
                self._handle_ctl(msg, key)

    def _handle_ctl(self, msg: dict[str, Any], key: str) -> None:
        kind = msg["k"]
        if kind == "abort":
            raise FederateFailed(msg.get("federate", "?"), f"run aborted by the coordinator: {msg.get('reason')}")
        if kind == "lost":
            # A coordinator that aborts the run and exits: its abort (with the reason) and the loss of its token
            # race; look briefly for the abort so the user is told why.
            deadline = time.monotonic() + 0.3
            while (left := deadline - time.monotonic()) > 0:
                got = self._inbox.recv(left)
                if got is None:
                    break
                screened = self._screen(*got)
                if screened is not None and screened[0]["k"] == "abort":
                    self._handle_ctl(screened[0], got[0])
            raise FederateFailed(COORD, "the coordinator disappeared from the bus; aborting")
        if kind == "reject":
            raise ScenarioError(msg.get("reason", "rejected by the coordinator"))
        if kind in ("plan", "go", "end"):
            self._pending_ctl.append(msg)
            return
        if kind == "rack":
            if self._rec is not None:
                self._rec.note_ack(msg)
            return
        if kind != "ack":
            raise TransportError(f"{self.name}: unexpected message kind {kind!r} on {key}")

    def _on_coordinator_token(self, key: str, alive: bool) -> None:
        if alive:
            self._coordinator_seen = True
        elif not self._closed:
            with contextlib.suppress(Exception):
                self._inbox.wake(frame_key(self.run_id, LOCAL, self.name), encode({"k": "lost"}))


def _first_error(exc: ValidationError) -> str:
    """One line of a pydantic error: the first problem, with its field (never the multi-line dump)."""
    err = exc.errors()[0]
    where = ".".join(str(p) for p in err.get("loc", ())) or "value"
    return f"{where}: {err.get('msg', 'invalid')}, got {str(err.get('input'))[:60]!r}"


def _cpus() -> list[int]:
    """The CPUs this thread may run on (scenario ``own_core``), or [] where the OS does not say."""
    try:
        return sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return []


def _niceness() -> int:
    try:
        return os.getpriority(os.PRIO_PROCESS, 0)  # this thread's on Linux
    except (AttributeError, OSError):
        return 0


def _sched_class() -> str:
    """This thread's Linux scheduling class ("normal", "idle", "batch", ...), "" where the OS does not say."""
    try:
        policy = os.sched_getscheduler(0)
    except (AttributeError, OSError):
        return ""
    names = {getattr(os, f"SCHED_{n.upper()}", None): n for n in ("other", "batch", "idle", "fifo", "rr")}
    name = names.get(policy, str(policy))
    return "normal" if name == "other" else name


def _update_order(u: Update) -> tuple[int, str]:
    return (u.t, u.key)


def _message_order(m: Message) -> tuple[int, str]:
    return (m.t, m.source)


def _frame_text(src: str, seq: int, t: int, nxt: int, vals: str, msgs: list[str], final: bool) -> str:
    """A frame as JSON text; ``vals`` is the JSON text of its ``v`` object ('' for none)."""
    parts = [f'{{"k":"f","src":"{src}","seq":{seq},"t":{t},"next":{nxt}']
    if vals:
        parts.append(',"v":' + vals)
    if msgs:
        parts.append(',"m":[' + ",".join(msgs) + "]")
    if final:
        parts.append(',"fin":true')
    parts.append("}")
    return "".join(parts)


def _schema(model: type[BaseModel], description: str) -> dict[str, Any]:
    schema = model.model_json_schema()
    if description:
        schema = {**schema, "description": description}
    json.dumps(schema)  # must be serialisable for the plan and the MCAP log
    return schema
