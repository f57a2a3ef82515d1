"""The ``cosim`` command line. Thin: parse, validate, call one library function, map errors to exit codes.

Exit codes: 0 success, 1 the run failed (the message names the federate), 2 bad input (scenario, option,
argument), 130 interrupted.
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, ParamSpec, TypeVar, cast

import typer
from typer.core import TyperArgument, TyperCommand, TyperGroup, TyperOption

P = ParamSpec("P")
R = TypeVar("R")

_METAVARS = {"int": "N", "float": "X", "Path": "PATH", "str": "TEXT", "list[str]": "TEXT", "list[Path]": "PATH"}


class _PlainArgument(TyperArgument):
    """An argument shown by its NAME alone: no type label, no braces in the usage line."""

    def display_type_rich(self, ctx: Any) -> str | None:
        return None

    def _usage_display_name(self) -> str:
        name = str(self.metavar)
        return (name if self.required else f"[{name}]") + ("..." if self.nargs != 1 else "")


def _plain_help(params: list[Any]) -> None:
    """Help without type labels: a flag shows none, an option a METAVAR (its help says what it takes), an
    argument its NAME in capitals (also in the usage line)."""
    for p in params:
        if isinstance(p, TyperArgument):
            p.metavar = (p.metavar or p.name or "ARG").upper()
            p.__class__ = _PlainArgument
        elif isinstance(p, TyperOption):
            if p.is_flag or p.count:
                p.metavar = ""
            elif p.metavar is None:
                p.metavar = _METAVARS.get(p.bare_type(), "VALUE")


class _PlainHelp:
    """Mixed into typer's command and group classes: their parameters and --help without type labels."""

    params: list[Any]

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        _plain_help(self.params)

    def get_help_option(self, ctx: Any) -> Any:
        option = super().get_help_option(ctx)  # type: ignore[misc]
        _plain_help([option])
        return option


class _Command(_PlainHelp, TyperCommand):
    pass


class _Group(_PlainHelp, TyperGroup):
    pass


app = typer.Typer(
    name="cosim",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    cls=_Group,
)
command = functools.partial(app.command, cls=_Command)


def _version(value: bool) -> None:
    if value:
        from importlib.metadata import version

        typer.echo(f"cosim {version('cosim')}")
        raise typer.Exit()


@app.callback()
def _main(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="print the version and exit")
    ] = False,
) -> None:
    """Deterministic co-simulation for power-grid control research: federates over eclipse-zenoh, lockstep time,
    every message recorded to MCAP.

    Examples:

      cosim run scenarios/black_start.yaml --compare

      cosim plot runs/two_area/run.mcap -o two_area.pdf

      cosim kinds dac
    """

ScenarioArg = Annotated[Path, typer.Argument(help="scenario YAML file, e.g. scenarios/black_start.yaml")]
SetOpt = Annotated[
    list[str] | None,
    typer.Option("--set", help="override a scenario value before validation: dotted.path=value (repeatable)"),
]


def _fail(msg: str, code: int) -> typer.Exit:
    typer.echo(f"error: {msg}", err=True)
    return typer.Exit(code)


def _guard(fn: Callable[P, R]) -> Callable[P, R]:
    """Map cosim errors to one clear line and the documented exit code."""
    from federates.errors import CosimError, ScenarioError

    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        try:
            return fn(*args, **kwargs)
        except ScenarioError as exc:
            raise _fail(str(exc), 2) from None
        except CosimError as exc:
            raise _fail(str(exc), 1) from None

    return functools.wraps(fn)(wrapper)


@command()
def run(
    scenario: ScenarioArg,
    out: Annotated[Path | None, typer.Option("--out", "-o", help="output folder (default runs/<scenario>)")] = None,
    set_: SetOpt = None,
    seed: Annotated[int | None, typer.Option(help="override the scenario's seed")] = None,
    no_dac: Annotated[bool, typer.Option("--no-dac", help="disable every DAC agent (set-points pass through)")] = False,
    compare: Annotated[
        bool,
        typer.Option("--compare", help="run with and without DAC into OUT/dac and OUT/nodac, both in one figure"),
    ] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="no progress bar")] = False,
    live: Annotated[
        int | None,
        typer.Option("--live", metavar="[PORT]",
                     help="serve every recorded channel to Foxglove over WebSocket while the run goes "
                     "(ws://127.0.0.1:PORT, default 8765; 0 picks a free port)"),
    ] = None,
) -> None:
    """Run a scenario: coordinator, recorder and every federate as separate processes over zenoh.

    Writes run.mcap, summary.json, figure.png, a Foxglove layout and
    logs/NAME.log (each federate's stdout and stderr) into the output folder
    and prints the outcome (frequency range, time outside the band and below
    UF2, trips).

    Exits 1 naming the federate if any fails, 2 for bad input (also an output
    folder another run holds), 130 on SIGINT/SIGTERM (stopped cleanly).

    Examples:

      cosim run scenarios/two_area.yaml

      cosim run scenarios/black_start.yaml --compare -o runs/bs

      cosim run scenarios/transients.yaml --no-dac --set federates.dac-gfm1.params.alpha=20

      cosim run scenarios/black_start.yaml --live    (watch it in Foxglove while it runs)
    """
    _guard(_run)(scenario, out, set_ or [], seed, no_dac, compare, quiet, live)


