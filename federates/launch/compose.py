"""Generate a docker-compose file for a scenario: one zenoh router service and one service per process.

``cosim compose SCENARIO > docker-compose.yml``. Each service runs the same image (see ``Dockerfile``); the
federates join the router as zenoh clients (``--mode client --connect tcp/router:7447``), the recorder writes
``run.mcap`` into the ``runs`` volume. The scenario's folder is mounted read-only at ``/scenarios``; when
the scenario brings its own code (a ``module:Class`` kind, or a ``kind: exec`` program, `user_code`), every
federate service also gets ``PYTHONPATH=/scenarios`` and an exec federate's ``cwd`` is taken inside that
folder, so the image needs nothing of the user's but what the program itself needs to run.

Models from other tools (docs/interop.md):

- ``kind: fmu``: the image is built with the ``fmu`` extra (fmpy; the Dockerfile's ``EXTRAS`` build
  argument); an FMU inside the scenario's folder is in the mount, one elsewhere (``../models/a.fmu``, an
  absolute path) is mounted read-only, into that federate's service only, where the scenario names it from
  ``/scenarios`` (`fmu_mounts`);
- ``kind: helics``: the image gets the ``helics`` extra, and the bridge's service runs in the host's network
  (``network_mode: host``, joining the router through its published port ``127.0.0.1:7447``): HELICS's TCP
  core has its broker connect back to each federate's own port, which the HELICS federates outside compose
  (on the docker host) and the broker in the bridge's container reach only in one network. Host networking
  is Linux's (Docker Desktop: enable it in its settings).
"""

from __future__ import annotations

import posixpath
from pathlib import Path, PurePosixPath
from typing import Any

import yaml

from federates.errors import ScenarioError
from federates.scenario import Scenario, load_scenario, participants
from federates.scenario.kinds import kind_names

__all__ = ["ROUTER_PORT", "compose_for", "compose_yaml", "extras", "fmu_mounts", "user_code"]

#: the image's extras (pyproject.toml) each federate kind needs
KIND_EXTRAS = {"fmu": "fmu", "helics": "helics"}
FILE_PARAMS = {"fmu": "fmu", "player": "file"}  # kinds that read a file the scenario names: the parameter

ROUTER_PORT = 7447
_PROBE = f"import socket; socket.create_connection(('localhost', {ROUTER_PORT}), 1)"


def user_code(scenario: Scenario) -> list[str]:
    """The federates that run code the scenario brings along: ``module:Class`` kinds that are no installed or
    built-in kind, and ``kind: exec`` programs."""
    known = set(kind_names()) - {"exec"}
    return [n for n, f in scenario.active().items() if f.kind not in known]


def extras(scenario: Scenario) -> list[str]:
    """The extras the image needs for the scenario's federates (``fmu``, ``helics``), sorted."""
    return sorted({KIND_EXTRAS[f.kind] for f in scenario.active().values() if f.kind in KIND_EXTRAS})


def fmu_mounts(scenario: Scenario, scenario_dir: Path | None, folder: str) -> dict[str, list[str]]:
    """Per ``kind: fmu`` federate whose FMU (or ``kind: player`` whose CSV file) lies outside the scenario's
    folder, the read-only volume that puts the file where the federate looks for it in the container (its path
    from ``/scenarios``, or its absolute path). ``scenario_dir``: the scenario's folder on the host (None: paths
    as they are, relative ones kept relative to ``folder``, the folder mounted at ``/scenarios``)."""
    out: dict[str, list[str]] = {}
    for name, f in scenario.active().items():
        param = FILE_PARAMS.get(f.kind)
        fmu = f.params.get(param) if param else None
        if not isinstance(fmu, str):
            continue
        inside = posixpath.normpath(fmu if PurePosixPath(fmu).is_absolute() else f"/scenarios/{fmu}")
        if inside.startswith("/scenarios/"):
            continue  # (in the folder's mount)
        if PurePosixPath(fmu).is_absolute():
            host = fmu
        elif scenario_dir is not None:
            host = _host_path((scenario_dir / fmu).resolve())
        else:
            host = posixpath.normpath(f"{folder}/{fmu}")
        if inside == "/scenarios" or inside in ("/", "/runs") or inside.startswith("/runs/"):
            raise ScenarioError(f"federates.{name}.params.{param}: {fmu!r} would be mounted at {inside} in the "
                                "container; put the file beside the scenario (or in a folder below it)")
        out[name] = [f"{host}:{inside}:ro"]
    return out


