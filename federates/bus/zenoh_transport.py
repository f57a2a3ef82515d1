"""The zenoh implementation of ``federates.engine.transport.Transport``.

Facts this relies on: one FIFO subscriber whose ``recv()`` is called from the main thread is the fast,
ordered way to receive (it releases the GIL); ``recv()`` has no timeout, so a small watchdog thread puts a
session-local wake-up message on the inbox when a wait overruns; congestion control BLOCK never loses a message;
a liveliness token disappears ~ms after its process dies and after the transport lease when a process is
stopped (we lower the lease to 1.5 s so stalls are seen within 2 s; a launch of many processes per CPU raises it
through ``COSIM_ZENOH_LEASE_MS``: ``federates.launch.topology.lease_ms``); sessions must be closed explicitly or a
process holding callback subscribers can hang at exit.

One runtime thread (``ZENOH_RUNTIME_DEFAULT``; zenoh's default is 2 rx threads, 1 tx, 2 app, 2 acc, 2 net):
a cosim process exchanges a few small messages per step, and each hop between zenoh's own threads is a wake-up
across CPUs (zenoh's thread CPU per black start: bench/RESULTS.md, "Runtime choices"). ``put`` releases the
GIL, so a Python callback running on that one thread (liveliness watches) cannot deadlock against a blocked
``put``.

zenoh's low-latency transport (opt-in: ``COSIM_ZENOH_LOWLATENCY=1``) writes each message on the link from the
calling thread instead of handing it to a batching thread. It is not the default: it saves zenoh CPU but not
wall time end to end, and some start-ups of a six-process run hang or lose a federate's token with it
(bench/RESULTS.md, "Runtime choices"). It does not fragment: a message of ~49 kB or more silently breaks the
link (zenoh issue #1087), so every payload above ``FRAGMENT_BYTES`` is sent
here as fragments on the same key and reassembled by the receiver (receivers always reassemble; senders split
only in low-latency mode, zenoh fragments by itself otherwise). A key has a single publisher
in cosim and one publisher's messages on one key arrive in order, so a key's fragments arrive contiguous and in
order.
"""

from __future__ import annotations

import contextlib
import json
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import zenoh

from federates.errors import TransportError

#: zenoh's runtimes (rx, tx, acc, app, net) all on one tokio worker thread, unless ``ZENOH_RUNTIME`` is set or
#: the process is a router (`ZenohTransport` sets it before the process's first session opens, when zenoh
#: reads it).
ZENOH_RUNTIME_DEFAULT = "(rx: (handover: tx), acc: (handover: tx), app: (handover: tx), net: (handover: tx))"

__all__ = ["ENV_LEASE", "FRAGMENT_BYTES", "LEASE_MS", "ZENOH_RUNTIME_DEFAULT", "ZenohConfig", "ZenohTransport"]

_WAKE = b"\x00wake"
#: payloads above this many bytes travel as fragments (the low-latency transport breaks at ~49 kB)
FRAGMENT_BYTES = 32 * 1024
_FRAG_MORE = b"\x01M"  # a fragment with more to come; cosim's own messages are JSON and start with "{"
_FRAG_END = b"\x01E"  # the last fragment
_MAX_REASSEMBLY = 64 * 1024 * 1024  # a forged endless fragment stream must not exhaust memory
_NO_SPLIT = 1 << 62  # sender limit when zenoh fragments by itself (the default transport)
ENV_LOWLATENCY = "COSIM_ZENOH_LOWLATENCY"
ENV_EXTRA = "COSIM_ZENOH_CONFIG"
#: the transport lease in ms (default `LEASE_MS`); a local launch sets it for its processes
ENV_LEASE = "COSIM_ZENOH_LEASE_MS"
#: how long a silent link lives, ms: a process stalled (stopped, or starved of CPU) this long is taken for dead
LEASE_MS = 1500


def _lowlatency_default() -> bool:
    return os.environ.get(ENV_LOWLATENCY, "0").strip().lower() in ("1", "true", "yes", "on")


