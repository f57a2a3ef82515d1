"""The registry of federate kinds: a scenario's ``kind`` names the app that runs a federate.

A kind is one of

- a built-in name (``grid``, ``dac``, ``toy.area``, ...; `kind_names`), imported lazily by ``module:Class``
  string, so a DAC agent process never imports the grid solver and this registry imports no app;
- a name an installed package declares in the ``cosim.kinds`` entry-point group
  (``[project.entry-points."cosim.kinds"] mymodel = "mypkg.federate:MyModel"``);
- a name given to `register_kind` in the same process;
- ``module:Class`` itself (``kind: mymodel:Battery``), imported from the scenario file's folder (added by
  `add_search_path` when a scenario is read, and passed to every process of the run) or from ``PYTHONPATH``.

The class must derive from `federates.App` (checked by what it has: Params, setup, step). `KindError` says
which module failed to import and why.
"""

from __future__ import annotations

import importlib
import os
import sys
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

from federates.errors import ScenarioError

__all__ = ["ENTRY_POINT_GROUP", "KindError", "add_search_path", "find_file", "get_kind", "kind_names",
           "register_kind", "search_paths"]

ENTRY_POINT_GROUP = "cosim.kinds"

_KINDS: dict[str, str] = {
    "toy.area": "federates.apps.toy:Area",
    "toy.counter": "federates.apps.toy:Counter",
    "recorder": "federates.apps.recorder:Recorder",
    "grid": "federates.apps.grid_app:GridApp",
    "bench.hub": "federates.apps.bench:Hub",
    "bench.agent": "federates.apps.bench:Agent",
    "dac": "federates.apps.dac_agent:DacAgent",
    "secondary": "federates.apps.secondary:Secondary",
    "attacker": "federates.apps.attacker:Attacker",
    "toy.plant": "federates.apps.plant:Plant",
    "replay.source": "federates.apps.replay_source:ReplaySource",
    "exec": "federates.apps.external:Exec",
    "fmu": "federates.apps.fmu:Fmu",
    "helics": "federates.apps.helics_bridge:HelicsBridge",
    "player": "federates.apps.player:Player",
}
_SEARCH: list[str] = []


class KindError(KeyError):
    """A kind that names no app, or whose module cannot be imported; the message says how to fix it."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else "unknown kind"


def register_kind(name: str, target: str) -> None:
    """Register ``module:Class`` as a federate kind in this process (other processes of a run do not see it:
    for `cosim run` give ``kind: module:Class`` or declare a ``cosim.kinds`` entry point)."""
    _KINDS[name] = target


def add_search_path(folder: str | Path) -> None:
    """Make ``module:Class`` kinds importable from ``folder`` (a scenario file's folder) in this process and in
    the processes a launch starts (`search_paths`)."""
    path = str(Path(folder).resolve())
    if path not in _SEARCH:
        _SEARCH.append(path)
    if path not in sys.path:
        sys.path.insert(0, path)


def search_paths() -> list[str]:
    """The folders `add_search_path` added, in order (for the ``PYTHONPATH`` of a run's processes)."""
    return list(_SEARCH)


def find_file(path: str, what: str) -> Path:
    """The file ``path`` names (``what`` it is, for the message): absolute, or relative to a scenario's folder
    (the folders scenarios were read from, the latest first, then ``PYTHONPATH``, where `cosim run` passes them
    to its processes, then the current folder). `ScenarioError` saying where it looked when there is none."""
    p = Path(path)
    if p.is_absolute():
        if p.is_file():
            return p
        raise ScenarioError(f"{what} {path} does not exist")
    folders = [*reversed(search_paths()), *filter(None, os.environ.get("PYTHONPATH", "").split(os.pathsep)),
               os.getcwd()]
    for folder in dict.fromkeys(folders):
        if (Path(folder) / p).is_file():
            return Path(folder) / p
    looked = ", ".join(dict.fromkeys(folders))
    raise ScenarioError(f"{what} {path} not found beside the scenario (looked in {looked}); give its path relative "
                        "to the scenario file")


def _entry_points() -> dict[str, str]:
    return {ep.name: ep.value for ep in entry_points(group=ENTRY_POINT_GROUP)}


def kind_names() -> list[str]:
    """Built-in, installed (entry points) and registered kinds; ``module:Class`` kinds are not listed."""
    return sorted({**_entry_points(), **_KINDS})


def _target(name: str) -> str:
    if name in _KINDS:
        return _KINDS[name]
    eps = _entry_points()
    if name in eps:
        return eps[name]
    if ":" in name:
        return name
    raise KindError(f"unknown kind {name!r}; known kinds: {', '.join(kind_names())}; or give your own app as "
                    "module:Class (importable from the scenario's folder or PYTHONPATH)")


def get_kind(name: str) -> Any:
    """The app class of kind ``name``; `KindError` (a `KeyError`) with the reason when there is none."""
    target = _target(name)
    module, _, cls = target.partition(":")
    if not module or not cls:
        raise KindError(f"kind {name!r}: write module:Class, e.g. mymodel:Battery")
    try:
        mod = importlib.import_module(module)
    except Exception as exc:  # the user's module may fail in any way while importing
        where = ", ".join(search_paths()) or "the current folder"
        raise KindError(f"kind {name!r}: cannot import module {module!r} ({type(exc).__name__}: {exc}); it must "
                        f"be importable from the scenario's folder ({where}) or PYTHONPATH") from exc
    app = getattr(mod, cls, None)
    if app is None:
        raise KindError(f"kind {name!r}: module {module!r} ({getattr(mod, '__file__', '?')}) has no {cls!r}")
    # (an App by what it has: this room lies below federates.apps and does not import it)
    if not (isinstance(app, type) and hasattr(app, "Params") and callable(getattr(app, "setup", None))
            and callable(getattr(app, "step", None))):
        raise KindError(f"kind {name!r}: {module}.{cls} is not a federates.App subclass (it needs Params, setup "
                        "and step)")
    return app
