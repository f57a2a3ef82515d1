"""A minimal cosim federate written against zenoh-python and docs/protocol.md alone (it imports no `federates`).

Run by a scenario as ``kind: exec`` (command ``["{python}", wire_federate.py]``); its settings come from the
``COSIM_*`` environment variables and ``COSIM_CONFIG`` (JSON):

- ``listen``: keys ``<publisher>/<publication>`` to subscribe to (values are objects ``{"value": number}``);
- ``gain``: it publishes ``echo`` = ``{"value": gain * (the last value of the first key it saw)}`` every step,
  ``{"value": 0.0}`` while initialising;
- ``proto``: the protocol version it claims (default ``COSIM_PROTOCOL_VERSION``; for the refusal test);
- ``exit_at``: for failure tests, at its first grant at or after this time (ns) it writes
  ``<name>.crash`` (the wall clock, ns), says so on stderr and exits with code 3 at once.

It writes ``<COSIM_OUT_DIR>/<name>.seen.json``: ``{"grants": [...], "seen": [[grant, key, t, value], ...]}``.
Lockstep, uninterruptible requests on its own grid; it records itself through the recorder's batch format.
"""

from __future__ import annotations

import json
import os
import queue
import struct
import sys
import time
from typing import Any

import zenoh

NEVER = 2**62
INIT = -1
COORD = "_coord"
MAGIC = b"\x00CRB3"
SLOT = b"\x00" * 31  # before each text of a recorder batch: the slot of an MCAP Message record's header

env = os.environ
NAME, RUN = env["COSIM_FEDERATE"], env["COSIM_RUN_ID"]
PERIOD, OFFSET = int(env["COSIM_PERIOD_NS"]), int(env["COSIM_OFFSET_NS"])
TIMEOUT = float(env.get("COSIM_TIMEOUT_S", "30"))
CONFIG: dict[str, Any] = json.loads(env.get("COSIM_CONFIG") or "{}")
PROTO = int(CONFIG.get("proto", env["COSIM_PROTOCOL_VERSION"]))
LISTEN: list[str] = list(CONFIG.get("listen", []))
GAIN = float(CONFIG.get("gain", 1.0))
SCALAR = {"title": "Scalar", "type": "object", "properties": {"value": {"type": "number"}}, "required": ["value"]}


class Failed(Exception):
    pass


def key(*parts: str) -> str:
    return "/".join(("cosim", RUN, *parts))


def open_session() -> zenoh.Session:
    conf = zenoh.Config()
    mode = env.get("COSIM_MODE", "peer")
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    listen = [e for e in env.get("COSIM_LISTEN", "").split(",") if e]
    conf.insert_json5("listen/endpoints", json.dumps(listen if mode != "client" else []))
    conf.insert_json5("connect/endpoints", json.dumps([e for e in env.get("COSIM_CONNECT", "").split(",") if e]))
    conf.insert_json5("transport/link/tx/lease", "1500")  # a stall is seen within 2 s, like cosim's own
    conf.insert_json5("transport/link/tx/keep_alive", "5")
    user, pwd = env.get("COSIM_ZENOH_USER"), env.get("COSIM_ZENOH_PASSWORD")
    if user and pwd:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(pwd))
    return zenoh.open(conf)


class Inbox:
    """Everything addressed to this federate (``f/*/<name>``), and the coordinator's liveliness, as a queue."""

    def __init__(self, session: zenoh.Session) -> None:
        self.q: queue.Queue[tuple[str, bytes]] = queue.Queue()
        self.sub = session.declare_subscriber(key("f", "*", NAME), lambda s: self.q.put(
            (str(s.key_expr), s.payload.to_bytes())))
        self.watch = session.liveliness().declare_subscriber(key("alive", COORD), lambda s: self.q.put(
            ("", b"lost")) if s.kind == zenoh.SampleKind.DELETE else None, history=True)

    def next(self, what: str) -> tuple[str, dict[str, Any]]:
        try:
            k, payload = self.q.get(timeout=TIMEOUT)
        except queue.Empty:
            raise Failed(f"waited {TIMEOUT:.0f} s for {what}") from None
        if not k:  # (its abort or reject may still be on its way: the token's loss travels another path)
            deadline = time.monotonic() + 0.5
            while (left := deadline - time.monotonic()) > 0:
                try:
                    k, payload = self.q.get(timeout=left)
                except queue.Empty:
                    break
                if k and json.loads(payload).get("k") in ("abort", "reject"):
                    return self.checked(k, payload)
            raise Failed("the coordinator disappeared from the bus")
        return self.checked(k, payload)

    @staticmethod
    def checked(k: str, payload: bytes) -> tuple[str, dict[str, Any]]:
        msg = json.loads(payload)
        if msg.get("k") == "abort":
            raise Failed(f"run aborted by the coordinator: {msg.get('reason')}")
        if msg.get("k") == "reject":
            raise Failed(f"refused by the coordinator: {msg.get('reason')}")
        return k, msg