def _run(
    scenario: Path, out: Path | None, sets: list[str], seed: int | None, no_dac: bool, compare: bool, quiet: bool,
    live: int | None = None,
) -> None:
    code = _run_scenario(scenario, out, sets, seed=seed, no_dac=no_dac, compare=compare, quiet=quiet, live=live)
    if code:
        raise typer.Exit(code)


def _run_scenario(
    path: Path, out: Path | None, sets: list[str], *, seed: int | None, no_dac: bool, compare: bool, quiet: bool,
    live: int | None = None,
) -> int:
    from federates.errors import ScenarioError

    if live is not None and not 0 <= live <= 65535:
        raise ScenarioError(f"--live {live}: a TCP port is 0-65535 (0: any free port); e.g. --live 8765")
    if compare:
        if live is not None:
            raise ScenarioError("--live serves one run; drop --compare (or --live)")
        from federates.study.experiments import compare_runs

        return compare_runs(path, out, sets, seed=seed, quiet=quiet)
    from federates.launch.runner import describe_failure
    from federates.study.session import run_scenario

    res, summary = run_scenario(path, out, sets, seed=seed, no_dac=no_dac, progress=not quiet, live=live,
                                announce=lambda line: typer.echo(line, err=True))
    if not res.ok:
        typer.echo(f"error: {describe_failure(res)}", err=True)
        typer.echo(f"(partial log and summary in {res.out_dir})", err=True)
        return 130 if res.interrupted else 1
    keys = ["sim_s", "wall_s", "realtime_factor", "messages"]
    typer.echo(
        f"ok: {summary['scenario']} -> {res.out_dir}/  " + "  ".join(f"{k}={summary[k]}" for k in keys if k in summary)
    )
    cpu = summary.get("cpu_s") or {}
    if cpu:
        busiest = sorted(cpu.items(), key=lambda kv: -kv[1].get("main_thread", 0.0))
        typer.echo("cpu_s (main thread / process): " + ", ".join(
            f"{n} {c.get('main_thread', 0.0):.2f}/{c.get('process', 0.0):.2f}" for n, c in busiest))
    from federates.study.metrics import outcome_line

    outcome = outcome_line(summary)
    if outcome:
        typer.echo(outcome)
    if summary.get("figure"):
        typer.echo(f"figure: {summary['figure']}")
    return 0


@command()
def federate(
    name: Annotated[str, typer.Argument(help="federate name from the scenario (or 'recorder')")],
    scenario: Annotated[Path, typer.Option(help="scenario file (YAML, or the resolved JSON of a run)")],
    run_id: Annotated[str, typer.Option(help="run id shared by every process of the run")],
    connect: Annotated[
        list[str] | None, typer.Option(help="zenoh endpoint to connect to, e.g. tcp/10.0.0.1:7447")
    ] = None,
    listen: Annotated[list[str] | None, typer.Option(help="zenoh endpoint to listen on")] = None,
    mode: Annotated[str, typer.Option(help="zenoh mode: peer (default) or client (through a router)")] = "peer",
    out: Annotated[Path, typer.Option(help="folder for the federate's own files (the recorder's run.mcap)")] = Path(
        "."
    ),
    set_: SetOpt = None,
    check: Annotated[
        bool, typer.Option("--check", help="validate the command line and scenario, then exit 0 without joining")
    ] = False,
) -> None:
    """Start one federate alone (distributed testing: other processes may run on other hosts).

    Examples:

      cosim federate area1 --scenario scenarios/two_area.yaml --run-id r1 --check

      cosim federate area1 --scenario scenarios/two_area.yaml --run-id r1 --mode client --connect tcp/10.0.0.1:7447
    """
    _guard(_federate)(
        name, scenario, run_id, connect or [], listen or ["tcp/127.0.0.1:0"], mode, out, set_ or [], check
    )


