"""Seeing a dead HELICS federate at once, not after HELICS's heartbeat.

HELICS notices a core that is gone through its broker's heartbeat: the broker pings a core after a tick with
no traffic and declares it lost at a later silent tick. The tick is at least 500 ms (``helics_broker`` raises a
shorter ``--tick`` to 0.5 s), and a core's own pings count as traffic, so a killed federate is lost 2-3 s after
its death, and a send to it that fails ("Connection reset by peer") is only logged.

The TCP core gives a sharper sign. Every core listens on a port of its own (the broker sends to it there); the
OS closes that port when the core's process ends, so a connection attempt to it is refused at once. A live
core accepts (or, when its host is overloaded, is slow to), so a refusal says that the process is gone and
never that it is slow. `CoreWatch` learns, once every federate is executing, which cores hold the federates
the bridge's time depends on and where they listen (HELICS queries: the root broker's ``federate_map``, each
core's ``address``); while a HELICS wait of the bridge lasts, it tries to connect to each of them
(`PROBE_AFTER_S` into the wait, then every `PROBE_EVERY_S`). A federate counts as dead when its core has
refused twice in a row and the bridge's own core (a local query, answered at once even with a time request
pending) has not seen it disconnect: a federate that ended normally has disconnected first, and its
disconnection reaches the bridge's core before the second probe. A core whose address is unknown or cannot be
reached is left to HELICS's heartbeat.
"""

from __future__ import annotations

import socket
from dataclasses import dataclass, field
from typing import Any

__all__ = ["PROBE_AFTER_S", "PROBE_EVERY_S", "CoreWatch", "WatchedCore", "refuses"]

PROBE_AFTER_S = 0.05  # a HELICS wait this long starts the probes (a grant on loopback takes ~1 ms)
PROBE_EVERY_S = 0.1  # then one probe of each watched core this often
CONNECT_TIMEOUT_S = 0.2  # a connection attempt that takes longer says nothing (a slow or remote host)
REFUSALS = 2  # refusals in a row that make a core dead


@dataclass
class WatchedCore:
    """A HELICS core holding federates the bridge depends on, and where it listens."""

    name: str
    host: str
    port: int
    federates: dict[int, str]  # HELICS federate id -> name
    refused: int = field(default=0)


def refuses(host: str, port: int, timeout: float = CONNECT_TIMEOUT_S) -> bool:
    """True if a TCP connection to ``host:port`` is refused (nothing listens there); False if it is accepted
    or the attempt says nothing (a timeout, an unreachable network)."""
    try:
        socket.create_connection((host, port), timeout).close()
    except ConnectionRefusedError:
        return True
    except OSError:
        return False
    return False


def _query(h: Any, core: Any, target: str, what: str) -> Any:
    q = h.helicsCreateQuery(target, what)
    try:
        return h.helicsQueryCoreExecute(q, core)
    finally:
        h.helicsQueryFree(q)


class CoreWatch:
    """The cores of the federates a HELICS federate depends on, probed for a process that is gone."""

    def __init__(self, cores: list[WatchedCore], own: str) -> None:
        self.cores = cores
        self.own = own  # the watching federate's HELICS name (its local queries' target)

    @classmethod
    def discover(cls, h: Any, hfed: Any) -> CoreWatch:
        """Ask HELICS (every federate executing, so every core there to answer) which cores hold the federates
        ``hfed`` depends on and where they listen. A core that does not say (no TCP address) is not watched."""
        core = h.helicsFederateGetCore(hfed)
        own = h.helicsFederateGetName(hfed)
        deps = {int(d) for d in _as_list(_query(h, core, own, "dependencies"))}
        fmap = _query(h, core, "root", "federate_map")
        cores = []
        for c in (fmap.get("cores", []) if isinstance(fmap, dict) else []):
            feds = {int(f["attributes"]["id"]): str(f["attributes"]["name"]) for f in c.get("federates", [])}
            if not deps & feds.keys():
                continue
            name = str(c["attributes"]["name"])
            host, _, port = str(_query(h, core, name, "address")).rpartition(":")
            if host and port.isdigit():
                cores.append(WatchedCore(name, host, int(port), {i: n for i, n in feds.items() if i in deps}))
        return cls(cores, own)

    def dead(self, h: Any, hfed: Any) -> tuple[WatchedCore, list[str]] | None:
        """Probe every watched core once; the first one found dead (refused `REFUSALS` times in a row) with
        the names of its federates that have not disconnected, or None."""
        for c in self.cores:
            c.refused = c.refused + 1 if refuses(c.host, c.port) else 0
            if c.refused < REFUSALS:
                continue
            left = self._not_disconnected(h, hfed, c)
            if left:
                return c, left
            c.refused = 0  # (its federates ended normally: the grant follows)
        return None

    def _not_disconnected(self, h: Any, hfed: Any, c: WatchedCore) -> list[str]:
        """The federates of ``c`` that the watching federate's core has not seen disconnect (a disconnected
        dependency's next time is HELICS's maximum time)."""
        state = _query(h, h.helicsFederateGetCore(hfed), self.own, "global_time_debugging")
        gone = {int(d["id"]) for d in (state.get("dependencies", []) if isinstance(state, dict) else [])
                if float(d.get("next", 0.0)) >= h.HELICS_TIME_MAXTIME or d.get("state") == "disconnected"}
        return [n for i, n in sorted(c.federates.items()) if i not in gone]


def _as_list(value: Any) -> list[Any]:
    return value if isinstance(value, list) else []
