"""``cosim router``: a zenoh router run from Python, for runs whose federates sit on several hosts.

zenoh-python opens a session in ``router`` mode (no separate ``zenohd`` binary: none is on PyPI or Debian).
Federates and the coordinator join it with ``--mode client --connect tcp/ROUTER:7447``; the router relays
every message, so hosts need to reach only the router. With the scenario's ``bus:`` security (or the
``COSIM_ZENOH_*`` variables) it admits only known users over TLS and, with ``acl``, enforces per-federate
access control for one run (``federates.bus.security.acl_config``).

It prints one line ``router listening on ...`` when ready and runs until SIGINT/SIGTERM, then closes its
session explicitly (an open zenoh session can keep a Python process from exiting).
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from pathlib import Path

from federates.bus.security import ENV_ACL, ENV_USERS_FILE, acl_config, bus_env, read_users
from federates.errors import ScenarioError

__all__ = ["prepare_router", "run_router"]


def prepare_router(
    listen: list[str], connect: list[str], scenario_path: Path | None, run_id: str | None
) -> tuple[object, str]:
    """Validate everything and build the router's ``ZenohConfig``; returns it and a description."""
    from federates.bus.zenoh_transport import ZenohConfig
    from federates.engine.protocol import valid_name

    extra: dict[str, object] = {}
    what = "plain router"
    if scenario_path is not None:
        from federates.scenario import load_scenario, participants

        sc, _ = load_scenario(scenario_path, deep=False)
        os.environ.update(bus_env(sc.bus, user="router", login=False))
        acl = os.environ.get(ENV_ACL, "") not in ("", "0")
        if acl:
            if not run_id or not valid_name(run_id):
                raise ScenarioError("access control is per run: pass --run-id ID (letters, digits, '_', '.', '-')")
            users_file = os.environ.get(ENV_USERS_FILE)
            if not users_file:
                raise ScenarioError("bus.acl needs bus.users_file (or COSIM_ZENOH_USERS_FILE): ACL subjects are users")
            extra["access_control"] = acl_config(participants(sc), run_id, users=read_users(users_file))
            what = f"router with access control for run {run_id} of {sc.name}"
    cfg = ZenohConfig(mode="router", listen=tuple(listen), connect=tuple(connect), extra=extra)
    try:
        cfg.to_zenoh()
    except Exception as exc:
        raise ScenarioError(str(exc)) from exc
    return cfg, what


def run_router(
    listen: list[str], connect: list[str], scenario_path: Path | None, run_id: str | None, *, launched: bool = False
) -> int:
    """Body of ``cosim router``: serve until SIGINT/SIGTERM, then close; returns the exit code.

    ``launched``: the router of one ``cosim run`` (``federates.launch.topology``). It ignores SIGINT (Ctrl-C
    reaches the whole process group, and the run's abort and last records must still travel through it: the
    launch stops it with SIGTERM once every other process ended) and exits when its stdin closes, i.e. when
    the launching process is gone, however it ended."""
    from federates.bus.zenoh_transport import ZenohConfig, ZenohTransport

    cfg, what = prepare_router(listen, connect, scenario_path, run_id)
    assert isinstance(cfg, ZenohConfig)
    stop = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, signal.SIG_IGN if launched else on_signal)
    if launched:
        def until_eof() -> None:
            with contextlib.suppress(OSError, ValueError):
                while sys.stdin.read(4096):
                    pass
            stop.set()

        threading.Thread(target=until_eof, daemon=True, name="cosim-launch-watch").start()
    transport = ZenohTransport(cfg)  # (in router mode on zenoh's own runtime: `ZenohTransport`)
    try:
        where = ", ".join(transport.locators()) or ", ".join(listen)
        print(f"router listening on {where} ({what})", flush=True)
        while not stop.wait(1.0):
            pass
    finally:
        transport.close()
    print("router stopped", file=sys.stderr, flush=True)
    return 0
