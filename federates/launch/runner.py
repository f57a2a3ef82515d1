"""Process-level entry points: run one federate, run the coordinator, or launch a whole scenario.

``launch`` is what ``cosim run`` does: write the resolved scenario into the output folder, start the
coordinator and every federate as separate OS processes joined over zenoh on loopback, follow the
coordinator's progress reports (sim time, real-time factor), and make sure that whatever happens every
child ends within a bounded time and the failing federate is named.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from federates.engine.protocol import COORD as COORD_NAME
from federates.engine.sched import RECORDER_SLICE_NS, shorten_slices, thread_ids
from federates.engine.timing import SECOND, format_time
from federates.errors import CosimError, FederateFailed, ScenarioError
from federates.launch.childcpu import ChildCpu
from federates.launch.outdir import link_dir
from federates.launch.topology import bus_topology, join_timeout_s, lease_ms
from federates.scenario import RECORDER, Scenario, parse_scenario, participants, read_document
from federates.scenario.kinds import search_paths

__all__ = ["LaunchResult", "launch", "run_coordinator", "run_federate"]

def _spec_for(scenario: Scenario, name: str) -> Any:
    from federates.scenario import FederateSpec

    if name == RECORDER and scenario.record:
        return FederateSpec(kind="recorder", period=scenario.stop_time, nice=scenario.recorder_nice)
    spec = scenario.active().get(name)
    if spec is None:
        raise ScenarioError(
            f"no federate named {name!r} in scenario {scenario.name!r} "
            f"(choose from {', '.join(participants(scenario))})"
        )
    return spec


def build_app(scenario: Scenario, name: str, out_dir: Path) -> Any:
    from federates.scenario.kinds import get_kind

    spec = _spec_for(scenario, name)
    cls = get_kind(spec.kind)
    params = cls.Params.model_validate(spec.params)
    return cls(name, params, scenario, spec, out_dir)


REPEAT_SIGNAL_S = 1.0


def lower_priority(nice: int) -> None:
    """Lower the CPU priority of every thread of this process to ``nice`` (never raise it).

    For federates off the critical path (scenario ``nice``, ``recorder_nice``): on a machine with fewer cores
    than processes they should run when a core is idle instead of preempting the federate every step waits
    for. On Linux the nice value is per thread: each one in /proc/self/task is set, and threads created later
    (zenoh's, opened after this) inherit it. Elsewhere only the process (``os.nice``) is lowered, where
    supported.
    """
    if nice <= 0:
        return
    tids = thread_ids()
    for tid in tids:
        with contextlib.suppress(OSError):  # a thread that ended meanwhile
            os.setpriority(os.PRIO_PROCESS, tid, max(nice, os.getpriority(os.PRIO_PROCESS, tid)))
    if not tids and hasattr(os, "nice"):
        with contextlib.suppress(OSError):
            os.nice(max(nice - os.nice(0), 0))


CPU_PIN_ENV = "COSIM_CPU_PIN"


@dataclass(frozen=True)
class CpuPlan:
    """Which CPU each ``own_core`` federate's main thread gets, the CPUs every other thread shares, and the
    recorder's (all its threads)."""

    own: dict[str, int]
    shared: frozenset[int]
    recorder: frozenset[int]


def cpu_plan(scenario: Scenario, allowed: Sequence[int] | None = None) -> CpuPlan | None:
    """The run's CPU assignment, or None when nothing is pinned.

    Every process of a launch computes the same plan from the scenario and the CPUs it may use (inherited
    from ``cosim run``), so no message is needed. A CPU of its own for the federate every step waits for (the
    grid) makes the black start faster on a 2-vCPU machine (bench/RESULTS.md, "Runtime choices"). Off when
    the ``own_core`` federates would leave no CPU to share, when ``COSIM_CPU_PIN=0`` (``cosim sweep --jobs``
    > 1 sets it: parallel runs must not all claim the same CPU) or where the OS has no ``sched_setaffinity``.

    A niced recorder (``recorder_nice`` > 0) runs on the ``own_core`` CPUs, not the shared ones: there it gets
    a CPU only while those federates wait, instead of running beside them and slowing the grid's main thread
    (a busy vCPU can slow its sibling, bench/probes/cpu_interference.py; recording's cost both ways:
    bench/RESULTS_recording.md, "The recorder's CPU").
    """
    if not hasattr(os, "sched_setaffinity") or os.environ.get(CPU_PIN_ENV, "1") == "0":
        return None
    cpus = sorted(os.sched_getaffinity(0) if allowed is None else allowed)
    own = [n for n, f in scenario.active().items() if f.own_core]
    if not own or len(cpus) <= len(own):
        return None
    shared = frozenset(cpus[len(own) :])
    recorder = frozenset(cpus[: len(own)]) if scenario.recorder_nice > 0 else shared
    return CpuPlan(dict(zip(own, cpus, strict=False)), shared, recorder)


def pin_threads(
    plan: CpuPlan | None, name: str | None = None, *, main_only: bool = False, recorder: bool = False
) -> None:
    """Apply ``plan`` to this process: every thread to the shared CPUs (the recorder's to its own set), the
    main thread of an ``own_core`` federate ``name`` to its own CPU. Call it once before zenoh starts its
    threads (they inherit the set) and, once the run has started, with ``main_only`` to move the main thread;
    a refused call only loses speed."""
    if plan is None:
        return
    with contextlib.suppress(OSError):
        if not main_only:
            # (Linux: this thread; threads started later inherit it)
            os.sched_setaffinity(0, plan.recorder if recorder else plan.shared)
        elif name in plan.own:
            os.sched_setaffinity(0, {plan.own[name]})


def recorder_idle(scenario: Scenario) -> bool:
    """Whether the recorder's main thread goes to Linux's ``SCHED_IDLE`` class once the run starts
    (scenario ``recorder_idle``, opt-in, only for a niced recorder, not in parallel launches,
    where ``COSIM_CPU_PIN=0``).

    Why: a task at nice 19 that has just been given a CPU keeps it for its time slice even when a nice-0 task
    wakes (Linux's EEVDF scheduler protects the slice), so each batch the recorder woke up for could hold up a
    federate of a ping-pong run by up to a few ms; a ``SCHED_IDLE`` thread is preempted at once
    (bench/RESULTS_recording.md, "The recorder's scheduling class").
    Only the main thread: zenoh's threads keep the nice value, so the session's liveliness holds even when
    CPU-bound work elsewhere leaves the idle class nothing (with all its threads idle the recorder missed its lease).
    Threads the main thread starts afterwards inherit the class: cosim's receive-timeout watchdog, which only
    wakes a wait whose deadline has passed.
    Why opt-in: beside CPU-bound work elsewhere an idle-class thread gets almost no CPU, and every run waits
    for its recorder at the end, so a busy machine makes the whole run crawl.
    """
    return (
        scenario.recorder_idle
        and scenario.recorder_nice > 0
        and hasattr(os, "SCHED_IDLE")
        and os.environ.get(CPU_PIN_ENV, "1") != "0"
    )


def enter_idle_class() -> None:
    """Move this thread (Linux: per thread) to ``SCHED_IDLE``; where refused or unsupported it stays as it is
    (the federate's report shows its class)."""
    with contextlib.suppress(AttributeError, OSError):
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))