def compose_for(
    scenario: Scenario,
    scenario_file: str | None = None,
    *,
    run_id: str = "compose",
    image: str = "cosim:latest",
    folder: str = "./scenarios",
    scenario_dir: Path | None = None,
) -> dict[str, Any]:
    """The compose document (a dict) for ``scenario`` as found at ``/scenarios/<scenario_file>``, its folder
    ``folder`` on the host (relative to the compose file, or absolute; ``scenario_dir``: the same folder as a
    path here, for FMUs outside it).

    ``scenario_file`` defaults to ``<scenario name>.yaml`` (the layout of ``scenarios/``).
    """
    path = f"/scenarios/{scenario_file or scenario.name + '.yaml'}"
    connect = f"tcp/router:{ROUTER_PORT}"
    own_code = bool(user_code(scenario))
    need = extras(scenario)
    build: str | dict[str, Any] = (
        {"context": ".", "args": {"EXTRAS": f"[{','.join(need)}]"}} if need else "."
    )  # (one image for every service: the same build everywhere)
    mounts = fmu_mounts(scenario, scenario_dir, folder)
    active = scenario.active()

    def common() -> dict[str, Any]:
        svc: dict[str, Any] = {
            "image": image,
            "build": build,
            "depends_on": {"router": {"condition": "service_healthy"}},
            "volumes": [f"{folder}:/scenarios:ro", "runs:/runs"],
        }
        if own_code:  # (read_document also imports kinds from the scenario's folder; exec programs need it)
            svc["environment"] = {"PYTHONPATH": "/scenarios"}
        return svc

    services: dict[str, Any] = {
        "router": {
            "image": image,
            "build": build,
            "command": ["cosim", "router", "--listen", f"tcp/0.0.0.0:{ROUTER_PORT}"],
            "ports": [f"{ROUTER_PORT}:{ROUTER_PORT}"],
            "healthcheck": {
                "test": ["CMD", "python", "-c", _PROBE],
                "interval": "1s",
                "retries": 30,
            },
        },
        "coordinator": {
            **common(),
            "command": [
                "cosim",
                "coordinator",
                "--scenario",
                path,
                "--run-id",
                run_id,
                "--mode",
                "client",
                "--connect",
                connect,
            ],
        },
    }
    for name in participants(scenario):
        helics = name in active and active[name].kind == "helics"
        svc = {
            **common(),
            "command": [
                "cosim",
                "federate",
                name,
                "--scenario",
                path,
                "--run-id",
                run_id,
                "--mode",
                "client",
                "--connect",
                f"tcp/127.0.0.1:{ROUTER_PORT}" if helics else connect,
                "--out",
                f"/runs/{run_id}",
            ],
        }
        svc["volumes"] = [*svc["volumes"], *mounts.get(name, [])]
        if helics:  # (HELICS's broker and cores connect to each other's ports: one network with the host's)
            svc["network_mode"] = "host"
        services[name] = svc
    return {
        "name": f"cosim-{scenario.name}".replace("_", "-"),
        "services": services,
        "volumes": {"runs": {}},
    }


def compose_yaml(scenario_path: Path, *, run_id: str = "compose", image: str = "cosim:latest") -> str:
    """``cosim compose``: the compose file as YAML text, with a header saying how it was generated."""
    sc, _ = load_scenario(scenario_path)
    doc = compose_for(sc, scenario_path.name, run_id=run_id, image=image, folder=_host_folder(scenario_path),
                      scenario_dir=scenario_path.parent)
    head = (
        f"# Generated by `cosim compose {scenario_path.as_posix()} --run-id {run_id}`: regenerate, don't edit.\n"
        "# docker compose up --build   (one image from the Dockerfile; run.mcap lands in the 'runs' volume)\n"
    )
    return head + yaml.safe_dump(doc, sort_keys=False, width=200)


def _host_folder(scenario_path: Path) -> str:
    """The scenario's folder as the compose file names it: ``./<relative>`` below the current folder (where
    ``cosim compose ... > docker-compose.yml`` writes the file), else absolute."""
    return _host_path(scenario_path.parent.resolve())


def _host_path(path: Path) -> str:
    """A host path as the compose file names it: ``./<relative>`` below the current folder, else absolute."""
    try:
        rel = path.relative_to(Path.cwd().resolve())
    except ValueError:
        return path.as_posix()
    return "./" + rel.as_posix() if rel.parts else "."