def _federate(
    name: str,
    scenario: Path,
    run_id: str,
    connect: list[str],
    listen: list[str],
    mode: str,
    out: Path,
    sets: list[str],
    check: bool,
) -> None:
    from federates.engine.protocol import valid_name
    from federates.errors import ScenarioError
    from federates.launch.runner import build_app, run_federate
    from federates.scenario import load_scenario

    if not valid_name(run_id):
        raise ScenarioError(f"--run-id {run_id!r}: use letters, digits, '_', '.', '-'")
    sc, doc = load_scenario(scenario, sets, deep=name)
    build_app(sc, name, out)
    _apply_bus(sc, name)
    _check_endpoints(mode, connect, listen)
    if check:
        typer.echo(f"ok: federate {name} of {sc.name} would join run {run_id}")
        return
    if sets:
        scenario = _resolved_file(doc)
    out.mkdir(parents=True, exist_ok=True)
    code = run_federate(scenario, name, run_id, connect=connect, listen=listen, out_dir=out, mode=mode)
    if code:
        raise typer.Exit(code)


def _check_endpoints(mode: str, connect: list[str], listen: list[str]) -> None:
    """Validate zenoh mode and endpoints before joining (a bad endpoint is bad input: exit 2)."""
    from federates.bus.zenoh_transport import ZenohConfig
    from federates.errors import ScenarioError

    try:
        ZenohConfig(mode=mode, connect=tuple(connect), listen=tuple(listen)).to_zenoh()
    except Exception as exc:
        raise ScenarioError(str(exc)) from exc


def _resolved_file(doc: dict[str, Any]) -> Path:
    """Write a scenario document with --set overrides applied, for the process that runs it."""
    import json
    import tempfile

    path = Path(tempfile.mkdtemp()) / "scenario.json"
    path.write_text(json.dumps(doc))
    return path


@command()
def coordinator(
    scenario: Annotated[Path, typer.Option(help="scenario file")],
    run_id: Annotated[str, typer.Option(help="run id shared by every process of the run")],
    listen: Annotated[list[str] | None, typer.Option(help="zenoh endpoint to listen on")] = None,
    connect: Annotated[list[str] | None, typer.Option(help="zenoh endpoint to connect to (a router)")] = None,
    mode: Annotated[str, typer.Option(help="zenoh mode: peer (default) or client")] = "peer",
    progress: Annotated[bool, typer.Option("--progress", help="print JSON progress events on stdout")] = False,
    join_timeout: Annotated[float, typer.Option(help="seconds to wait for every federate to join")] = 30.0,
    set_: SetOpt = None,
    check: Annotated[
        bool, typer.Option("--check", help="validate the command line and scenario, then exit 0 without joining")
    ] = False,
) -> None:
    """Run the time coordinator of one run: join, plan, liveliness, termination.

    Examples:

      cosim coordinator --scenario scenarios/two_area.yaml --run-id r1 --listen tcp/0.0.0.0:7447
    """
    _guard(_coordinator)(
        scenario,
        run_id,
        listen or ["tcp/127.0.0.1:7447"],
        connect or [],
        mode,
        progress,
        join_timeout,
        set_ or [],
        check,
    )


def _coordinator(
    scenario: Path,
    run_id: str,
    listen: list[str],
    connect: list[str],
    mode: str,
    progress: bool,
    join_timeout: float,
    sets: list[str],
    check: bool = False,
) -> None:
    from federates.bus.security import COORDINATOR_USER
    from federates.engine.protocol import valid_name
    from federates.errors import ScenarioError
    from federates.launch.runner import run_coordinator
    from federates.scenario import load_scenario

    if not valid_name(run_id):
        raise ScenarioError(f"--run-id {run_id!r}: use letters, digits, '_', '.', '-'")
    if join_timeout <= 0:
        raise ScenarioError("--join-timeout must be > 0 seconds")
    sc, doc = load_scenario(scenario, sets, deep=False)
    _apply_bus(sc, COORDINATOR_USER)
    _check_endpoints(mode, connect, listen)
    if check:
        typer.echo(f"ok: coordinator of {sc.name} would run {run_id}")
        return
    if sets:
        scenario = _resolved_file(doc)
    code = run_coordinator(
        scenario, run_id, listen=listen, connect=connect, progress=progress, join_timeout=join_timeout, mode=mode
    )
    if code:
        raise typer.Exit(code)


def _apply_bus(sc: object, user: str) -> None:
    """Hand the scenario's ``bus:`` security to this process's zenoh config (environment variables win)."""
    import os

    from federates.bus.security import bus_env

    os.environ.update(bus_env(getattr(sc, "bus", None), user=user))