def _lease_default() -> int:
    text = os.environ.get(ENV_LEASE, "").strip()
    if not text:
        return LEASE_MS
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 100:
        raise TransportError(f"{ENV_LEASE}={text!r}: give the lease in ms as an integer >= 100, e.g. 1500")
    return value


def _fragments(payload: bytes) -> list[bytes]:
    """The wire pieces of one payload: itself when small, else fragments of at most FRAGMENT_BYTES."""
    if len(payload) <= FRAGMENT_BYTES:
        return [payload]
    step = FRAGMENT_BYTES - len(_FRAG_MORE)
    pieces = [payload[i : i + step] for i in range(0, len(payload), step)]
    return [(_FRAG_END if i == len(pieces) - 1 else _FRAG_MORE) + piece for i, piece in enumerate(pieces)]


@dataclass(frozen=True)
class ZenohConfig:
    """How a process joins the bus. Default: a peer on loopback, multicast scouting off."""

    mode: str = "peer"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)
    connect: tuple[str, ...] = ()
    lease_ms: int = field(default_factory=_lease_default)  # ms; ``COSIM_ZENOH_LEASE_MS``, else `LEASE_MS`
    lowlatency: bool = field(default_factory=_lowlatency_default)
    extra: dict[str, object] = field(default_factory=dict)

    def to_zenoh(self) -> zenoh.Config:
        """Build the zenoh config; bus security from ``COSIM_ZENOH_*`` (``federates.bus.security``) comes first."""
        from federates.bus.security import env_extra

        extra = {**env_extra(self.mode), **_env_config(), **self.extra}
        if self.mode not in ("peer", "client", "router"):
            raise TransportError(f"zenoh mode must be peer, client or router, not {self.mode!r}")
        for ep in (*self.listen, *self.connect):
            if "/" not in ep or ep.split("/", 1)[0] not in ("tcp", "udp", "tls", "quic", "unixsock-stream"):
                raise TransportError(f"bad zenoh endpoint {ep!r}: write it as PROTO/HOST:PORT, e.g. tcp/127.0.0.1:7447")
        conf = zenoh.Config()
        try:
            conf.insert_json5("mode", json.dumps(self.mode))
            conf.insert_json5("scouting/multicast/enabled", "false")
            conf.insert_json5("listen/endpoints", json.dumps(list(self.listen) if self.mode != "client" else []))
            conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
            conf.insert_json5("transport/link/tx/lease", str(self.lease_ms))
            conf.insert_json5("transport/link/tx/keep_alive", "5")
            # Only the peer with the greater id opens a gossip-discovered link: two peers dialling each other
            # at once made one of the twin links close, and the tokens declared on it vanish for a moment
            # (seen as a federate "disappearing" from the coordinator).
            conf.insert_json5(
                "scouting/gossip/autoconnect_strategy", '{peer: {to_router: "always", to_peer: "greater-zid"}}'
            )
            # zenoh 1.10 (pinned) moves every payload >= 3 KB through shared memory by default: the first makes a
            # 16 MiB mlock'ed pool (~7 ms of CPU in the sending thread) and starts watchdog threads that wake
            # in every process using it. Our large payloads are the recorder's batches, which the recorder
            # copies anyway, so shared memory only adds cost (bench/RESULTS.md, "Runtime choices").
            # COSIM_ZENOH_CONFIG can turn it back on.
            conf.insert_json5("transport/shared_memory/enabled", "false")
            if self.lowlatency:  # (zenoh requires QoS off for it)
                conf.insert_json5("transport/unicast/lowlatency", "true")
                conf.insert_json5("transport/unicast/qos/enabled", "false")
            for key, value in extra.items():
                conf.insert_json5(key, json.dumps(value))
        except Exception as exc:  # zenoh raises its own error types for bad config
            raise TransportError(f"invalid zenoh configuration: {exc}") from exc
        return conf


