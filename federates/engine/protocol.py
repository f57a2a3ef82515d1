"""Wire protocol: key layout and the JSON control/frame messages (pure).

Key space, all under ``cosim/<run-id>/``:

- ``f/<src>/<dst>`` — everything addressed to ``dst`` (a federate, ``_coord`` for the coordinator). A
  federate's only subscription is ``f/*/<self>``: one ordered FIFO inbox per process.
- ``alive/<name>`` — liveliness tokens (the coordinator is ``alive/_coord``).

A *frame* is what a federate sends to one subscriber when it finishes a step: the values of that step the
subscriber asked for, targeted messages for it, and a *promise* (``next``): none of the sender's future
values will carry a timestamp below it. Frames of one sender to one receiver are numbered; a gap is a loud
``TransportError``. The recorder receives every publication in batched frames.
"""

from __future__ import annotations

import re
from typing import Any, NamedTuple

import orjson

from federates.errors import TransportError

__all__ = [
    "COORD",
    "MAX_WIRE_BYTES",
    "PROTOCOL_VERSION",
    "Frame",
    "alive_key",
    "decode",
    "encode",
    "frame_key",
    "inbox_expr",
    "valid_name",
]

COORD = "_coord"
#: the version of this protocol (docs/protocol.md), sent in every registration; the coordinator refuses others
PROTOCOL_VERSION = 1
MAX_WIRE_BYTES = 16 * 1024 * 1024
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$")
_PUB = re.compile(r"^[A-Za-z0-9_.\-]+(/[A-Za-z0-9_.\-]+)*$")


def valid_name(name: str) -> bool:
    """Federate names are single key chunks: letters, digits, ``_ . -``; not starting with ``_``."""
    return bool(_NAME.match(name))


def valid_pub_name(name: str) -> bool:
    return bool(_PUB.match(name)) and len(name) <= 200


def valid_message_item(item: Any) -> bool:
    """A targeted message inside a frame is ``[endpoint, "<federate>/<endpoint>", value]``."""
    return isinstance(item, list) and len(item) == 3 and isinstance(item[0], str) and isinstance(item[1], str)


def frame_key(run_id: str, src: str, dst: str) -> str:
    return f"cosim/{run_id}/f/{src}/{dst}"


def inbox_expr(run_id: str, name: str) -> str:
    return f"cosim/{run_id}/f/*/{name}"


def alive_key(run_id: str, name: str) -> str:
    return f"cosim/{run_id}/alive/{name}"


def encode(msg: dict[str, Any]) -> bytes:
    return orjson.dumps(msg)


def decode(payload: bytes, key: str) -> dict[str, Any]:
    """Decode a wire message; anything malformed raises ``TransportError`` naming the key."""
    if len(payload) > MAX_WIRE_BYTES:
        raise TransportError(f"message on {key} is {len(payload)} bytes (limit {MAX_WIRE_BYTES})")
    try:
        msg = orjson.loads(payload)
    except orjson.JSONDecodeError as exc:
        raise TransportError(f"undecodable message on {key}: {exc}") from exc
    if not isinstance(msg, dict) or not isinstance(msg.get("k"), str):
        raise TransportError(f"message on {key} is not a cosim message object")
    return msg


_tuple_new = tuple.__new__


class Frame(NamedTuple):
    """A decoded frame (see module docstring). A named tuple: one is built per received message."""

    src: str
    seq: int
    t: int
    next: int
    values: dict[str, Any]
    messages: list[list[Any]]
    final: bool

    @staticmethod
    def parse(msg: dict[str, Any], key: str) -> Frame:
        try:
            src, seq, t, nxt = msg["src"], msg["seq"], msg["t"], msg["next"]
        except KeyError as exc:
            raise TransportError(f"frame on {key} lacks field {exc}") from exc
        values = msg.get("v") or {}
        messages = msg.get("m") or []
        final = msg.get("fin") is True
        if not (
            type(src) is str
            and type(seq) is int
            and type(t) is int
            and type(nxt) is int
            and type(values) is dict
            and type(messages) is list
            and (not messages or all(valid_message_item(m) for m in messages))
        ):
            raise TransportError(f"frame on {key} has fields of the wrong type")
        if nxt < t:
            raise TransportError(f"frame on {key} promises next={nxt} before its own time {t}")
        return _tuple_new(Frame, (src, seq, t, nxt, values, messages, final))  # (Frame(...) without its __new__)
