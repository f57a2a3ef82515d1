"""How the processes of one local launch meet on the bus, and how long a large federation may take to join.

Two topologies:

- ``peer``: every process is a zenoh peer; each federate connects to the coordinator, learns the others by
  gossip and opens a direct link to each (a full mesh: n(n-1)/2 links). One hop per message, the fastest for
  small federations.
- ``router``: the launch starts a zenoh router (``cosim router``, zenoh-python in router mode) and every
  process joins it as a client: n links, two hops per message. A full mesh of 64 peers on 2 vCPUs opens
  ~2 000 links (~2 800 sockets, ~20 zenoh threads per process) in a few seconds right after the last
  federate joined, and the storm starves processes past their lease: one is then taken for dead
  (bench/RESULTS_faults.md, "Large federations"). Through a router the same start-up opens 64 links.

``auto`` (the default) picks the router from `ROUTER_FROM` participants on (coordinator excluded). Only
plain local launches switch: a scenario with a ``bus:`` section (logins, TLS, ACL are configured per
endpoint) or a launch with extra ``--connect`` endpoints keeps peer mode. ``COSIM_BUS_TOPOLOGY=peer|router``
forces one.

Start-up cost grows with the number of processes: each imports Python, numpy, pydantic and zenoh (≈ 0.3-0.5 s
of CPU), so on 2 vCPUs 128 federates take ≈ 30-60 s before the last one registers. The join bound
(`join_timeout_s`) therefore grows with the federation: ``max(60 s, scenario timeout) +
JOIN_S_PER_FEDERATE × participants``. A federate that dies meanwhile is still named at once: ``cosim run``
watches its children's exits (``federates.launch.runner``), whatever the bound.

The transport lease (how long a silent link lives before its process is taken for dead) also grows with the
launch: ``max(1.5 s, LEASE_S_PER_PROCESS × processes per CPU)`` (`lease_ms`; processes = participants,
coordinator and router). On 2 vCPUs 128 federates are 65 processes per CPU, ~2 600 threads; a process then
waits seconds for the CPU, and with the 1.5 s lease a live one was taken for dead (bench/RESULTS_faults.md,
"Large federations"). The lease bounds only a stall the launcher cannot see (a starved process, or one on
another host): a process that dies closes its links and its liveliness token vanishes at once, and
``cosim run`` sees its exit, so a death is named as fast whatever the lease; a stopped process of the launch
is found in its state (``federates.launch.runner``). A launch of up to 10 processes per CPU keeps 1.5 s.
``COSIM_ZENOH_LEASE_MS`` set by the user is kept.
"""

from __future__ import annotations

import os

from federates.engine.timing import SECOND
from federates.errors import ScenarioError
from federates.scenario import Scenario, participants

__all__ = ["ENV_TOPOLOGY", "JOIN_S_PER_FEDERATE", "LEASE_S_PER_PROCESS", "ROUTER_FROM", "bus_topology",
           "join_timeout_s", "lease_ms"]

ENV_TOPOLOGY = "COSIM_BUS_TOPOLOGY"
#: participants (federates + recorder) from which a local launch goes through a router
ROUTER_FROM = 32
#: seconds of join bound per participant, on top of max(60 s, the scenario's timeout): ≈ 2× the measured
#: start-up of one federate process on a loaded 2-vCPU machine
JOIN_S_PER_FEDERATE = 1.0
#: seconds of lease per process per CPU, from 10 processes per CPU on (see the module docstring)
LEASE_S_PER_PROCESS = 0.15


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


def lease_ms(scenario: Scenario, topology: str, cpus: int | None = None) -> int:
    """The transport lease of a local launch of ``scenario`` in ``topology`` on ``cpus`` CPUs (default: those
    this process may run on), in ms; at least `LEASE_MS` (see the module docstring)."""
    from federates.bus.zenoh_transport import LEASE_MS

    if cpus is None:
        try:
            cpus = len(os.sched_getaffinity(0))
        except (AttributeError, OSError):
            cpus = os.cpu_count() or 1
    processes = len(participants(scenario)) + 1 + (topology == "router")
    return max(LEASE_MS, round(1000 * LEASE_S_PER_PROCESS * processes / max(1, cpus)))