def _env_config() -> dict[str, object]:
    """Extra zenoh config keys from ``COSIM_ZENOH_CONFIG`` (a JSON object of key path → value)."""
    text = os.environ.get(ENV_EXTRA, "").strip()
    if not text:
        return {}
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise TransportError(
            f"{ENV_EXTRA} is not valid JSON ({exc}); write e.g. '{{\"transport/link/tx/lease\": 3000}}'"
        ) from exc
    if not isinstance(value, dict):
        raise TransportError(f"{ENV_EXTRA} must be a JSON object of zenoh config paths to values")
    return value


class _ZInbox:
    def __init__(self, transport: ZenohTransport, key_expr: str) -> None:
        self._t = transport
        self._sub = transport.session.declare_subscriber(key_expr, zenoh.handlers.FifoChannel(1 << 16))
        self._key_expr = key_expr
        self._wake_key = key_expr.replace("*", "_wake")
        self.waiting_since = 0.0
        self.deadline = 0.0
        self._partial: dict[str, list[bytes]] = {}
        self._partial_bytes = 0
        transport._watchdog_inboxes.append(self)

    nonblocking = True  # recv(0.0) is a cheap poll

    def recv(self, timeout: float) -> tuple[str, bytes] | None:
        while True:
            got = self._recv_piece(timeout)
            if got is None or got[1][:1] != b"\x01":
                return got
            whole = self._reassemble(*got)
            if whole is not None:
                return whole

    def _reassemble(self, key: str, piece: bytes) -> tuple[str, bytes] | None:
        """Collect a fragment; the whole payload once its last fragment arrived."""
        mark, data = piece[:2], piece[2:]
        if mark not in (_FRAG_MORE, _FRAG_END):
            return key, piece  # not a fragment of ours: handed on as it is, the decoder rejects it
        parts = self._partial.setdefault(key, [])
        parts.append(data)
        self._partial_bytes += len(data)
        if self._partial_bytes > _MAX_REASSEMBLY:
            self._partial.clear()
            self._partial_bytes = 0
            raise TransportError(f"more than {_MAX_REASSEMBLY} bytes of unfinished fragments (last on {key})")
        if mark == _FRAG_MORE:
            return None
        del self._partial[key]
        whole = b"".join(parts)
        self._partial_bytes -= len(whole)
        return key, whole

    def _recv_piece(self, timeout: float) -> tuple[str, bytes] | None:
        sample = self._sub.try_recv()
        if sample is None:
            if timeout <= 0:
                return None
            now = time.monotonic()
            self.deadline = now + timeout
            self.waiting_since = now
            self._t._ensure_watchdog()
            while True:
                sample = self._sub.recv()
                payload = sample.payload.to_bytes()
                if payload == _WAKE:
                    if time.monotonic() >= self.deadline:
                        self.waiting_since = 0.0
                        return None
                    continue
                break
            self.waiting_since = 0.0
        else:
            payload = sample.payload.to_bytes()
            if payload == _WAKE:
                return self._recv_piece(timeout)
        return str(sample.key_expr), payload

    def wake(self, key: str, payload: bytes) -> None:
        self._t.session.put(key, payload, allowed_destination=zenoh.Locality.SESSION_LOCAL)

    def _poke(self) -> None:
        self._t.session.put(self._wake_key, _WAKE, allowed_destination=zenoh.Locality.SESSION_LOCAL)

    def close(self) -> None:
        self._sub.undeclare()


class _ZSender:
    def __init__(self, session: zenoh.Session, key: str, limit: int | None = None) -> None:
        self._limit = FRAGMENT_BYTES if limit is None else limit
        self._pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)

    def put(self, payload: bytes) -> None:
        if len(payload) <= self._limit:
            self._pub.put(payload)
            return
        for piece in _fragments(payload):
            self._pub.put(piece)

    def matched(self) -> bool:
        return bool(self._pub.matching_status.matching)  # type: ignore[attr-defined]  # (zenoh's stub says bool)

    def close(self) -> None:
        self._pub.undeclare()