def wait_matched(pubs: list[Any], what: str) -> None:
    deadline = time.monotonic() + TIMEOUT
    while not all(p.matching_status.matching for p in pubs):
        if time.monotonic() > deadline:
            raise Failed(f"no match for {what} within {TIMEOUT:.0f} s")
        time.sleep(0.005)  # polling zenoh's matching status (it has no blocking wait)


def channel_ids(federates: dict[str, Any], recorder: str) -> dict[str, int]:
    """This federate's channel ids in the log (docs/protocol.md, "The recorder")."""
    cid, mine = 0, {}
    for fed, info in sorted(federates.items()):
        if fed == recorder:
            continue
        for topic in [*sorted(info["pubs"]), "@time", "@msg", "@security"]:
            cid += 1
            if fed == NAME:
                mine[topic] = cid
    return mine


def batch(seq: int, frames: list[tuple[int, int, dict[str, str], bool]], ids: dict[str, int]) -> bytes:
    """A recorder batch of frames ``(t, next, values as JSON text, final)``."""
    texts: list[bytes] = []
    chans: list[int] = []
    nrec: list[int] = []
    for t, nxt, values, _ in frames:
        for pub, text in values.items():
            texts.append(text.encode())
            chans.append(ids[pub])
        texts.append(json.dumps({"t_ns": t, "next_ns": nxt}, separators=(",", ":")).encode())
        chans.append(ids["@time"])
        nrec.append(len(values) + 1)
    data = b"".join(SLOT + text for text in texts)
    n, m, src = len(frames), len(texts), NAME.encode()
    wall = time.time_ns()
    return b"".join([
        struct.pack("<5sHQBIII", MAGIC, len(src), seq, 0, n, m, len(data)), src,
        struct.pack(f"<{n}q", *(f[0] for f in frames)), struct.pack(f"<{n}q", *(f[1] for f in frames)),
        struct.pack(f"<{n}q", *([wall] * n)), struct.pack(f"<{n}I", *nrec),
        struct.pack(f"<{n}B", *(1 if f[3] else 0 for f in frames)), struct.pack(f"<{m}H", *chans),
        struct.pack(f"<{m}I", *map(len, texts)), data,
    ])


