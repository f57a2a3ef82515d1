"""`federates.apps.helics_watch`: a refused port is a dead core, a listening one is not; the cores watched are
those of the federates the bridge depends on; a federate that disconnected is not called dead. HELICS is
replaced by its query answers (the real processes are in tests/integration/test_helics_bridge.py)."""

from __future__ import annotations

import socket
from typing import Any

from federates.apps.helics_watch import REFUSALS, CoreWatch, WatchedCore, refuses

MAXTIME = 9223372036.854774


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])  # (closed on leaving: nothing listens there)


class FakeHelics:
    """The helics calls `CoreWatch` makes, answering queries from a table (target, query) -> answer."""

    HELICS_TIME_MAXTIME = MAXTIME

    def __init__(self, answers: dict[tuple[str, str], Any]) -> None:
        self.answers = answers
        self.asked: list[tuple[str, str]] = []

    def helicsFederateGetCore(self, fed: Any) -> str:
        return "own_core"

    def helicsFederateGetName(self, fed: Any) -> str:
        return "bridge"

    def helicsCreateQuery(self, target: str, what: str) -> tuple[str, str]:
        return target, what

    def helicsQueryCoreExecute(self, q: tuple[str, str], core: Any) -> Any:
        self.asked.append(q)
        return self.answers[q]

    def helicsQueryFree(self, q: Any) -> None:
        pass


def _fmap(port: int) -> dict[tuple[str, str], Any]:
    return {
        ("bridge", "dependencies"): ["131073"],
        ("root", "federate_map"): {"cores": [
            {"attributes": {"id": 1879048192, "name": "own_core"},
             "federates": [{"attributes": {"id": 131072, "name": "bridge"}}]},
            {"attributes": {"id": 1879048193, "name": "peer_core"},
             "federates": [{"attributes": {"id": 131073, "name": "peer"}}]},
            {"attributes": {"id": 1879048194, "name": "other_core"},  # (nobody the bridge depends on)
             "federates": [{"attributes": {"id": 131074, "name": "logger"}}]},
        ]},
        ("peer_core", "address"): f"127.0.0.1:{port}",
        ("bridge", "global_time_debugging"): {
            "dependencies": [{"id": 131073, "next": 0.31, "state": "time requested"}]},
    }


def test_a_refused_port_refuses_and_a_listening_one_does_not() -> None:
    assert refuses("127.0.0.1", _closed_port())
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen()
        assert not refuses("127.0.0.1", server.getsockname()[1])


def test_discover_watches_the_cores_of_the_federates_depended_on() -> None:
    h = FakeHelics(_fmap(4242))
    watch = CoreWatch.discover(h, object())
    assert [(c.name, c.host, c.port, c.federates) for c in watch.cores] == [
        ("peer_core", "127.0.0.1", 4242, {131073: "peer"})]
    assert ("other_core", "address") not in h.asked


def test_a_core_without_a_tcp_address_is_not_watched() -> None:
    answers = _fmap(4242)
    answers[("peer_core", "address")] = {"error": {"code": 400, "message": "unrecognized query"}}
    assert CoreWatch.discover(FakeHelics(answers), object()).cores == []


def test_a_core_that_refuses_twice_in_a_row_is_dead_naming_its_federates() -> None:
    port = _closed_port()
    h = FakeHelics(_fmap(port))
    watch = CoreWatch.discover(h, object())
    for _ in range(REFUSALS - 1):
        assert watch.dead(h, object()) is None  # (one refusal is not enough)
    found = watch.dead(h, object())
    assert found is not None
    core, names = found
    assert (core.name, core.port, names) == ("peer_core", port, ["peer"])


def test_a_listening_core_is_alive_and_resets_the_count() -> None:
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen()
        h = FakeHelics(_fmap(server.getsockname()[1]))
        watch = CoreWatch.discover(h, object())
        watch.cores[0].refused = REFUSALS - 1
        assert watch.dead(h, object()) is None
        assert watch.cores[0].refused == 0


def test_a_federate_that_disconnected_is_not_dead() -> None:
    answers = _fmap(_closed_port())
    answers[("bridge", "global_time_debugging")] = {"dependencies": [{"id": 131073, "next": MAXTIME + 2e-6,
                                                                      "state": "granted"}]}
    h = FakeHelics(answers)
    watch = CoreWatch([WatchedCore("peer_core", "127.0.0.1", int(answers[("peer_core", "address")].rsplit(":")[1]),
                                   {131073: "peer"})], "bridge")
    for _ in range(3 * REFUSALS):
        assert watch.dead(h, object()) is None  # (its port is closed because it ended: the grant follows)