def claim_own_cores(scenario: Scenario) -> list[Any] | None:
    """Claim this machine's ``own_core`` CPUs for one launch: the held lock files, [] when nothing is pinned,
    or None when another launch holds them (this one then runs unpinned, so that runs started side by side
    do not all put their grid on the same CPU). The locks (``flock`` on files in the temp folder) are
    released when the files are closed, or by the OS when the launching process ends."""
    plan = cpu_plan(scenario)
    if plan is None:
        return []
    import fcntl
    import tempfile

    held: list[Any] = []
    for cpu in sorted(plan.own.values()):
        fh = open(Path(tempfile.gettempdir()) / f"cosim-own-cpu{cpu}.lock", "a")  # noqa: SIM115 (held open)
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            for h in held:
                h.close()
            return None
        held.append(fh)
    return held


def _install_signal_handlers() -> None:
    # Ctrl-C reaches every process of the group, and `cosim run` forwards it to its children as well: the
    # second delivery must not cut the shutdown the first one started (final batches, files). A signal more
    # than REPEAT_SIGNAL_S later interrupts again.
    first: list[float] = []

    def raise_interrupt(signum: int, frame: object) -> None:
        now = time.monotonic()
        if first and now - first[0] < REPEAT_SIGNAL_S:
            return
        first[:] = [now]
        raise KeyboardInterrupt(signal.Signals(signum).name)

    signal.signal(signal.SIGTERM, raise_interrupt)
    signal.signal(signal.SIGINT, raise_interrupt)


