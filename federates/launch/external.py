"""Start a ``kind: exec`` federate (`federates.apps.external`): its environment, then its program in place of
this process.

``cosim federate NAME`` of an exec federate replaces itself (``os.execvpe``) with the scenario's command, so
the process `cosim run` started and supervises is the program itself: its exit code, its stderr and its
liveliness token are the federate's, and a death or a stall is named within the usual bound like any other.
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from federates.apps.external import PYTHON, ExecParams
from federates.engine.protocol import PROTOCOL_VERSION
from federates.engine.timing import SECOND
from federates.errors import ScenarioError

__all__ = ["exec_env", "exec_federate"]


def exec_env(
    name: str,
    run_id: str,
    spec: Any,
    params: ExecParams,
    *,
    timeout_ns: int,
    mode: str,
    connect: Sequence[str],
    listen: Sequence[str],
    out_dir: Path,
    environ: Mapping[str, str] | None = None,
) -> dict[str, str]:
    """The program's environment: this process's (bus logins included), the ``COSIM_*`` connection variables
    (`federates.apps.external` lists them), then the scenario's ``params.env``."""
    env = dict(os.environ if environ is None else environ)
    env.update({
        "COSIM_RUN_ID": run_id,
        "COSIM_FEDERATE": name,
        "COSIM_PROTOCOL_VERSION": str(PROTOCOL_VERSION),
        "COSIM_MODE": mode,
        "COSIM_CONNECT": ",".join(connect),
        "COSIM_LISTEN": ",".join(listen) if mode != "client" else "",
        "COSIM_PERIOD_NS": str(spec.period),
        "COSIM_OFFSET_NS": str(spec.offset),
        "COSIM_SAME_TIME": "1" if spec.same_time else "0",
        "COSIM_TIMEOUT_S": f"{timeout_ns / SECOND:g}",
        "COSIM_OUT_DIR": str(out_dir.resolve()),
        "COSIM_CONFIG": json.dumps(params.config),
    })  # fmt: skip
    env.update(params.env)
    return env


def command_line(params: ExecParams) -> list[str]:
    """The command with ``{python}`` replaced by this interpreter."""
    return [sys.executable if part == PYTHON else part for part in params.command]


def exec_federate(name: str, run_id: str, spec: Any, params: ExecParams, **kw: Any) -> int:
    """Replace this process with the federate's program; returns (127) only if it cannot be started."""
    env = exec_env(name, run_id, spec, params, **kw)
    argv = command_line(params)
    try:
        os.chdir(params.cwd)
        sys.stdout.flush()
        sys.stderr.flush()
        os.execvpe(argv[0], argv, env)
    except OSError as exc:
        raise ScenarioError(f"federate {name}: cannot start {argv[0]!r} in {params.cwd} ({exc}); check "
                            f"federates.{name}.params.command and cwd") from exc
    return 127  # pragma: no cover - execvpe does not return
