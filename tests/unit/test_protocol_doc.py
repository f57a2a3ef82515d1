"""docs/protocol.md is the code's protocol: its schemas equal `federates.engine.wire`'s, every JSON message the
engine sends fits them, and a registration of another protocol version is refused naming both versions."""

from __future__ import annotations

import re
import threading
from pathlib import Path
from typing import Any

import jsonschema
import orjson
from federation_threads import coordinate_threads

from federates.engine.coordinator import Coordinator
from federates.engine.federate import Federate
from federates.engine.messages import Scalar
from federates.engine.protocol import PROTOCOL_VERSION, alive_key, encode, frame_key, inbox_expr
from federates.engine.timing import MS
from federates.engine.transport import MemoryHub
from federates.engine.wire import MESSAGES, doc_schemas, schemas

DOC = Path(__file__).resolve().parents[2] / "docs" / "protocol.md"


def test_the_documents_schemas_are_the_codes() -> None:
    text = DOC.read_text(encoding="utf-8")
    assert doc_schemas(text) == schemas(), "regenerate: python -m federates.engine.wire --write docs/protocol.md"
    assert re.search(rf"^# The cosim wire protocol, version {PROTOCOL_VERSION}$", text, flags=re.M)
    for kind in MESSAGES:  # every kind is also placed in its direction in the prose
        assert f"`{kind}`" in text.split("<!-- schemas")[0], kind


def _capture(hub: MemoryHub) -> list[tuple[str, dict[str, Any]]]:
    seen: list[tuple[str, dict[str, Any]]] = []
    put = hub._put
    lock = threading.Lock()

    def spy(key: str, payload: bytes) -> None:
        if payload[:1] == b"{":  # (JSON: the recorder's binary batches are documented in prose)
            with lock:
                seen.append((key, orjson.loads(payload)))
        put(key, payload)

    hub._put = spy  # type: ignore[method-assign]
    return seen


def test_every_message_the_engine_sends_fits_its_schema() -> None:
    hub = MemoryHub()
    seen = _capture(hub)
    coord = Coordinator(run_id="r", transport=hub.transport(), expected=["a", "b"], stop_time=20 * MS)

    def a() -> None:
        with Federate("a", run_id="r", transport=hub.transport(), period=MS, timeout=10) as fed:
            out = fed.publish("x", Scalar, description="a value")
            ep = fed.endpoint("cmd", Scalar, targets=["b/inbox"])
            fed.enter_initializing_mode()
            out.publish(Scalar(value=-1.0))
            grant = fed.enter_executing_mode()
            while not grant.done:
                out.publish(Scalar(value=grant.time / MS))
                ep.send("b/inbox", Scalar(value=1.0))
                grant = fed.request_time(fed.time + MS)

    def b() -> None:
        with Federate("b", run_id="r", transport=hub.transport(), period=2 * MS, timeout=10) as fed:
            fed.subscribe("a/x", Scalar)
            fed.endpoint("inbox", Scalar)
            fed.enter_initializing_mode()
            fed.enter_executing_mode()
            while not fed.request_time(fed.time + 5 * MS, interruptible=True).done:
                pass

    outcome = coordinate_threads(coord, [a, b])
    assert outcome.ok, outcome.reason
    kinds = {msg["k"] for _, msg in seen}
    assert {"reg", "ready", "done", "plan", "go", "ack", "end", "f"} <= kinds, kinds
    all_schemas = schemas()
    for key, msg in seen:
        jsonschema.validate(msg, all_schemas[msg["k"]])  # raises naming the field
        assert msg["k"] != "f" or key.split("/")[3] == msg["src"]
    assert any(msg.get("m") for _, msg in seen if msg["k"] == "f")  # targeted messages were among them
    assert any(msg.get("fin") for _, msg in seen if msg["k"] == "f")


def test_a_registration_of_another_protocol_version_is_refused_naming_both() -> None:
    hub = MemoryHub()
    coord = Coordinator(run_id="r", transport=hub.transport(), expected=["old"], stop_time=MS, join_timeout=10)
    peer = hub.transport()
    inbox = peer.inbox(inbox_expr("r", "old"))
    peer.declare_token(alive_key("r", "old"))
    reg = {"k": "reg", "proto": PROTOCOL_VERSION + 1, "name": "old", "period": MS, "pubs": {}, "subs": []}
    peer.put(frame_key("r", "old", "_coord"), encode(reg))
    outcome = coord.run()
    assert not outcome.ok and outcome.federate == "old"
    assert f"version {PROTOCOL_VERSION + 1}" in outcome.reason and f"version {PROTOCOL_VERSION}" in outcome.reason
    got = inbox.recv(1.0)
    assert got is not None
    msg = orjson.loads(got[1])
    assert msg["k"] == "reject" and msg["reason"] == outcome.reason


def test_a_malformed_registration_is_refused_naming_the_field() -> None:
    hub = MemoryHub()
    coord = Coordinator(run_id="r", transport=hub.transport(), expected=["x"], stop_time=MS, join_timeout=10)
    peer = hub.transport()
    peer.inbox(inbox_expr("r", "x"))
    reg = {"k": "reg", "proto": PROTOCOL_VERSION, "name": "x", "period": 0, "pubs": {}, "subs": []}
    peer.put(frame_key("r", "x", "_coord"), encode(reg))
    outcome = coord.run()
    assert not outcome.ok and outcome.federate == "x"
    assert "malformed registration: period" in outcome.reason, outcome.reason
