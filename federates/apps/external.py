"""``kind: exec``: any program that speaks the wire protocol (docs/protocol.md) is a federate.

::

    probe:
      kind: exec
      period: 10ms
      params:
        command: ["{python}", probe.py, --gain, "2"]   # {python}: the interpreter running cosim
        env: {PROBE_LOG: probe.jsonl}                  # added to the environment
        cwd: .                                         # relative to the scenario's folder (the default)
        config: {gain: 2.0}                            # free-form, handed over as COSIM_CONFIG (JSON)

`cosim run` starts it like any federate (``cosim federate NAME`` replaces itself with the command, so the
process is the one the launcher supervises: same pid, same stderr capture, the same bound on a death or a
stall, which the coordinator sees through the program's liveliness token). The program learns its place in
the run from environment variables (`federates.launch.external.exec_env`):

- ``COSIM_RUN_ID``, ``COSIM_FEDERATE`` (its name), ``COSIM_PROTOCOL_VERSION``;
- ``COSIM_MODE`` (zenoh ``peer`` or ``client``), ``COSIM_CONNECT`` and ``COSIM_LISTEN`` (comma-separated zenoh
  endpoints to connect to and listen on);
- ``COSIM_PERIOD_NS``, ``COSIM_OFFSET_NS``, ``COSIM_SAME_TIME`` (``0``/``1``): what it should register with;
  ``COSIM_TIMEOUT_S``: how long it may wait for anyone; ``COSIM_OUT_DIR``: the run's output folder;
- ``COSIM_CONFIG``: the scenario's ``params.config`` as JSON;
- with bus security, zenoh's user and password as ``COSIM_ZENOH_USER`` / ``COSIM_ZENOH_PASSWORD`` (its login
  is its federate name) and TLS files as ``COSIM_ZENOH_TLS_CA`` / ``_CERT`` / ``_KEY``.

The app itself never runs in-process: its `setup` says so.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any, ClassVar

from pydantic import BaseModel, ConfigDict, Field

from federates.apps.base import App
from federates.engine.federate import Federate
from federates.errors import SimulationError

__all__ = ["PYTHON", "Exec", "ExecParams"]

#: a command item replaced by the Python interpreter that runs cosim (so a Python script needs no PATH)
PYTHON = "{python}"


class ExecParams(BaseModel):
    model_config = ConfigDict(extra="forbid")

    command: list[str] = Field(min_length=1, description="the program and its arguments; '{python}' is the "
                               "interpreter running cosim; a relative program path is relative to cwd")
    env: dict[str, str] = Field(default_factory=dict, description="environment variables added for the program")
    cwd: str = Field(".", description="working folder; relative to the scenario file's folder")
    config: dict[str, Any] = Field(default_factory=dict, description="free-form settings, given as COSIM_CONFIG")


class Exec(App):
    """Any program that speaks the wire protocol (docs/protocol.md): params.command, env, cwd, config."""

    Params = ExecParams
    io_note: ClassVar[str] = ("inputs and outputs: what its program declares when it joins the run (docs/protocol.md); "
                              "the scenario names none")

    @classmethod
    def check(cls, name: str, params: Any, scenario: Any) -> list[str]:
        p: ExecParams = params
        cwd = Path(p.cwd)
        if not cwd.is_dir():
            return [f"params.cwd: {cwd} is not a folder (give it relative to the scenario's folder)"]
        program = p.command[0]
        if program == PYTHON:
            return []
        if os.sep in program or (os.altsep and os.altsep in program):
            path = cwd / program
            if not (path.is_file() and os.access(path, os.X_OK)):
                return [f"params.command: {path} is not an executable file (chmod +x it, or start it with "
                        f"'{PYTHON}' or its interpreter)"]
            return []
        if shutil.which(program) is None:
            return [f"params.command: {program!r} is not on PATH; give its path (relative to cwd) or install it"]
        return []

    def setup(self, fed: Federate) -> None:
        raise SimulationError(f"{self.name}: a kind 'exec' federate runs its command as its own process "
                              "(cosim run, or cosim federate NAME); it has no in-process app")