@command()
def router(
    listen: Annotated[list[str] | None, typer.Option(help="zenoh endpoint to listen on (repeatable)")] = None,
    connect: Annotated[list[str] | None, typer.Option(help="another router to mesh with")] = None,
    scenario: Annotated[
        Path | None, typer.Option(help="scenario whose bus: section (TLS, users, acl) the router enforces")
    ] = None,
    run_id: Annotated[str | None, typer.Option(help="run id the access control is generated for")] = None,
    check: Annotated[
        bool, typer.Option("--check", help="validate the configuration, then exit 0 without serving")
    ] = False,
    launched: Annotated[bool, typer.Option("--launched", hidden=True)] = False,  # (cosim run's own router)
) -> None:
    """Run a zenoh router (from Python) that federates on other hosts join with --mode client --connect.

    Examples:

      cosim router --listen tcp/0.0.0.0:7447

      cosim router --listen tcp/0.0.0.0:7447 --connect tcp/10.0.0.2:7447 --check
    """
    _guard(_router)(listen or ["tcp/0.0.0.0:7447"], connect or [], scenario, run_id, check, launched)


def _router(
    listen: list[str], connect: list[str], scenario: Path | None, run_id: str | None, check: bool, launched: bool
) -> None:
    from federates.launch.router import prepare_router, run_router

    if check:
        _, what = prepare_router(listen, connect, scenario, run_id)
        typer.echo(f"ok: {what} would listen on {', '.join(listen)}")
        return
    code = run_router(listen, connect, scenario, run_id, launched=launched)
    if code:
        raise typer.Exit(code)


@command()
def compose(
    scenario: ScenarioArg,
    run_id: Annotated[str, typer.Option(help="run id of the composed run")] = "compose",
    image: Annotated[str, typer.Option(help="image every service runs")] = "cosim:latest",
) -> None:
    """Print a docker-compose.yml with a router and one service per federate of the scenario.

    Examples:

      cosim compose scenarios/two_area.yaml > docker-compose.yml

      cosim compose my/study.yaml --run-id study1 --image registry.example/cosim:0.1
    """
    _guard(_compose)(scenario, run_id, image)


def _compose(scenario: Path, run_id: str, image: str) -> None:
    from federates.launch.compose import compose_yaml

    typer.echo(compose_yaml(scenario, run_id=run_id, image=image), nl=False)


@command()
def sweep(
    scenario: ScenarioArg,
    param: Annotated[
        list[str] | None,
        typer.Option(help="dotted.path=start:stop:step, repeatable for a grid of several parameters (default: the "
                     "scenario's meta.sweep)"),
    ] = None,
    policy: Annotated[
        list[str] | None,
        typer.Option(help="dac, nodac or ideal (the reference bound: P_set = S below the band), repeatable; "
                     "default dac and nodac (none for a scenario without DAC agents: run as configured)"),
    ] = None,
    jobs: Annotated[int, typer.Option("--jobs", "-j", help="points in parallel (processes)")] = 1,
    mode: Annotated[
        str, typer.Option(help="auto (in-process where the scenario allows, else over the bus), inprocess or bus")
    ] = "auto",
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="output folder (default runs/<scenario>-sweep)")
    ] = None,
    set_: SetOpt = None,
    seed: Annotated[int | None, typer.Option(help="override the scenario's seed")] = None,
    resume: Annotated[
        bool, typer.Option("--resume", help="keep the points of an earlier sweep that finished ok")
    ] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="no progress bar")] = False,
    cluster: Annotated[
        str | None, typer.Option(help="a dask scheduler, e.g. tcp://head:8786: the in-process points run on its "
                                      "workers (each with cosim installed)")
    ] = None,
) -> None:
    """Run a scenario over a grid of parameters for each policy; write sweep.csv and sweep.png.

    With meta.analysis a point's metrics are the frequency nadir, the time below UF2 and the trips; without
    it the minimum, maximum and final value of every numeric channel.

    Examples:

      cosim sweep scenarios/two_area.yaml --param federates.area1.params.ki_agc=0.1:0.5:0.1

      cosim sweep scenarios/inverter_size_sweep.yaml --policy dac --policy nodac --policy ideal -j 2

      cosim sweep scenarios/black_start.yaml --param federates.grid.params.gfm.gfm2.rating_kva=55:85:2
      --param federates.dac-gfm2.params.alpha=0.1:2.0:0.1 -j 2

      cosim sweep scenarios/inverter_size_sweep.yaml --cluster tcp://head:8786    (dask workers elsewhere)
    """
    _guard(_sweep)(scenario, param or [], policy or [], jobs, mode, out, set_ or [], seed, resume, quiet, cluster)