def run_federate(
    scenario_path: Path,
    name: str,
    run_id: str,
    *,
    connect: list[str],
    listen: list[str],
    out_dir: Path,
    mode: str = "peer",
) -> int:
    """Body of ``cosim federate``: returns the process exit code."""
    from federates.apps.base import run_app
    from federates.bus.zenoh_transport import ZenohConfig, ZenohTransport
    from federates.engine.federate import Federate

    scenario = parse_scenario(read_document(scenario_path), source=str(scenario_path), deep=False)
    app = build_app(scenario, name, out_dir)
    spec = _spec_for(scenario, name)
    lower_priority(spec.nice)
    if spec.kind == "exec":  # (an external program: it replaces this process, keeping the nice value)
        from federates.launch.external import exec_federate

        return exec_federate(name, run_id, spec, app.params, timeout_ns=scenario.timeout, mode=mode,
                             connect=connect, listen=listen, out_dir=out_dir)
    plan = cpu_plan(scenario)
    pin_threads(plan, recorder=spec.kind == "recorder")
    idle = spec.kind == "recorder" and recorder_idle(scenario)
    short = spec.kind == "recorder" and spec.nice > 0 and not idle
    _install_signal_handlers()
    transport = ZenohTransport(ZenohConfig(mode=mode, connect=tuple(connect), listen=tuple(listen)))
    try:
        with Federate(
            name,
            run_id=run_id,
            transport=transport,
            period=spec.period,
            offset=spec.offset,
            same_time=spec.same_time,
            timeout=scenario.timeout / SECOND,
            role=getattr(app, "role", "federate"),
            join_timeout=join_timeout_s(scenario),
        ) as fed:
            def on_executing() -> None:  # once started: zenoh's threads of every connection exist
                pin_threads(plan, name, main_only=True)  # (they stay on the shared CPUs)
                if idle:  # (they keep the nice value)
                    enter_idle_class()
                elif short:  # (all its threads: zenoh's wake for every batch too)
                    shorten_slices(RECORDER_SLICE_NS)

            prof_dir = os.environ.get("COSIM_PROFILE_DIR")
            if prof_dir:  # developer aid: per-federate cProfile dumps for bench/ profiles
                import cProfile

                # (COSIM_PROFILE_CLOCK=cpu: the main thread's CPU time, so waits and preemption do not count)
                clock = time.thread_time if os.environ.get("COSIM_PROFILE_CLOCK") == "cpu" else time.perf_counter
                prof = cProfile.Profile(clock)
                try:
                    prof.runcall(run_app, app, fed, on_executing)
                finally:
                    prof.dump_stats(str(Path(prof_dir) / f"{name}.prof"))
            else:
                run_app(app, fed, on_executing)
    except FederateFailed as exc:
        print(f"cosim federate {name}: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"cosim federate {name}: interrupted", file=sys.stderr)
        return 130
    finally:
        transport.close()
    return 0


def run_coordinator(
    scenario_path: Path,
    run_id: str,
    *,
    listen: list[str],
    connect: list[str],
    progress: bool,
    join_timeout: float,
    mode: str = "peer",
) -> int:
    """Body of ``cosim coordinator``: returns the process exit code."""
    from federates.bus.zenoh_transport import ZenohConfig, ZenohTransport
    from federates.engine.coordinator import Coordinator

    scenario = parse_scenario(read_document(scenario_path), source=str(scenario_path), deep=False)
    pin_threads(cpu_plan(scenario))
    _install_signal_handlers()

    def report(event: dict[str, Any]) -> None:
        if progress:
            print(json.dumps(event), flush=True)

    try:
        transport = ZenohTransport(ZenohConfig(mode=mode, listen=tuple(listen), connect=tuple(connect)))
    except CosimError as exc:
        report({"event": "bind_failed", "reason": str(exc)})
        raise
    report({"event": "listening", "endpoints": listen})

    coord = Coordinator(
        run_id=run_id,
        transport=transport,
        expected=participants(scenario),
        stop_time=scenario.stop_time,
        join_timeout=join_timeout,
        progress=report,
    )
    if progress:
        _watch_exits(coord)
    try:
        outcome = coord.run()
    except KeyboardInterrupt:
        coord.abort("the coordinator was interrupted (SIGINT/SIGTERM)")
        report({"event": "end", "ok": False, "federate": "_coord", "reason": "interrupted"})
        transport.close()
        return 130
    report(
        {
            "event": "end",
            "ok": outcome.ok,
            "federate": outcome.federate,
            "reason": outcome.reason,
            "wall_s": outcome.wall_s,
            "wall_ns": time.time_ns(),
            "cpu_s": outcome.cpu_s,
        }
    )
    transport.close()
    if not outcome.ok:
        print(f"cosim coordinator: run {run_id} aborted: {outcome.reason}", file=sys.stderr)
        return 1
    return 0


def _watch_exits(coord: Any) -> None:
    """With ``--progress`` (``cosim run``'s coordinator) the launcher writes on our stdin a line
    ``{"k": "exited", "who": NAME, "code": N}`` for each federate process of the launch that exits; other
    lines, and a stdin that is a terminal, are ignored."""
    if sys.stdin is None or sys.stdin.isatty():
        return

    def read() -> None:
        with contextlib.suppress(OSError, ValueError):
            for line in sys.stdin:
                try:
                    msg = json.loads(line)
                except ValueError:
                    continue
                if isinstance(msg, dict) and msg.get("k") == "exited" and isinstance(msg.get("code"), int):
                    coord.process_exited(str(msg.get("who")), msg["code"])

    threading.Thread(target=read, daemon=True, name="cosim-exits").start()


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class LaunchResult:
    ok: bool
    run_id: str
    out_dir: Path
    reason: str = ""
    federate: str | None = None
    wall_s: float = 0.0
    exec_wall_s: float = 0.0
    exit_codes: dict[str, int] = field(default_factory=dict)
    stderr: dict[str, str] = field(default_factory=dict)
    end_wall_ns: int = 0
    cpu_s: dict[str, dict[str, Any]] = field(default_factory=dict)  # per federate: process, main_thread, nice, cpus
    interrupted: bool = False  # SIGINT/SIGTERM to the launch (cosim run exits 130)


#: "0": the federates of a local launch listen on TCP loopback instead of unix sockets (see `local_link_dir`)
UNIX_LINKS_ENV = "COSIM_UNIX_LINKS"


def local_link_dir(scenario: Scenario) -> str | None:
    """A new private folder for the federates' unix-socket listeners of one local launch, or None for TCP.

    On one machine the federates' links to each other (grid ↔ DAC every step, the batches to the recorder) go
    through unix sockets: the kernel's TCP/IP loopback path costs zenoh's thread more CPU per message
    (bench/RESULTS.md, "Runtime choices"). The
    coordinator keeps its TCP endpoint (others may ``--connect`` to it). Not on Windows, not with bus security
    (TLS and logins are configured for TCP endpoints), not with ``COSIM_UNIX_LINKS=0``.
    """
    if sys.platform == "win32" or scenario.bus is not None or os.environ.get(UNIX_LINKS_ENV, "1") == "0":
        return None
    return link_dir()  # (None: no writable temporary folder; TCP works anyway)


def launch(
    scenario: Scenario,
    document: dict[str, Any],
    out_dir: Path,
    *,
    run_id: str | None = None,
    on_progress: Callable[[int, int, float], None] | None = None,
    grace_s: float = 10.0,
    python: str = sys.executable,
    connect: Sequence[str] = (),
    cpu_pinning: bool = True,
) -> LaunchResult:
    """Start the coordinator and all federates as processes and wait for the run to finish.

    ``cpu_pinning=False`` turns the scenario's ``own_core`` off for this run (parallel launches); it is also
    off while another launch on this machine holds those CPUs (`claim_own_cores`).
    ``connect``: extra zenoh endpoints (a router, another host) every process also connects to, so that
    processes outside this launch can see the run's traffic (``cosim replay --connect``).
    """
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ScenarioError(f"--out {out_dir}: cannot create the folder ({exc.strerror or exc}); choose another "
                            "folder with --out") from None
    run_id = run_id or f"{scenario.name}-{secrets.token_hex(4)}".replace("_", "-")
    resolved = out_dir / "scenario.resolved.json"
    resolved.write_text(json.dumps(document, indent=1, sort_keys=False))
    base = [python, "-m", "federates.cli"]
    extra = [arg for ep in connect for arg in ("--connect", ep)]
    env = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", **os.environ,
           "PYTHONUNBUFFERED": "1"}
    user_paths = search_paths()  # the scenario's folder: where its module:Class kinds are imported from
    if user_paths:
        env["PYTHONPATH"] = os.pathsep.join([*user_paths, *filter(None, [env.get("PYTHONPATH")])])
    claimed = claim_own_cores(scenario) if cpu_pinning else []
    if not cpu_pinning or claimed is None:  # (None: another launch on this machine holds the own_core CPUs)
        env[CPU_PIN_ENV] = "0"
    t0 = time.monotonic()
    join_timeout = join_timeout_s(scenario)
    topology = bus_topology(scenario, extra_connect=bool(connect))
    from federates.bus.zenoh_transport import ENV_LEASE

    env.setdefault(ENV_LEASE, str(lease_ms(scenario, topology)))  # (a user's own setting is kept)
    sup = _Supervisor(grace_s)
    with sup.signals():
        try:
            return _launch(scenario, resolved, out_dir, run_id, on_progress, base, extra, env, claimed, t0,
                           join_timeout, sup, topology)
        finally:
            sup.kill_all()  # (whatever went wrong in here: no child outlives the launch)
            for held in claimed or []:  # every child has exited: the next launch may pin its grid
                held.close()


