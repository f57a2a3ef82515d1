"""The base class every federate app derives from, and the loop that drives one."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from pydantic import BaseModel, ConfigDict

from federates.engine.federate import Federate, Grant

if TYPE_CHECKING:
    from federates.scenario import FederateSpec, Scenario

__all__ = ["App", "NoParams", "run_app"]


class NoParams(BaseModel):
    model_config = ConfigDict(extra="forbid")


class App:
    """Override ``setup`` (declare I/O), ``initialize`` (initial values) and ``step`` (one grant)."""

    Params: ClassVar[type[BaseModel]] = NoParams
    role: ClassVar[str] = "federate"
    #: parameters with which ``cosim kinds KIND`` shows the inputs and outputs ``setup`` declares (the required
    #: ones at least; the defaults give the rest), `federates.launch.describe`
    example_params: ClassVar[dict[str, Any]] = {}
    #: where the inputs and outputs come from, for a kind whose ``setup`` cannot show them from parameters alone
    #: (they come from a file or another program); ``cosim kinds KIND`` prints it instead
    io_note: ClassVar[str] = ""

    def __init__(self, name: str, params: Any, scenario: Scenario, spec: FederateSpec, out_dir: Path) -> None:
        self.name, self.params, self.scenario, self.spec, self.out_dir = name, params, scenario, spec, out_dir

    @classmethod
    def check(cls, name: str, params: Any, scenario: Scenario) -> list[str]:
        """Cross-field checks against the whole scenario; return problems (with fixes) instead of raising."""
        return []

    def setup(self, fed: Federate) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def initialize(self, fed: Federate) -> None:
        """Publish initial values (visible to everyone at time 0)."""

    def step(self, fed: Federate, grant: Grant) -> None:
        """React to one grant: read inputs, compute, publish."""

    def next_request(self, fed: Federate) -> tuple[int, bool]:
        """The next time to request and whether it is interruptible (default: the next grid step)."""
        return fed.time + fed.grid.period, False

    def finish(self, fed: Federate, ok: bool) -> None:
        """Called once at the end (also after a failure, with ok=False)."""


def run_app(app: App, fed: Federate, on_executing: Callable[[], None] | None = None) -> None:
    """Drive an app through the whole lifecycle on an open federate.

    ``on_executing`` runs once the federation has started, before the first step (`cosim federate` moves an
    ``own_core`` federate's main thread there, after zenoh has started the threads of every connection).
    """
    if getattr(app, "custom_loop", False):
        # (such an app calls ``on_executing`` itself once it has joined: a recorder that joined from the idle
        # class beside CPU-bound work could take longer than the others wait for the plan)
        app.run(fed, on_executing)  # type: ignore[attr-defined]
        return
    ok = False
    try:
        app.setup(fed)
        fed.enter_initializing_mode()
        app.initialize(fed)
        grant = fed.enter_executing_mode()
        if on_executing is not None:
            on_executing()
        app.step(fed, grant)
        while True:
            t, interruptible = app.next_request(fed)
            grant = fed.request_time(t, interruptible=interruptible)
            if grant.done:
                break
            app.step(fed, grant)
        ok = True
    finally:
        app.finish(fed, ok)