def run(session: zenoh.Session) -> dict[str, Any]:
    inbox = Inbox(session)
    token = session.liveliness().declare_token(key("alive", NAME))  # (undeclared when dropped: keep it)
    ctl = session.declare_publisher(key("f", NAME, COORD), congestion_control=zenoh.CongestionControl.BLOCK)
    wait_matched([ctl], "the coordinator")

    def send_ctl(msg: dict[str, Any]) -> None:
        ctl.put(json.dumps(msg))

    send_ctl({"k": "reg", "proto": PROTO, "name": NAME, "role": "federate", "period": PERIOD, "offset": OFFSET,
              "same_time": False, "pubs": {"echo": SCALAR}, "subs": sorted(LISTEN), "endpoints": {}})
    pending: list[tuple[str, dict[str, Any]]] = []  # frames that came before "go"
    while True:
        k, plan = inbox.next("the run plan")
        if plan["k"] == "plan":
            break
    stop_time = plan["stop_time"]
    me = plan["federates"][NAME]
    outs: dict[str, Any] = {}
    recorder, ids = None, {}
    for dst, wanted in sorted(me["subscribers"].items()):
        outs[dst] = (session.declare_publisher(key("f", NAME, dst), congestion_control=zenoh.CongestionControl.BLOCK),
                     wanted)
        if wanted is None:
            recorder, ids = dst, channel_ids(plan["federates"], dst)
    wait_matched([p for p, _ in outs.values()], "the subscribers")
    send_ctl({"k": "ready", "name": NAME})
    while True:
        k, msg = inbox.next("the start signal")
        if msg["k"] == "go":
            break
        if msg["k"] == "f":
            pending.append((k, msg))

    promise = {src: INIT - 1 for src in me["publishers"]}  # each input stream's last promise
    expect = dict.fromkeys(me["publishers"], 0)  # the next frame number per stream
    frames: dict[str, list[dict[str, Any]]] = {src: [] for src in me["publishers"]}
    seqs = dict.fromkeys(outs, 0)
    racked = -1
    acked = False
    rec_seq = 0

    def take(k: str, msg: dict[str, Any]) -> None:
        nonlocal racked, acked
        sender = k.split("/")[3]
        kind = msg["k"]
        if kind == "f":
            if msg["src"] != sender or msg["seq"] != expect[sender]:
                raise Failed(f"frame out of sequence on {k}: #{msg['seq']}, expected #{expect[sender]}")
            expect[sender] += 1
            promise[sender] = msg["next"]
            if msg.get("v"):
                frames[sender].append(msg)
        elif kind == "rack":
            racked = max(racked, msg["seq"])
        elif kind in ("ack", "end"):
            acked = True

    for k, msg in pending:
        take(k, msg)
    now, staged = INIT, {"echo": json.dumps({"value": 0.0})}
    grants, seen = [], []
    last: float | None = None
    while True:
        target = 0 if now == INIT else now + PERIOD
        final = target > stop_time
        nxt = NEVER if final else target
        for dst, (pub, wanted) in outs.items():  # this step's frames, then the wait for the promises
            if wanted is None:
                pub.put(batch(rec_seq, [(now, nxt, staged, final)], ids))
                rec_seq += 1
                continue
            frame = {"k": "f", "src": NAME, "seq": seqs[dst], "t": now, "next": nxt}
            vals = {p: json.loads(staged[p]) for p in wanted if p in staged}
            if vals:
                frame["v"] = vals
            if final:
                frame["fin"] = True
            pub.put(json.dumps(frame))
            seqs[dst] += 1
        staged = {}
        if final:
            break
        while any(p < target for p in promise.values()):  # the grant is safe once every input promised it
            take(*inbox.next(f"promises to reach {target} ns"))
        for src in sorted(frames):  # visible at the grant: values stamped before it, by publisher, in order
            while frames[src] and frames[src][0]["t"] < target:
                fr = frames[src].pop(0)
                for pubname, value in sorted(fr["v"].items()):
                    seen.append([target, f"{src}/{pubname}", fr["t"], value["value"]])
                    if f"{src}/{pubname}" == (LISTEN[0] if LISTEN else None):
                        last = value["value"]
        now = target
        grants.append(now)
        if "exit_at" in CONFIG and now >= int(CONFIG["exit_at"]):
            with open(os.path.join(env.get("COSIM_OUT_DIR", "."), f"{NAME}.crash"), "w", encoding="utf-8") as fh:
                fh.write(str(time.time_ns()))
            print(f"{NAME}: exiting on purpose at t={now} ns", file=sys.stderr, flush=True)
            os._exit(3)
        staged["echo"] = json.dumps({"value": GAIN * (last if last is not None else 0.0)})
    send_ctl({"k": "done", "name": NAME, "status": "ok", "t": now})
    deadline = time.monotonic() + TIMEOUT
    while not acked or (recorder is not None and racked < rec_seq - 1):
        if time.monotonic() > deadline:
            raise Failed("no acknowledgement of the end from the coordinator and recorder")
        take(*inbox.next("the acknowledgements"))
    token.undeclare()
    return {"grants": grants, "seen": seen}


def main() -> int:
    session = open_session()
    try:
        record = run(session)
    except Failed as exc:
        print(f"{NAME}: {exc}", file=sys.stderr)
        return 1
    finally:
        session.close()
    out = os.path.join(env.get("COSIM_OUT_DIR", "."), f"{NAME}.seen.json")
    with open(out, "w", encoding="utf-8") as fh:
        json.dump(record, fh)
    return 0


if __name__ == "__main__":
    sys.exit(main())