class ZenohTransport:
    """A zenoh session adapted to the core's ``Transport`` interface."""

    def __init__(self, config: ZenohConfig | None = None) -> None:
        self.config = config or ZenohConfig()
        # A router keeps zenoh's own runtimes: it forwards on its runtime threads, and a message with congestion
        # control BLOCK for a link whose queue is full holds the forwarding thread until zenoh closes that link;
        # on one thread nothing else is forwarded meanwhile, keep-alives included, and every client's lease runs
        # out (bench/RESULTS.md, "Runtime choices"). A user's setting is kept either way.
        # (the default is inherited by child processes, a router's included: there it is dropped, a user's own
        # setting is not)
        if self.config.mode != "router":
            os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME_DEFAULT)
        elif os.environ.get("ZENOH_RUNTIME") == ZENOH_RUNTIME_DEFAULT:
            del os.environ["ZENOH_RUNTIME"]
        try:
            self.session = zenoh.open(self.config.to_zenoh())
        except TransportError:
            raise
        except Exception as exc:
            raise TransportError(
                f"could not open a zenoh session ({exc}); check --listen/--connect endpoints and that the port is free"
            ) from exc
        self._inboxes: list[_ZInbox] = []
        self._senders: list[_ZSender] = []
        self._tokens: list[zenoh.LivelinessToken] = []
        self._watches: list[object] = []
        self._watchdog_inboxes: list[_ZInbox] = []
        self._watchdog: threading.Thread | None = None
        self._closed = threading.Event()

    def locators(self) -> list[str]:
        """Endpoints this session listens on (for others to ``--connect`` to)."""
        info = self.session.info
        try:
            return [str(loc) for loc in info.locators()]  # type: ignore[attr-defined]
        except AttributeError:
            return []

    def inbox(self, key_expr: str) -> _ZInbox:
        box = _ZInbox(self, key_expr)
        self._inboxes.append(box)
        return box

    def sender(self, key: str) -> _ZSender:
        s = _ZSender(self.session, key, None if self.config.lowlatency else _NO_SPLIT)
        self._senders.append(s)
        return s

    def put(self, key: str, payload: bytes) -> None:
        for piece in _fragments(payload) if self.config.lowlatency else [payload]:
            self.session.put(key, piece, congestion_control=zenoh.CongestionControl.BLOCK)

    def declare_token(self, key: str) -> None:
        self._tokens.append(self.session.liveliness().declare_token(key))

    def watch_tokens(self, key_expr: str, callback: Callable[[str, bool], None]) -> None:
        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        sub = self.session.liveliness().declare_subscriber(key_expr, on_sample, history=True)
        self._watches.append(sub)

    def token_alive(self, key: str, timeout: float = 0.5) -> bool:
        """Ask the bus whether a liveliness token is declared right now (a second opinion on a drop)."""
        try:
            replies = self.session.liveliness().get(key, timeout=timeout)
            return any(getattr(r, "ok", None) is not None for r in replies)
        except Exception:  # a closing session cannot vouch for anyone
            return False

    def _ensure_watchdog(self) -> None:
        if self._watchdog is None:
            self._watchdog = threading.Thread(target=self._watch_loop, name="cosim-watchdog", daemon=True)
            self._watchdog.start()

    def _watch_loop(self) -> None:
        # Wakes a blocked recv() whose deadline passed; 50 ms granularity is plenty for failure timeouts.
        while not self._closed.wait(0.05):
            now = time.monotonic()
            for box in self._watchdog_inboxes:
                if box.waiting_since and now >= box.deadline:
                    try:
                        box._poke()
                    except Exception:  # session closing underneath us
                        return

    def close(self) -> None:
        if self._closed.is_set():
            return
        self._closed.set()
        for w in self._watches:
            with contextlib.suppress(Exception):
                w.undeclare()  # type: ignore[attr-defined]
        for t in self._tokens:
            with contextlib.suppress(Exception):
                t.undeclare()
        for box in self._inboxes:
            with contextlib.suppress(Exception):
                box.close()
        for s in self._senders:
            with contextlib.suppress(Exception):
                s.close()
        self.session.close()
