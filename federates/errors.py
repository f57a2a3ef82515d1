"""The cosim exception hierarchy.

::

    CosimError                  everything cosim raises on purpose
    ├── ScenarioError           bad input found before the run starts (scenario file, CLI, parameters)
    ├── SimulationError         something went wrong while the run executes
    │   ├── FederateFailed      a federate died, stalled, raised or was aborted (names it)
    │   └── TimeoutError_       a bounded wait ran out (names what was awaited)
    └── TransportError          the bus (zenoh) failed or delivered something undecodable

The CLI maps every ``CosimError`` to one clear line and a non-zero exit; ``ScenarioError`` exits with code 2.
"""

from __future__ import annotations

__all__ = [
    "CosimError",
    "FederateFailed",
    "ScenarioError",
    "SimulationError",
    "TransportError",
    "WaitTimeout",
]


class CosimError(Exception):
    """Base of every error cosim raises on purpose."""


class ScenarioError(CosimError):
    """Invalid input detected before the run: lists every problem and how to fix it."""

    def __init__(self, problems: list[str] | str, *, source: str | None = None) -> None:
        self.problems = [problems] if isinstance(problems, str) else list(problems)
        self.source = source
        head = f"{source}: " if source else ""
        if len(self.problems) == 1:
            msg = head + self.problems[0]
        else:
            msg = head + f"{len(self.problems)} problems:\n" + "\n".join(f"  - {p}" for p in self.problems)
        super().__init__(msg)


class SimulationError(CosimError):
    """The run failed while executing."""


class FederateFailed(SimulationError):
    """A named federate died, stalled, raised, or the run was aborted because of it."""

    def __init__(self, federate: str, reason: str) -> None:
        self.federate = federate
        self.reason = reason
        super().__init__(f"federate '{federate}' failed: {reason}")


class WaitTimeout(SimulationError):
    """A bounded wait expired; the message says what was awaited and from whom."""


class TransportError(CosimError):
    """The message bus failed, or a wire message could not be decoded."""
