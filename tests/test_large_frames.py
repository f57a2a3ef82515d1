"""Large publications: a recorder batch over the bus's message limit goes in parts, and a single step over it
fails loudly, naming the federate.

The bus drops a message over `federates.protocol.MAX_WIRE_BYTES` (16 MiB), and a batch for the recorder is bounded
by frames (256) and time (50 ms), not bytes: 256 steps of a 100 kB publication are 25 MB. Before
`BatchWriter.encode_parts` such a batch was dropped by the recorder, which then failed on the gap or, for a
sender's last batch, waited out its timeout. In-memory bus (``federates.transport.MemoryHub``), federates in
threads; the checks are the federates' own, so they are the same over zenoh.
"""

from __future__ import annotations

from typing import Any

import pytest
from federation_threads import coordinate_threads
from pydantic import BaseModel

import federates.federate as fmod
from federates.coordinator import Coordinator
from federates.federate import Federate
from federates.timing import MS
from federates.transport import MemoryHub

RUN = "big"


class Pad(BaseModel):
    text: str


def _run(pad_bytes: int, steps: int, *, subscriber: bool = False) -> tuple[list[tuple[str, int, int]], list[str], Any]:
    """Federate ``a`` publishes ``pad_bytes`` of text every 1 ms step; ``b`` (optional) subscribes to it;
    recorder ``rec``. Returns (src, t, bytes of its records) per recorded frame, the errors, the outcome."""
    hub = MemoryHub()
    recorded: list[tuple[str, int, int]] = []
    errors: list[str] = []

    def publisher() -> None:
        try:
            with Federate("a", run_id=RUN, transport=hub.transport(), timeout=5) as fed:
                pub = fed.publish("pad", Pad)
                fed.enter_initializing_mode()
                grant = fed.enter_executing_mode()
                while not grant.done:
                    pub.publish(Pad(text="x" * pad_bytes))
                    grant = fed.request_time(grant.time + MS)
        except BaseException as exc:
            errors.append(f"a: {exc}")

    def listener() -> None:
        try:
            with Federate("b", run_id=RUN, transport=hub.transport(), timeout=5) as fed:
                fed.subscribe("a/pad", Pad)
                fed.enter_initializing_mode()
                grant = fed.enter_executing_mode()
                while not grant.done:
                    grant = fed.request_time(grant.time + MS)
        except BaseException as exc:
            errors.append(f"b: {exc}")

    def recorder() -> None:
        try:
            with Federate("rec", run_id=RUN, transport=hub.transport(), timeout=5, role="recorder") as fed:
                fed.enter_initializing_mode()
                recorded.extend((src, fr.t, sum(len(d) for _, d in fr.records())) for src, fr in fed.records())
        except BaseException as exc:
            errors.append(f"rec: {exc}")

    names = ["a", "b", "rec"] if subscriber else ["a", "rec"]
    bodies = [publisher, recorder] + ([listener] if subscriber else [])
    coord = Coordinator(run_id=RUN, transport=hub.transport(), expected=names, stop_time=(steps - 1) * MS)
    outcome = coordinate_threads(coord, bodies)
    return recorded, errors, outcome


def test_a_batch_over_the_bus_limit_reaches_the_recorder_in_parts(monkeypatch: pytest.MonkeyPatch) -> None:
    # every frame in the sender's last batch (no time-based flush): 20 frames of 1 MB, 20 MB in all
    monkeypatch.setattr(fmod, "RECORDER_BATCH_SECONDS", 1e9)
    recorded, errors, outcome = _run(1_000_000, 20)
    assert not errors and outcome.ok, (errors, outcome.reason)
    assert [t for _, t, _ in recorded] == [-1, *range(0, 20 * MS, MS)]  # the init frame and every step, once
    assert all(size > 1_000_000 for _, t, size in recorded if t >= 0)  # each step's 1 MB text, whole


@pytest.mark.parametrize("subscriber", [False, True])
def test_a_step_over_the_bus_limit_fails_naming_the_federate(monkeypatch: pytest.MonkeyPatch, subscriber: bool) -> None:
    monkeypatch.setattr(fmod, "MAX_WIRE_BYTES", 100_000)
    _, errors, outcome = _run(200_000, 5, subscriber=subscriber)
    assert not outcome.ok and outcome.federate == "a", outcome
    mine = [e for e in errors if e.startswith("a: ")]
    assert mine and "over the bus's limit of 100000 bytes per message; publish less per step" in mine[0], errors
    assert ("its frame to b" in mine[0]) == subscriber, mine
