"""The time coordinator: joins the federates, hands out the run plan, watches liveliness, ends the run.

It is deliberately *not* in the per-step path (see ``federates.engine.federate``): grants follow from the promises
federates exchange. What it owns:

- join: wait for every expected federate (timeout names the missing ones); reject unknown names; refuse a
  registration of another protocol version (`PROTOCOL_VERSION`) or one that does not fit `wire.Reg`, naming
  the federate and why (the run aborts once the others joined, so that every process hears it);
- plan: who publishes what to whom (validated: every subscription has a publisher), the stop time;
- start barrier: every federate has reachable subscribers before anyone starts;
- liveliness: a federate whose token vanishes (death, or a stall longer than the transport lease) before it said
  "done" aborts the run, naming it; so does a federate that reports an error, and one whose process the
  launcher saw exit (`process_exited`: ``cosim run`` watches its children);
- termination: when every federate has finalised, send ``end``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pydantic import ValidationError

from federates.engine.protocol import COORD, PROTOCOL_VERSION, alive_key, decode, encode, frame_key, inbox_expr
from federates.engine.timing import format_time
from federates.engine.transport import Transport
from federates.engine.wire import Reg
from federates.errors import TransportError

__all__ = ["Coordinator", "RunOutcome"]

_LOCAL = "_local"
EXIT_REPORT_S = 1.0  # how long a federate that exited by itself has for its own error report (`process_exited`)


@dataclass(frozen=True)
class RunOutcome:
    """How a run ended. ``ok`` is False when it was aborted; ``federate`` names the culprit."""

    ok: bool
    reason: str = ""
    federate: str | None = None
    wall_s: float = 0.0
    final_times: dict[str, int] = field(default_factory=dict)
    cpu_s: dict[str, dict[str, Any]] = field(default_factory=dict)


class Coordinator:
    """Coordinates one run (``run_id``) of the ``expected`` federates up to ``stop_time`` (ns)."""

    def __init__(
        self,
        *,
        run_id: str,
        transport: Transport,
        expected: list[str],
        stop_time: int,
        join_timeout: float = 30.0,
        progress: Callable[[dict[str, Any]], None] | None = None,
    ) -> None:
        if len(set(expected)) != len(expected) or not expected:
            raise ValueError(f"expected federates must be unique and non-empty, got {expected}")
        self.run_id, self.expected, self.stop_time = run_id, list(expected), stop_time
        self.join_timeout = join_timeout
        self._t = transport
        self._inbox = transport.inbox(inbox_expr(run_id, COORD))
        self._senders = {n: transport.sender(frame_key(run_id, COORD, n)) for n in expected}
        self._regs: dict[str, dict[str, Any]] = {}
        self._alive: set[str] = set()
        self._done: dict[str, dict[str, Any]] = {}
        self._refused: dict[str, RunOutcome] = {}  # registrations refused (`_refusal`), by federate
        self._progress = progress
        transport.declare_token(alive_key(run_id, COORD))
        transport.watch_tokens(alive_key(run_id, "*"), self._on_token)

    # ------------------------------------------------------------------ public
    def run(self) -> RunOutcome:
        """Run to completion; never raises for federate failures, returns them as the outcome."""
        t0 = time.monotonic()
        try:
            outcome = self._run()
        except TransportError as exc:
            outcome = RunOutcome(False, f"bus error: {exc}")
        if not outcome.ok:
            self._broadcast({"k": "abort", "federate": outcome.federate or "?", "reason": outcome.reason})
        t_go = getattr(self, "_t_go", t0)
        return dataclasses.replace(outcome, wall_s=time.monotonic() - t_go)

    def process_exited(self, name: str, code: int) -> None:
        """The launching process saw federate ``name``'s process exit with ``code`` (negative: killed by that
        signal); thread-safe. Before it said "done" that aborts the run naming it, in any phase: during
        start-up a federate may die before its liveliness token was ever seen. A process that exited by itself
        sent its own report (``error``, with the reason) just before: that one has `EXIT_REPORT_S` to arrive
        first, over the bus, before the exit is acted on."""

        def wake() -> None:
            with contextlib.suppress(Exception):
                self._inbox.wake(frame_key(self.run_id, _LOCAL, COORD),
                                 encode({"k": "exited", "who": name, "code": code}))

        if code < 0:
            wake()
        else:
            timer = threading.Timer(EXIT_REPORT_S, wake)
            timer.daemon = True
            timer.start()

    def abort(self, reason: str) -> None:
        """Abort from outside (SIGINT in the coordinator process)."""
        self._broadcast({"k": "abort", "federate": COORD, "reason": reason})

    def close(self) -> None:
        self._t.close()

    # ------------------------------------------------------------------ phases
    def _run(self) -> RunOutcome:
        deadline = time.monotonic() + self.join_timeout
        while len(self._regs) + len(self._refused) < len(self.expected):
            got = self._next(deadline)
            if got is None:
                if self._refused:
                    break
                missing = sorted(set(self.expected) - set(self._regs))
                return RunOutcome(
                    False,
                    f"{len(missing)} of {len(self.expected)} federates did not join within "
                    f"{self.join_timeout:.0f} s: {_names(missing)}. Start them (cosim federate NAME ...) or check "
                    "the run id and --connect endpoint",
                    missing[0],
                )
            failed = self._handle(got, phase="join")
            if failed:
                return failed
        if self._refused:  # (once the others joined: then the abort reaches every one of them)
            return next(iter(self._refused.values()))
        plan, problems = self._plan()
        if problems:
            return RunOutcome(False, "invalid federation: " + "; ".join(problems))
        self._broadcast(plan)
        ready: set[str] = set()
        while len(ready) < len(self.expected):
            got = self._next(deadline)
            if got is None:
                slow = sorted(set(self.expected) - ready)
                return RunOutcome(
                    False, f"{len(slow)} of {len(self.expected)} federates not ready within "
                    f"{self.join_timeout:.0f} s: {_names(slow)}", slow[0]
                )
            if got.get("k") == "ready":
                ready.add(got["name"])
                continue
            failed = self._handle(got, phase="ready")
            if failed:
                return failed
        self._broadcast({"k": "go"})
        self._t_go = time.monotonic()
        while len(self._done) < len(self.expected):
            got = self._next(None)
            if got is None:
                continue
            failed = self._handle(got, phase="run")
            if failed:
                return failed
        self._broadcast({"k": "end"})
        return RunOutcome(
            True,
            "all federates finished",
            final_times={n: int(d.get("t", 0)) for n, d in self._done.items()},
            cpu_s=_cpu_report(self._done),
        )

    def _next(self, deadline: float | None) -> dict[str, Any] | None:
        """Next decodable message; None once ``deadline`` passed (with no deadline: only after 1 s idle)."""
        while True:
            left = 1.0 if deadline is None else deadline - time.monotonic()
            if left <= 0:
                return None
            got = self._inbox.recv(min(left, 1.0))
            if got is None:
                if deadline is None:
                    return None
                continue
            key, payload = got
            try:
                msg = decode(payload, key)
            except TransportError as exc:
                self._report({"event": "bad_message", "key": key, "error": str(exc)})
                continue
            parts = key.split("/")  # cosim/<run>/f/<sender>/_coord
            sender = parts[3] if len(parts) == 5 else None
            local = msg.get("k") in ("gone", "exited")
            claimed = msg.get("who") if local else msg.get("name")
            forged = sender is not None and (sender != _LOCAL if local else sender != claimed)
            if forged:
                # a message on another federate's key (or a forged liveliness loss): drop, never act on it
                self._report({"event": "security", "key": key, "sender": sender, "claimed": str(claimed)})
                continue
            return msg

    def _handle(self, msg: dict[str, Any], *, phase: str) -> RunOutcome | None:
        kind, name = msg.get("k"), msg.get("name")
        if kind == "reg":
            refused = _refusal(msg) if name in self._senders and name not in self._regs else None
            if refused is not None:  # (the run aborts once the others joined, `_run`)
                self._senders[str(name)].put(encode({"k": "reject", "reason": refused}))
                self._refused.setdefault(str(name), RunOutcome(False, refused, str(name)))
                return None
            if name not in self._senders:
                self._t.put(
                    frame_key(self.run_id, COORD, str(name)),
                    encode(
                        {
                            "k": "reject",
                            "reason": f"federate {name!r} is not part of run "
                            f"'{self.run_id}' (expected: {', '.join(self.expected)})",
                        }
                    ),
                )
                return None
            if phase != "join" and name in self._regs:
                return RunOutcome(False, f"{name} registered twice (restarted?)", name)
            self._regs[name] = msg
            self._report({"event": "joined", "federate": name})
            return None
        if kind == "done":
            self._done[str(name)] = msg
            if name in self._senders:
                self._senders[name].put(encode({"k": "ack"}))
            self._report({"event": "done", "federate": name, "t": msg.get("t")})
            return None
        if kind == "error":
            return RunOutcome(
                False, f"{name} failed at t={format_time(int(msg.get('t', -1)))}: {msg.get('reason')}", name
            )
        if kind == "gone":
            who = msg["who"]
            if who in self._done or who in self._refused:
                return None
            check = getattr(self._t, "token_alive", None)
            if check is not None and self._still_alive(check, alive_key(self.run_id, who)):
                # a token can be undeclared and redeclared while the mesh re-routes; the process is alive
                self._report({"event": "spurious_token_loss", "federate": who})
                self._alive.add(who)
                return None
            return RunOutcome(False, f"{who} disappeared from the bus (process died or stalled > lease)", who)
        if kind == "exited":
            who, code = str(msg.get("who")), msg.get("code")
            if who in self._done or who not in self._senders:
                return None
            how = f"exited with code {code}"
            if isinstance(code, int) and code < 0:
                how = f"was killed by signal {-code}"
                with contextlib.suppress(ValueError):
                    how = f"was killed by {signal.Signals(-code).name}"
            when = {"join": "while joining", "ready": "while starting"}.get(phase, "during the run")
            return RunOutcome(False, f"{who}'s process {how} {when}", who)
        if kind == "progress":
            self._report(msg)
            return None
        self._report({"event": "unexpected", "message": kind})
        return None

    def _plan(self) -> tuple[dict[str, Any], list[str]]:
        problems: list[str] = []
        pubs = {(n, p) for n, r in self._regs.items() for p in r["pubs"]}
        eps = {(n, e) for n, r in self._regs.items() for e in r["endpoints"]}
        recorders = [n for n, r in self._regs.items() if r.get("role") == "recorder"]
        subscribers: dict[str, dict[str, list[str] | None]] = {n: {} for n in self._regs}
        publishers: dict[str, set[str]] = {n: set() for n in self._regs}
        for n, r in sorted(self._regs.items()):
            for key in r["subs"]:
                src, _, pub = key.partition("/")
                if (src, pub) not in pubs:
                    problems.append(f"{n} subscribes to {key}, which no federate publishes")
                    continue
                want = subscribers[src].setdefault(n, [])
                assert want is not None
                if pub not in want:
                    want.append(pub)
                publishers[n].add(src)
            for ep, targets in r["endpoints"].items():
                for tgt in targets:
                    dst, _, tep = tgt.partition("/")
                    if (dst, tep) not in eps:
                        problems.append(f"{n}/{ep} targets {tgt}, which is no declared endpoint")
                        continue
                    subscribers[n].setdefault(dst, [])
                    publishers[dst].add(n)
        for rec in recorders:
            for n in self._regs:
                if n != rec:
                    subscribers[n][rec] = None
                    publishers[rec].add(n)
        feds = {
            n: {
                "period": r["period"],
                "offset": r["offset"],
                "same_time": r["same_time"],
                "role": r.get("role", "federate"),
                "pubs": r["pubs"],
                "publishers": sorted(publishers[n]),
                "subscribers": {d: (None if w is None else sorted(w)) for d, w in subscribers[n].items()},
            }
            for n, r in self._regs.items()
        }
        return {"k": "plan", "run_id": self.run_id, "stop_time": self.stop_time, "federates": feds}, problems

    # ------------------------------------------------------------------ helpers
    def _broadcast(self, msg: dict[str, Any]) -> None:
        payload = encode(msg)
        for name, sender in self._senders.items():
            if msg["k"] == "abort" and name in self._done:
                continue
            try:
                sender.put(payload)
            except Exception:  # a dead peer must not stop the abort reaching the others
                continue

    def _on_token(self, key: str, alive: bool) -> None:
        name = key.rsplit("/", 1)[-1]
        if name == COORD:
            return
        if alive:
            self._alive.add(name)
        elif name in self._alive:
            self._alive.discard(name)
            with contextlib.suppress(Exception):
                self._inbox.wake(frame_key(self.run_id, _LOCAL, COORD), encode({"k": "gone", "who": name}))

    @staticmethod
    def _still_alive(check: Callable[[str], bool], key: str) -> bool:
        # While the peer mesh re-routes (a federate reached first through another peer, then directly), a
        # token can vanish on one route before it is known on the other: ask a few times over 0.3 s.
        for attempt in range(4):
            if check(key):
                return True
            if attempt < 3:
                time.sleep(0.1)
        return False

    def _report(self, event: dict[str, Any]) -> None:
        if self._progress is not None:
            self._progress(event)


#: how many names a message lists before "and N more" (a failure of 128 federates stays one short line)
NAMES_SHOWN = 5


def _names(names: list[str]) -> str:
    shown = ", ".join(names[:NAMES_SHOWN])
    return shown if len(names) <= NAMES_SHOWN else f"{shown} and {len(names) - NAMES_SHOWN} more"


def _refusal(reg: dict[str, Any]) -> str | None:
    """Why a registration is refused (another protocol version, fields that do not fit `wire.Reg`), or None."""
    name, proto = reg.get("name"), reg.get("proto")
    if proto != PROTOCOL_VERSION:
        return (f"{name} speaks wire protocol version {proto!r}, this coordinator version {PROTOCOL_VERSION}: run "
                f"both from the same cosim release, or update {name} to protocol {PROTOCOL_VERSION} "
                "(docs/protocol.md)")
    try:
        Reg.model_validate(reg)
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(p) for p in err["loc"]) or "(message)"
        return f"{name}: malformed registration: {where}: {err['msg']} (docs/protocol.md, message 'reg')"
    return None


def _cpu_report(done: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """CPU seconds, nice value, main thread's scheduling class, time slice (Linux 6.12+) and CPUs per
    federate from their "done" messages; malformed values are left out."""
    out: dict[str, Any] = {}
    for name, msg in done.items():
        row: dict[str, Any] = {}
        fields = (("process", "cpu_s", float), ("main_thread", "main_cpu_s", float), ("nice", "nice", int),
                  ("slice_us", "slice_us", float))
        for key, src, kind in fields:
            v = msg.get(src)
            if isinstance(v, int | float) and not isinstance(v, bool):
                row[key] = kind(v)
        sched = msg.get("sched")
        if isinstance(sched, str) and sched:
            row["sched"] = sched
        cpus = msg.get("cpus")
        if isinstance(cpus, list) and all(isinstance(c, int) and not isinstance(c, bool) for c in cpus):
            row["cpus"] = cpus
        if row:
            out[name] = row
    return out
