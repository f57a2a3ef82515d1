"""How the processes of one local launch meet on the bus, and how long a large federation may take to join.

Two topologies:

- ``peer``: every process is a zenoh peer; each federate connects to the coordinator, learns the others by
  gossip and opens a direct link to each (a full mesh: n(n-1)/2 links). One hop per message, the fastest for
  small federations.
- ``router``: the launch starts a zenoh router (``cosim router``, zenoh-python in router mode) and every
  process joins it as a client: n links, two hops per message. A full mesh of 64 peers on 2 vCPUs opens
  ~2 000 links (~2 800 sockets, ~20 zenoh threads per process) in a few seconds right after the last
  federate joined, and the storm starves processes past their lease: one is then taken for dead
  (bench/RESULTS_faults.md, "128 federates"). Through a router the same start-up opens 64 links.

``auto`` (the default) picks the router from `ROUTER_FROM` participants on (coordinator excluded). Only
plain local launches switch: a scenario with a ``bus:`` section (logins, TLS, ACL are configured per
endpoint) or a launch with extra ``--connect`` endpoints keeps peer mode. ``COSIM_BUS_TOPOLOGY=peer|router``
forces one.

Start-up cost grows with the number of processes: each imports Python, numpy, pydantic and zenoh (≈ 0.3-0.5 s
of CPU), so on 2 vCPUs 128 federates take ≈ 30-60 s before the last one registers. The join bound
(`join_timeout_s`) therefore grows with the federation: ``max(60 s, scenario timeout) +
JOIN_S_PER_FEDERATE × participants``. A federate that dies meanwhile is still named at once: ``cosim run``
watches its children's exits (``federates.launch.runner``), whatever the bound.
"""

from __future__ import annotations

import os

from federates.engine.timing import SECOND
from federates.errors import ScenarioError
from federates.scenario import Scenario, participants

__all__ = ["ENV_TOPOLOGY", "JOIN_S_PER_FEDERATE", "ROUTER_FROM", "bus_topology", "join_timeout_s"]

ENV_TOPOLOGY = "COSIM_BUS_TOPOLOGY"
#: participants (federates + recorder) from which a local launch goes through a router
ROUTER_FROM = 32
#: seconds of join bound per participant, on top of max(60 s, the scenario's timeout): ≈ 2× the measured
#: start-up of one federate process on a loaded 2-vCPU machine
JOIN_S_PER_FEDERATE = 1.0


def bus_topology(scenario: Scenario, *, extra_connect: bool = False) -> str:
    """``"peer"`` or ``"router"`` for a local launch of ``scenario`` (see the module docstring)."""
    wanted = os.environ.get(ENV_TOPOLOGY, "auto").strip().lower() or "auto"
    if wanted not in ("auto", "peer", "router"):
        raise ScenarioError(f"{ENV_TOPOLOGY}={wanted!r}: use auto, peer or router")
    if wanted != "auto":
        return wanted
    if scenario.bus is not None or extra_connect:
        return "peer"
    return "router" if len(participants(scenario)) >= ROUTER_FROM else "peer"


def join_timeout_s(scenario: Scenario) -> float:
    """How long the coordinator waits for every participant to join (and a federate for the plan), in s."""
    return max(60.0, scenario.timeout / SECOND) + JOIN_S_PER_FEDERATE * len(participants(scenario))