def _sweep(
    scenario: Path, params: list[str], policies: list[str], jobs: int, mode: str, out: Path | None,
    sets: list[str], seed: int | None, resume: bool, quiet: bool, cluster: str | None = None,
) -> None:
    from federates.errors import ScenarioError
    from federates.study.session import prepare
    from federates.study.sweep import Mode, parse_sweep, run_sweep

    if mode not in ("auto", "inprocess", "bus"):
        raise ScenarioError(f"--mode {mode!r}: use auto, inprocess or bus")
    sc, _ = prepare(scenario, sets, seed=seed)
    if not policies:  # the DAC against no DAC; a scenario without DAC agents runs as configured
        policies = ["dac", "nodac"] if any(f.kind == "dac" for f in sc.active().values()) else ["none"]
    if not params:
        m = sc.meta.get("sweep")
        if not m:
            raise ScenarioError(f"{scenario}: no --param given and the scenario has no meta.sweep")
        params = [f"{m['param']}={m['start']}:{m['stop']}:{m['step']}"]
    specs = [parse_sweep(p) for p in params]
    folder = out or Path("runs") / f"{sc.name}-sweep"
    total = len(policies)
    for s in specs:
        total *= len(s.values)
    run_mode = cast("Mode", mode)
    if quiet or not sys.stderr.isatty():

        def progress(done: int, n: int, label: str) -> None:  # a line per tenth of the points, for logs
            if done in (0, n) or done % max(1, n // 10) == 0:
                typer.echo(f"sweep: {done}/{n} ({label})", err=True)

        res = run_sweep(scenario, specs, folder, sets, policies=policies, jobs=jobs, mode=run_mode, seed=seed,
                        resume=resume, cluster=cluster, on_progress=None if quiet else progress)
    else:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        with Progress(TextColumn("sweep {task.description}"), BarColumn(), MofNCompleteColumn(),
                      TimeRemainingColumn(), transient=False) as bar:
            task = bar.add_task(sc.name, total=total)

            def progress(done: int, n: int, label: str) -> None:
                bar.update(task, completed=done, description=f"{sc.name}: {label}")

            res = run_sweep(scenario, specs, folder, sets, policies=policies, jobs=jobs, mode=run_mode,
                            seed=seed, resume=resume, cluster=cluster, on_progress=progress)
    counts: dict[str, int] = {}
    for r in res.rows:
        counts[f"{r['policy']}:{r['outcome']}"] = counts.get(f"{r['policy']}:{r['outcome']}", 0) + 1
    typer.echo(f"ok: {len(res.rows)} points ({res.mode}) -> {res.csv_path}"
               + (f", figure {res.figure}" if res.figure else ""))
    typer.echo("outcomes: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))


@command()
def validate(scenario: ScenarioArg, set_: SetOpt = None) -> None:
    """Check a scenario file (and --set overrides) without running it; every problem is reported at once.

    Examples:

      cosim validate scenarios/black_start.yaml

      cosim validate scenarios/black_start.yaml --set federates.dac-gfm2.params.q=5
    """
    _guard(_validate)(scenario, set_ or [])


def _validate(scenario: Path, sets: list[str]) -> None:
    from federates.scenario import load_scenario
    from federates.scenario.cost import cost_warning

    sc, _ = load_scenario(scenario, sets)
    typer.echo(f"ok: {sc.name}: {len(sc.active())} federates, stop at {sc.stop_time / 1e9:g} s")
    if warning := cost_warning(sc):
        typer.echo(warning, err=True)


@command()
def kinds(
    kind: Annotated[str | None, typer.Argument(help="a kind to describe (default: list them all)")] = None,
) -> None:
    """List the federate kinds a scenario can use, or describe one: its parameters (type, default, unit) and
    the inputs and outputs it declares (with the kind's example parameters). Your own kind, e.g.
    battery:Battery for class Battery in battery.py, is imported from the current folder or PYTHONPATH.

    Examples:

      cosim kinds

      cosim kinds dac
    """
    _guard(_kinds)(kind)


def _kinds(kind: str | None) -> None:
    from federates.scenario.kinds import get_kind, kind_names

    if kind is None:
        for k in kind_names():
            doc = (get_kind(k).__doc__ or "").strip().splitlines()
            typer.echo(f"{k:22s} {doc[0] if doc else ''}")
        typer.echo("\n(cosim kinds KIND shows a kind's parameters, inputs and outputs)")
        return
    from federates.launch.describe import describe_kind, format_kind
    from federates.scenario.kinds import add_search_path

    if ":" in kind:  # (the installed script's sys.path lacks the current folder, which `python -m` has)
        add_search_path(Path.cwd())
    typer.echo(format_kind(describe_kind(kind)))


@app.command("fmu-info")
def fmu_info(fmu: Annotated[Path, typer.Argument(help="a .fmu file, e.g. models/area.fmu")]) -> None:
    """List an FMU's interfaces and variables (causality, variability, type, unit, start) for a kind: fmu mapping.

    Example: cosim fmu-info models/area.fmu
    """
    _guard(_fmu_info)(fmu)


def _fmu_info(fmu: Path) -> None:
    from federates.apps.fmu import describe, read_fmu
    from federates.errors import ScenarioError

    if not fmu.is_file():
        raise ScenarioError(f"FMU {fmu} does not exist; give the path of a .fmu file")
    typer.echo("\n".join(describe(read_fmu(fmu))))


LogArg = Annotated[Path, typer.Argument(help="a run's MCAP log, e.g. runs/two_area/run.mcap")]


def _open_log(path: Path) -> None:
    """Missing or non-MCAP files are bad input (exit 2), reported before any work is done."""
    from federates.errors import ScenarioError

    if not path.exists():
        raise ScenarioError(f"log {path} does not exist (a run writes <out>/run.mcap)")
    if not path.is_file():
        raise ScenarioError(f"{path} is not a file; pass the .mcap log of a run")
    with path.open("rb") as f:
        head = f.read(8)
    if head != b"\x89MCAP0\r\n":
        raise ScenarioError(f"{path} is not an MCAP file (it does not start with the MCAP magic)")
    from federates.recording.mcaplog import damaged_chunks

    damaged = damaged_chunks(path)
    if damaged:
        more = f" (and {len(damaged) - 1} more damaged chunks)" if len(damaged) > 1 else ""
        raise ScenarioError(f"{path}: {damaged[0]}{more}; the log is damaged and cannot be read as a whole")


@command()
def replay(
    log: LogArg,
    speed: Annotated[
        float | None, typer.Option(help="pace by the wall clock at X times real time (default: as fast as possible)")
    ] = None,
    connect: Annotated[
        list[str] | None,
        typer.Option(help="zenoh endpoint every replay process also connects to (router, other host)"),
    ] = None,
    federate_: Annotated[
        str | None,
        typer.Option(
            "--federate", help="run this federate live (recorded kind and params) against everyone else's recording"
        ),
    ] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            help="override the recorded scenario, e.g. federates.area1.params.ki_agc=0.5 (repeatable)",
        ),
    ] = None,
    verify: Annotated[
        bool,
        typer.Option("--verify",
                     help="with --federate: compare its outputs with the recorded ones; exit 1 at a difference"),
    ] = False,
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="folder for the replay's own log (default: next to LOG)")
    ] = None,
) -> None:
    """Republish a recorded run onto zenoh in time order, under a coordinator, and record the replay.

    Every recorded federate becomes a replay source that publishes exactly its recorded values at their
    recorded times. With --federate NAME, NAME runs live instead (e.g. a changed controller via --set), and
    --verify reports the first output that differs from the recording (topic, time, both values): exit 0
    "identical", exit 1 otherwise. The replay is recorded to OUT/run.mcap (default LOG's folder/replay[-NAME]).
    Without --speed it runs as fast as the lockstep allows.

    Examples:

      cosim replay runs/two_area/run.mcap

      cosim replay runs/two_area/run.mcap --federate area1 --set federates.area1.params.ki_agc=0.5 --verify
    """
    _guard(_replay)(log, speed, connect or [], federate_, set_ or [], verify, out)