#: after a failed run, how long the federates have to exit by themselves (the abort reached them) before
#: they get SIGINT: one that was still starting when the abort was sent never saw it
ABORT_EXIT_S = 1.5
#: how long the coordinator has to report the end after it was told that a federate's process exited (it
#: answers in ms; the bound only keeps a coordinator that runs but does not answer from holding the launch)
COORD_REPLY_S = 5.0
_POLL_S = 0.05
#: how often the launcher looks for a stopped federate process (reading /proc/<pid>/stat of each)
_STOPPED_POLL_S = 0.5


class _Supervisor:
    """The launching process's view of its children: their exits, the coordinator's reports on stdout (read by
    a thread, so that a stalled coordinator never blocks the launch), SIGINT/SIGTERM to the launch."""

    def __init__(self, grace_s: float) -> None:
        import queue

        self.grace_s = grace_s
        self.lines: queue.Queue[str | None] = queue.Queue()
        self.procs: dict[str, subprocess.Popen[str]] = {}
        self.signal: str | None = None

    @contextlib.contextmanager
    def signals(self) -> Any:
        """SIGINT and SIGTERM set `signal` (the launch then stops its children cleanly) instead of raising."""
        if threading.current_thread() is not threading.main_thread():
            yield
            return

        def note(signum: int, frame: object) -> None:
            self.signal = self.signal or signal.Signals(signum).name

        previous = {sig: signal.signal(sig, note) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)

    def follow(self, stream: Any) -> None:
        """Read ``stream`` (the coordinator's stdout) into a new `lines` queue."""
        import queue

        lines: queue.Queue[str | None] = queue.Queue()
        self.lines = lines

        def read() -> None:
            with contextlib.suppress(ValueError, OSError):  # (closed under us at the end)
                for line in stream:
                    lines.put(line)
            lines.put(None)

        threading.Thread(target=read, daemon=True).start()

    def next_line(self, timeout: float) -> str | None:
        """The coordinator's next line; "" when none came within ``timeout``; None at its end of output."""
        import queue

        try:
            return self.lines.get(timeout=timeout)
        except queue.Empty:
            return ""

    def send(self, sig: int, names: Sequence[str] | None = None) -> None:
        for name, p in self.procs.items():
            if (names is None or name in names) and p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    p.send_signal(sig)

    def kill_all(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    p.kill()
                with contextlib.suppress(subprocess.TimeoutExpired):
                    p.wait(timeout=5)


ROUTER_START_S = 60.0  # the router is the first process of the launch: it starts on an idle machine


def _start_router(
    base: list[str], env: dict[str, str], link_dir: str | None, sup: _Supervisor
) -> tuple[subprocess.Popen[str], str]:
    """Start the launch's zenoh router (topology ``router``); returns it and the endpoint clients connect to.

    It listens on a unix socket in the launch's private link folder (TCP loopback costs more CPU per message),
    else on a free loopback TCP port, retried when another process took the port first."""
    import queue

    last = ""
    for _attempt in range(5):
        endpoint = f"unixsock-stream/{link_dir}/router.sock" if link_dir else f"tcp/127.0.0.1:{free_port()}"
        proc = subprocess.Popen([*base, "router", "--listen", endpoint, "--launched"], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        sup.procs = {"router": proc}
        first: queue.Queue[str] = queue.Queue()
        assert proc.stdout is not None
        threading.Thread(target=_first_line, args=(proc.stdout, first), daemon=True).start()
        try:
            line = first.get(timeout=ROUTER_START_S)
        except queue.Empty:
            line = ""
        if line.startswith("router listening"):
            return proc, endpoint
        silent = not line and proc.poll() is None  # (no word at all: not a port race, do not retry)
        proc.kill()
        _, err = proc.communicate(timeout=30)
        last = (err or "").strip().splitlines()[-1] if (err or "").strip() else "no output"
        if silent:
            break
    raise CosimError(f"the launch's zenoh router did not start (last tried {endpoint}): {last}")


def _first_line(stream: Any, into: Any) -> None:
    with contextlib.suppress(ValueError, OSError):
        into.put(stream.readline())


def _stop_router(router: subprocess.Popen[str]) -> int:
    """SIGTERM (the router closes its session and exits 0), SIGKILL if it has not within 5 s; its exit code."""
    if router.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            router.send_signal(signal.SIGTERM)
        try:
            router.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            router.kill()
            router.wait()
    return router.returncode


def _stopped(pid: int) -> bool:
    """Whether the process is stopped (SIGSTOP, a debugger): Linux's /proc; False where it cannot tell."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rpartition(")")[2].split()[:1] in (["T"], ["t"])


LOGS_DIR = "logs"


def _open_logs(out_dir: Path, names: list[str]) -> dict[str, Any]:
    """``<out>/logs/<name>.log`` for each federate, opened for appending and line-buffered: the federate's
    stdout goes there directly (its own buffering: Python flushes print output when its buffer fills or the
    process ends, at once with ``flush=True``), and the launcher adds each stderr line as it reads it. The
    folder's ``*.log`` files are removed first, so it holds this run's federates' logs only. A folder that
    cannot be written gives no logs (the run does not depend on them; stderr still reaches the failure
    report)."""
    folder = out_dir / LOGS_DIR
    logs: dict[str, Any] = {}
    try:
        folder.mkdir(parents=True, exist_ok=True)
        for old in folder.glob("*.log"):  # (only the logs a launch writes: --out may be a folder of the user's)
            old.unlink(missing_ok=True)
        for name in names:
            logs[name] = open(folder / f"{name}.log", "a", buffering=1, encoding="utf-8")  # noqa: SIM115
    except OSError:
        for log in logs.values():
            log.close()
        return {}
    return logs


def _exit_text(code: int) -> str:
    if code < 0:
        with contextlib.suppress(ValueError):
            return f"was killed by {signal.Signals(-code).name}"
    return f"exited with code {code}"


def _launch(
    scenario: Scenario,
    resolved: Path,
    out_dir: Path,
    run_id: str,
    on_progress: Callable[[int, int, float], None] | None,
    base: list[str],
    extra: list[str],
    env: dict[str, str],
    claimed: list[Any] | None,
    t0: float,
    join_timeout: float,
    sup: _Supervisor,
    topology: str = "peer",
) -> LaunchResult:
    grace_s = sup.grace_s
    link_dir = local_link_dir(scenario)
    router: subprocess.Popen[str] | None = None
    mode: list[str] = []
    if topology == "router":
        router, router_ep = _start_router(base, env, link_dir, sup)
        mode = ["--mode", "client"]
    for _attempt in range(5):
        # free_port() releases the port before the coordinator binds it, so another process may take it in
        # between; the coordinator reports "listening" or "bind_failed", and we retry with a new port.
        endpoint = router_ep if router is not None else f"tcp/127.0.0.1:{free_port()}"
        where = ["--connect", endpoint] if router is not None else ["--listen", endpoint]
        coord = subprocess.Popen(
            [*base, "coordinator", "--scenario", str(resolved), "--run-id", run_id, *where, *mode,
             "--progress", "--join-timeout", str(join_timeout), *extra],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
        )
        sup.procs = {"coordinator": coord, **({"router": router} if router is not None else {})}
        sup.follow(coord.stdout)
        first = sup.next_line(60.0)
        try:
            if first and json.loads(first).get("event") == "listening":
                break
        except ValueError:
            pass
        if first == "" or sup.signal:  # (no word within a minute: not a port race)
            sup.kill_all()
            break
        coord.communicate(timeout=30)
    else:
        raise CosimError(f"the coordinator could not bind a loopback port (last tried {endpoint})")
    if sup.signal or not first:
        sup.kill_all()
        if sup.signal:
            return LaunchResult(False, run_id, out_dir, f"interrupted by {sup.signal}", None,
                                time.monotonic() - t0, interrupted=True)
        err = coord.stderr.read() if coord.stderr else ""
        raise CosimError(f"the coordinator did not start listening within 60 s: {err.strip()[-300:] or '?'}")
    procs: dict[str, subprocess.Popen[str]] = {}
    logs = _open_logs(out_dir, participants(scenario))
    for k, name in enumerate(participants(scenario)):
        listen = ["--listen", f"unixsock-stream/{link_dir}/{k}.sock"] if link_dir and router is None else []
        procs[name] = subprocess.Popen(
            [
                *base,
                "federate",
                name,
                "--scenario",
                str(resolved),
                "--run-id",
                run_id,
                "--connect",
                endpoint,
                *listen,
                "--out",
                str(out_dir),
                *mode,
                *extra,
            ],
            stdout=logs.get(name, subprocess.DEVNULL),
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        sup.procs[name] = procs[name]
    errs: dict[str, list[str]] = {n: [] for n in [*procs, "coordinator"]}
    cpu = ChildCpu({n for n, f in scenario.federates.items() if n in procs and f.kind == "exec"})  # (see childcpu)

    def drain(name: str, stream: Any) -> None:
        log = logs.get(name)
        with contextlib.suppress(ValueError, OSError):
            for line in stream:
                errs[name].append(line)
                if log is not None:
                    try:
                        log.write(line)
                    except (OSError, ValueError):  # (a full disk: the log stops, the draining must not)
                        log = None

    threads = [threading.Thread(target=drain, args=(n, p.stderr), daemon=True) for n, p in procs.items()]
    threads.append(threading.Thread(target=drain, args=("coordinator", coord.stderr), daemon=True))
    if router is not None:
        errs["router"] = []
        threads.append(threading.Thread(target=drain, args=("router", router.stderr), daemon=True))
    for th in threads:
        th.start()
    end: dict[str, Any] = {}
    times: dict[str, int] = {}
    started: float | None = None
    interrupted: str | None = None
    told: dict[str, float] = {}  # federates whose exit the coordinator was told about, and when
    culprit_seen: tuple[str, str] | None = None  # what the launcher itself saw go wrong: (who, why)
    seen_wall_ns = 0
    checked = 0.0  # when the children were last checked (monotonic s)
    stop_checked = 0.0  # when the federates were last checked for a stopped process (monotonic s)
    while True:
        if sup.signal:
            interrupted = sup.signal
            # (the coordinator aborts the run naming the interrupt; each child stops; the router, which carries
            # the abort, is stopped last)
            sup.send(signal.SIGINT, [n for n in sup.procs if n != "router"])
            break
        line = sup.next_line(_POLL_S)
        if line is None:  # the coordinator's output ended: it exited (or closed it)
            break
        now = time.monotonic()
        if line:
            try:
                ev = json.loads(line)
            except ValueError:
                continue
            kind = ev.get("event") or ev.get("k")
            if kind == "progress":
                if started is None:
                    started = time.monotonic()
                times[ev["name"]] = int(ev["t"])
                sim = min(t for n, t in times.items() if n != RECORDER) if times else 0
                if on_progress:
                    on_progress(sim, scenario.stop_time, time.monotonic() - (started or t0))
            elif kind == "end":
                end = ev
                break
            if now - checked < _POLL_S:  # (a busy stream of reports must not starve the checks below)
                continue
        checked = now
        if router is not None and (router.poll() is not None or _stopped(router.pid)):
            how = "is stopped (SIGSTOP?)" if router.returncode is None else _exit_text(router.returncode)
            culprit_seen = ("router", f"the launch's zenoh router {how}: every federate lost the bus")
            coord.kill()  # (the coordinator cannot reach anyone to abort; the federates abort on its lost token)
            router.kill()
            seen_wall_ns = time.time_ns()
            break
        if _stopped(coord.pid):
            culprit_seen = ("coordinator", "the coordinator process is stopped (SIGSTOP?): the run cannot go on")
            coord.kill()  # (a stopped process ends only by SIGKILL; its token vanishes and every federate aborts)
            seen_wall_ns = time.time_ns()
            break
        if culprit_seen is None and now - stop_checked >= _STOPPED_POLL_S:
            # a stopped federate (SIGSTOP) would be named only after the transport lease, which a large launch
            # grows to many seconds; on this machine its state says so at once. It ends only by SIGKILL (its
            # links close and the coordinator is told of the exit below), and the report names the stop.
            stop_checked = now
            stopped = next((n for n, p in procs.items() if p.returncode is None and _stopped(p.pid)), None)
            if stopped is not None:
                culprit_seen = (stopped, f"{stopped}'s process is stopped (SIGSTOP?): the run cannot go on")
                seen_wall_ns = time.time_ns()
                procs[stopped].kill()
        for name, p in procs.items():
            with cpu.reaping({name: p}):
                code = p.poll()
            if code is None or name in told:
                continue
            told[name] = now
            # the coordinator names it at once instead of waiting for its liveliness token to vanish (which
            # during start-up it may never have declared)
            with contextlib.suppress(OSError, ValueError):
                assert coord.stdin is not None
                coord.stdin.write(json.dumps({"k": "exited", "who": name, "code": code}) + "\n")
                coord.stdin.flush()
        late = [n for n, t in told.items() if procs[n].returncode != 0 and now - t > COORD_REPLY_S]
        if late:  # (the coordinator runs but does not answer: the first exit is the failure to report)
            culprit_seen = (late[0], f"{late[0]}'s process {_exit_text(procs[late[0]].returncode)}; the "
                            f"coordinator did not report the end of the run within {COORD_REPLY_S:.0f} s of it")
            coord.kill()
            seen_wall_ns = time.time_ns()
            break
    own_interrupt = end.get("federate") == COORD_NAME and end.get("reason") == "interrupted"
    if interrupted is None and (sup.signal or own_interrupt):
        # Ctrl-C in a terminal reaches every process of the group at once: the coordinator's report of its own
        # interrupt can come before the launch's handler ran
        interrupted = sup.signal or "SIGINT"
    codes = _await_children(sup, coord, procs, errs, end, grace_s, interrupted=interrupted is not None,
                            executing=started is not None, cpu=cpu)
    if router is not None:  # (last: the federates' final messages and the abort travel through it)
        codes["router"] = _stop_router(router)
    for th in threads:
        th.join(timeout=1.0)
    for log in logs.values():
        with contextlib.suppress(OSError):
            log.close()
    if link_dir:
        shutil.rmtree(link_dir, ignore_errors=True)
    for p in [coord, *procs.values(), *([router] if router is not None else [])]:
        for stream in (p.stdin, p.stdout, p.stderr):
            if stream is not None:
                with contextlib.suppress(OSError):
                    stream.close()
    wall = time.monotonic() - t0
    exec_wall = float(end.get("wall_s") or 0.0)
    stderr = {n: "".join(v) for n, v in errs.items() if v}
    if interrupted:
        return LaunchResult(False, run_id, out_dir, f"interrupted by {interrupted}", None, wall, exec_wall, codes,
                            stderr, interrupted=True)
    ok = bool(end.get("ok")) and all(c == 0 for c in codes.values())
    reason = str(end.get("reason") or "")
    culprit = end.get("federate")
    if culprit == COORD_NAME:
        culprit = "coordinator"
    if culprit_seen is not None:
        culprit, reason = culprit_seen
    elif not end:
        code = codes.get("coordinator")
        how = _exit_text(code) if code is not None else "ended"
        last = stderr.get("coordinator", "").strip().splitlines()[-1:]
        reason = f"the coordinator {how} without reporting the end of the run" + (f": {last[0]}" if last else "")
        culprit = "coordinator"
    elif ok is False and not culprit:
        bad = [n for n, c in codes.items() if c != 0]
        culprit = bad[0] if bad else None
        if culprit and not reason:
            last = stderr.get(culprit, "").strip().splitlines()[-1:]
            reason = last[0] if last else ""
    return LaunchResult(
        ok, run_id, out_dir, reason, culprit, wall, exec_wall, codes, stderr,
        # (when the launcher itself found the failure, that moment; else the coordinator's report)
        int(seen_wall_ns or end.get("wall_ns") or time.time_ns()), cpu.report(dict(end.get("cpu_s") or {})),
    )


def _await_children(
    sup: _Supervisor,
    coord: subprocess.Popen[str],
    procs: dict[str, subprocess.Popen[str]],
    errs: dict[str, list[str]],
    end: dict[str, Any],
    grace_s: float,
    *,
    interrupted: bool,
    executing: bool,
    cpu: ChildCpu | None = None,
) -> dict[str, int]:
    """Wait for every child to exit, bounded: after a failed run the stragglers get SIGINT (the recorder, once
    the run was ``executing``, only after it had time to drain and finalise), and whoever is left at the end of
    the grace period SIGKILL."""
    from federates.engine.record_stream import ABORT_DRAIN_SECONDS

    start = time.monotonic()
    failed = not end.get("ok")
    drain = ABORT_DRAIN_SECONDS + 2.0 if executing else 0.0
    nudge = {n: start + ABORT_EXIT_S + (drain if n == RECORDER else 0.0) for n in procs}
    everyone = {"coordinator": coord, **procs}
    cpu = cpu or ChildCpu(set())
    codes: dict[str, int] = {}
    while len(codes) < len(everyone):
        now = time.monotonic()
        for name, p in everyone.items():
            if name in codes:
                continue
            with cpu.reaping({name: p}):
                code = p.poll()
            if code is not None:
                codes[name] = code
                continue
            # the recorder may still be writing what it buffered (everything up to an abort): give it longer
            limit = start + grace_s + (20.0 if name == RECORDER else 0.0)
            if now > limit:
                p.kill()
                with cpu.reaping({name: p}):
                    codes[name] = p.wait()
                errs[name].append(f"killed after not exiting within {limit - start:.0f} s of the end of the run\n")
            elif failed and not interrupted and name in nudge and now > nudge[name]:
                del nudge[name]
                with contextlib.suppress(ProcessLookupError):
                    p.send_signal(signal.SIGINT)
        if len(codes) < len(everyone):
            waiting_name, waiting = next((n, p) for n, p in everyone.items() if n not in codes)
            with cpu.reaping({waiting_name: waiting}), contextlib.suppress(subprocess.TimeoutExpired):
                waiting.wait(timeout=_POLL_S)
    return {"coordinator": codes["coordinator"], **{n: codes[n] for n in procs}}


def describe_failure(res: LaunchResult) -> str:
    who = f"federate '{res.federate}'" if res.federate else "the run"
    detail = res.stderr.get(res.federate or "", "").strip().splitlines()
    tail = f"\n  last error output of {res.federate}: {detail[-1]}" if detail else ""
    log = res.out_dir / LOGS_DIR / f"{res.federate}.log" if res.federate else None
    if log is not None and log.is_file() and log.stat().st_size:
        tail += f"\n  all of its output: {log}"
    return f"{who} failed: {res.reason}{tail}"


def ensure_ok(res: LaunchResult) -> None:
    if not res.ok:
        raise CosimError(describe_failure(res))


__all__ += ["describe_failure", "ensure_ok", "format_time"]