def _replay(
    log: Path,
    speed: float | None,
    connect: list[str],
    live: str | None,
    sets: list[str],
    verify: bool,
    out: Path | None,
) -> None:
    from federates.errors import ScenarioError
    from federates.launch.replay import run_replay

    if speed is not None and not speed > 0:
        raise ScenarioError(f"--speed {speed}: give a factor > 0 (2 = twice real time), or leave it out")
    _open_log(log)
    res = run_replay(log, out, live=live, sets=sets, speed=speed, verify=verify, connect=connect)
    typer.echo(res.message, err=not res.ok)
    if not res.ok:
        raise typer.Exit(1)


@command()
def inspect(log: LogArg) -> None:
    """Show a log's channels with message counts and schemas, its time range, metadata and attachments.

    Also works on the log of a crashed run (then only its complete chunks are counted).

    Examples:

      cosim inspect runs/two_area/run.mcap
    """
    _guard(_inspect)(log)


def _inspect(log: Path) -> None:
    from federates.errors import ScenarioError
    from federates.recording.mcaplog import McapLogError, summarize

    _open_log(log)
    try:
        s = summarize(log)
    except McapLogError as exc:
        raise ScenarioError(str(exc)) from exc
    typer.echo(_short_metadata(s.describe()))


def _short_metadata(text: str, width: int = 200) -> str:
    """Keep the report readable: the resolved scenario JSON is long, so clip metadata lines."""
    return "\n".join(
        line if not line.startswith("metadata ") or len(line) <= width else line[: width - 3] + "..."
        for line in text.splitlines()
    )


@command()
def export(
    log: LogArg,
    csv: Annotated[
        Path | None, typer.Option("--csv", help="folder for one CSV per channel (created if missing)")
    ] = None,
    wide: Annotated[
        Path | None,
        typer.Option("--wide", help="one table of every value topic, one row per time: FILE.csv (units in the "
                     "header) or FILE.parquet (needs pyarrow)"),
    ] = None,
) -> None:
    """Write one CSV per channel (--csv DIR) and/or one wide table (--wide FILE.csv|FILE.parquet).

    Per channel: t_s (simulated time, exact decimal seconds), then the flattened fields; file names are the
    topics with '/' as '__' (area1/f_hz -> area1__f_hz.csv). Wide: t_s, then '<topic>.<field> [unit]'.

    Examples:

      cosim export runs/two_area/run.mcap --csv runs/two_area/csv

      cosim export runs/two_area/run.mcap --wide two_area.csv
    """
    _guard(_export)(log, csv, wide)


def _export(log: Path, csv: Path | None, wide: Path | None) -> None:
    from federates.errors import ScenarioError
    from federates.recording.mcaplog import McapLogError, export_csv
    from federates.recording.tables import write_wide

    _open_log(log)
    if csv is None and wide is None:
        raise ScenarioError("say what to write: --csv DIR (one CSV per channel) and/or --wide FILE.csv")
    if csv is not None and csv.exists() and not csv.is_dir():
        raise ScenarioError(f"--csv {csv} exists and is not a folder")
    try:
        if csv is not None:
            files = export_csv(log, csv)
            typer.echo(f"ok: {len(files)} CSV files in {csv}")
        if wide is not None:
            typer.echo(f"ok: wide table {write_wide(log, wide)}")
    except McapLogError as exc:
        raise ScenarioError(str(exc)) from exc


@command()
def plot(
    logs: Annotated[list[Path], typer.Argument(help="one log, or several to overlay (labelled by folder name)")],
    output: Annotated[
        Path, typer.Option("--output", "-o", help="figure to write: .png, or .svg / .pdf for vector output")
    ],
    band: Annotated[
        str | None,
        typer.Option(metavar="LO,HI", help="safe frequency band in Hz, shaded on the frequency panel (default: "
                     "the scenario's meta.analysis.band_hz, else 59.9,60.1)"),
    ] = None,
    title: Annotated[str | None, typer.Option(help="figure title (default: from the log names)")] = None,
) -> None:
    """Draw the paper-style figure of a run: frequency zoomed to the safe band and the data (the 56.5 Hz UF2
    line, or a note when it is off-scale), GFM set-points and outputs, GFL outputs with trip markers, attacked
    vs original set-points, and the scenario's events.

    Panels without data are left out; a log without these channels (e.g. two_area) gets one panel per quantity
    its channels carry. Several logs are overlaid on the same panels, one line style per log.

    Examples:

      cosim plot runs/black_start/run.mcap -o black_start.pdf

      cosim plot runs/bs/dac/run.mcap runs/bs/nodac/run.mcap -o compare.svg --band 59.5,60.5
    """
    _guard(_plot)(logs, output, band, title)


def _parse_band(text: str) -> tuple[float, float]:
    from federates.errors import ScenarioError

    parts = text.replace(":", ",").split(",")
    try:
        lo, hi = (float(p) for p in parts)
    except ValueError:
        raise ScenarioError(f"--band {text!r}: write LO,HI in Hz, e.g. --band 59.9,60.1") from None
    if not lo < hi:
        raise ScenarioError(f"--band {text!r}: LO must be below HI, e.g. --band 59.9,60.1")
    return lo, hi


def _log_band(log: Path) -> tuple[float, float] | None:
    """The safe band of the scenario recorded in a log (meta.analysis.band_hz), if it has one."""
    from federates.recording.mcaplog import summarize
    from federates.study.metrics import AnalysisConfig

    meta = {m.name: m.data for m in summarize(log).metadata}
    raw = meta.get("scenario", {}).get("resolved_json")
    if raw is None:
        return None
    import json

    analysis = ((json.loads(raw).get("meta") or {}).get("analysis")) if raw else None
    return AnalysisConfig.from_meta(analysis).band_hz if analysis else None


def _plot(logs: list[Path], output: Path, band_text: str | None, title: str | None) -> None:
    from federates.errors import ScenarioError

    band = _parse_band(band_text) if band_text is not None else None
    for log in logs:
        _open_log(log)
    from federates.recording.mcaplog import McapLogError
    from federates.study.plotting import DEFAULT_BAND_HZ, PlotError, plot_run

    try:
        band = band or _log_band(logs[0]) or DEFAULT_BAND_HZ
        res = plot_run(logs, output, band_hz=band, title=title)
    except (PlotError, McapLogError) as exc:
        raise ScenarioError(str(exc)) from exc
    typer.echo(f"ok: {res.path} ({res.n_axes} panels: {', '.join(res.panels)})")


@command()
def powerflow(
    feeder: Annotated[
        Path | None, typer.Argument(help="OpenDSS master file (default: the shipped IEEE 123-node feeder)")
    ] = None,
    load_scale: Annotated[float, typer.Option(help="multiply every load by this factor")] = 1.0,
    csv: Annotated[Path | None, typer.Option(help="write bus,phase,v_pu,angle_deg rows to this CSV")] = None,
) -> None:
    """Static power flow of the grid-connected feeder (source at its Vsource bus, regulators at fixed taps).

    Examples:

      cosim powerflow --load-scale 0.8 --csv pf.csv
    """
    _guard(_powerflow)(feeder, load_scale, csv)


def _powerflow(feeder: Path | None, load_scale: float, csv: Path | None) -> None:
    from federates.errors import ScenarioError, SimulationError

    if feeder is not None and not feeder.exists():
        raise ScenarioError(f"feeder file {feeder} does not exist (give an OpenDSS master .dss file)")
    if not load_scale > 0:
        raise ScenarioError(f"--load-scale must be > 0, got {load_scale}")
    from grid.powerflow import powerflow as pf
    from grid.powerflow import write_powerflow_csv

    try:
        res = pf(feeder, load_scale=load_scale)
    except (ValueError, RuntimeError) as exc:
        raise ScenarioError(f"cannot solve {feeder or 'the IEEE 123-node feeder'}: {exc}") from exc
    if not res.converged:
        raise SimulationError(f"power flow did not converge after {res.iterations} iterations")
    if csv is not None:
        write_powerflow_csv(res, csv)
    vs = [r.v_pu for r in res.rows if r.v_pu > 0]
    typer.echo(f"converged in {res.iterations} iterations: {len(res.rows)} bus-phases, "
               f"V {min(vs):.4f}..{max(vs):.4f} pu")
    typer.echo(f"feeder input: P = {res.p_kw:.1f} kW, Q = {res.q_kvar:.1f} kvar")
    if csv is None:
        typer.echo("bus,phase,v_pu,angle_deg")
        for r in res.rows:
            typer.echo(f"{r.bus},{r.phase},{r.v_pu:.6f},{r.angle_deg:.4f}")


def main() -> None:
    import os

    # One BLAS thread per process: our matrices are small and every federate is its own process; threaded
    # OpenBLAS makes the grid step many times slower when the other cores are busy.
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    from federates.launch.alloc import tune

    tune()  # large buffers stay in the process instead of a page fault per page each time (federates.launch.alloc)
    sys.argv[1:] = _optional_port(sys.argv[1:])
    try:
        app()
    except SystemExit as exc:
        if sys.argv[1:2] in (["federate"], ["coordinator"]) and os.environ.get("COSIM_FAST_EXIT", "1") != "0":
            _fast_exit(exc.code)
        raise
    except KeyboardInterrupt:
        sys.exit(130)


def _optional_port(args: list[str]) -> list[str]:
    """``run --live`` without a port means the default one (typer's options always take their value)."""
    if args[:1] != ["run"] or "--live" not in args:
        return args
    from federates.study.live import DEFAULT_PORT

    out = []
    for k, arg in enumerate(args):
        out.append(arg)
        following = args[k + 1] if k + 1 < len(args) else None
        if arg == "--live" and (following is None or (following.startswith("-") and not following.isdigit())):
            out.append(str(DEFAULT_PORT))
    return out


def _fast_exit(code: object) -> None:
    """End a federate or coordinator process without the interpreter's teardown.

    Its work is done (files and zenoh sessions closed), but tearing down numpy, scipy, pydantic and zenoh costs
    tens of ms of CPU per process, at the very moment the (niced) recorder finishes the log, so every recorded
    run would pay it as a fixed delay at its end (bench/RESULTS.md, "Runtime choices"). Exit handlers still
    run; ``COSIM_FAST_EXIT=0`` keeps the normal exit.
    """
    import atexit
    import os

    if code is None:
        status = 0
    elif isinstance(code, int):
        status = code
    else:
        print(code, file=sys.stderr)
        status = 1
    try:
        atexit._run_exitfuncs()  # (logging's shutdown, profilers' dumps)
        sys.stdout.flush()
        sys.stderr.flush()
    finally:
        os._exit(status)


if __name__ == "__main__":
    main()
