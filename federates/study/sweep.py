"""Parameter sweeps (``cosim sweep``): a scenario over the grid of one or more parameters, for several policies.

Every point of the cartesian product of the ``--param`` ranges is run once per policy (`POLICIES`: the DAC as
configured, no DAC, and the reference policy ``ideal``, which bounds what any set-point controller could do).
A scenario without DAC agents has one policy, ``none`` (run as configured). A scenario without
``meta.analysis`` gets, instead of the frequency metrics, the minimum, maximum and final value of every numeric
channel (`channel_metrics`), one column each after `SWEEP_COLUMNS`.
A point runs **in-process** (`simulate_inprocess`: the grid and its DAC agents in one process, no bus, no log;
about 3 s for the 20 s black start) when the scenario allows it (`inprocess_problem`), else over the bus as a
full recorded run (`run_scenario`, its own folder and run id). ``mode`` chooses; ``auto`` takes in-process
where possible and says which it took.

Output, in ``out``:

- ``sweep.csv``: one row per point and policy, the parameters first (`SWEEP_COLUMNS` after them);
- ``sweep.png``: for one parameter the nadir and the UF2 violation time against it, one line per policy; for
  two, a heatmap of the outcome per cell for each policy and of the nadir margin over no DAC; none for more;
- ``sweep_failed.csv`` when runs failed (then `SimulationError` after the rest is written);
- ``points/``: each point's result (JSON), so that ``resume`` skips what is done.

Rows are in the order of the grid (the first parameter slowest), then of the policies, whatever the number of
parallel jobs; in-process results are deterministic, so a sweep repeated gives the same CSV, also when its
points ran on a dask cluster (``cluster``: `cluster_executor`).
"""

from __future__ import annotations

import copy
import csv
import itertools
import json
import math
import multiprocessing
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor, ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from federates.errors import ScenarioError, SimulationError
from federates.scenario import apply_overrides, parse_scenario, read_document
from federates.study.experiments import POLICIES, apply_policy, inprocess_problem, simulate_inprocess

__all__ = [
    "CLUSTER_WAIT_S",
    "NO_DAC_POLICY",
    "SWEEP_COLUMNS",
    "SweepResult",
    "SweepSpec",
    "cluster_executor",
    "outcome_of",
    "parse_sweep",
    "run_sweep",
]

Mode = Literal["auto", "inprocess", "bus"]

#: the columns of sweep.csv after the swept parameters
SWEEP_COLUMNS = (
    "policy",
    "ok",
    "outcome",
    "nadir_hz",
    "nadir_t_s",
    "freq_max_hz",
    "uf2_violation_s",
    "uf2_longest_s",
    "band_violation_s",
    "band_violation_tol_s",
    "gfl_trips",
    "gfl_tripped",
    "dg_trips",
    "collapsed",
    "collapse_cause",
    "collapse_t_s",
    "wall_s",
    "failure",
)

NO_DAC_POLICY = "none"
"""The one policy of a scenario without DAC agents: run it as configured."""

#: outcome categories of a point, mildest first (`outcome_of`)
OUTCOMES = ("ok", "uf2_violation", "gfl_trip", "collapse")


@dataclass(frozen=True, slots=True)
class SweepSpec:
    """One swept parameter: dotted path into the scenario and its values (start..stop inclusive)."""

    path: str
    values: tuple[float, ...]

    @property
    def column(self) -> str:
        """CSV column name: the last path component (``rating_kva`` for a rating)."""
        return self.path.rsplit(".", 1)[-1]


def parse_sweep(text: str) -> SweepSpec:
    """``dotted.path=start:stop:step`` (stop included when it lies on the grid) -> `SweepSpec`."""
    path, eq, rng = text.partition("=")
    parts = rng.split(":")
    if not eq or not path or len(parts) != 3:
        raise ScenarioError(f"--param {text!r}: write dotted.path=start:stop:step, e.g. "
                            "federates.grid.params.gfm.gfm2.rating_kva=55:85:5")
    try:
        start, stop, step = (float(p) for p in parts)
    except ValueError:
        raise ScenarioError(f"--param {text!r}: start, stop and step must be numbers") from None
    if not all(math.isfinite(x) for x in (start, stop, step)):
        raise ScenarioError(f"--param {text!r}: start, stop and step must be finite")
    if not step > 0 or stop < start:
        raise ScenarioError(f"--param {text!r}: need step > 0 and stop >= start")
    n = math.floor((stop - start) / step + 1e-9) + 1
    values = tuple(round(start + i * step, 10) for i in range(n))
    return SweepSpec(path, values)


def _columns(specs: Sequence[SweepSpec]) -> list[str]:
    """Unique column names: the last path component, or as many trailing components as tell them apart."""
    for depth in range(1, max(len(s.path.split(".")) for s in specs) + 1):
        cols = [".".join(s.path.split(".")[-depth:]) for s in specs]
        if len(set(cols)) == len(cols):
            return cols
    raise ScenarioError(f"--param given twice for the same path: {[s.path for s in specs]}")


def _fmt(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else repr(v)


def outcome_of(row: dict[str, Any]) -> str:
    """The worst thing that happened in a run: collapse, a GFL trip, time below UF2, or none (`OUTCOMES`)."""
    if row.get("collapsed"):
        return "collapse"
    if (row.get("gfl_trips") or 0) > 0:
        return "gfl_trip"
    if (row.get("uf2_violation_s") or 0.0) > 0.0:
        return "uf2_violation"
    return "ok"


def _row(summary: dict[str, Any], wall_s: float) -> dict[str, Any]:
    gfl = summary.get("gfl_trips") or []
    row = {
        "ok": bool(summary.get("ok", True)),
        "nadir_hz": summary.get("freq_min_hz"),
        "nadir_t_s": summary.get("freq_min_t_s"),
        "freq_max_hz": summary.get("freq_max_hz"),
        "uf2_violation_s": summary.get("uf2_violation_s"),
        "uf2_longest_s": summary.get("uf2_longest_s"),
        "band_violation_s": summary.get("band_violation_s"),
        "band_violation_tol_s": summary.get("band_violation_tol_s"),
        "gfl_trips": len(gfl),
        "gfl_tripped": " ".join(sorted({t["name"] for t in gfl})),
        "dg_trips": len(summary.get("dg_trips") or []),
        "collapsed": bool(summary.get("collapsed")),
        "collapse_cause": summary.get("collapse_cause"),
        "collapse_t_s": summary.get("collapse_t_s"),
        "wall_s": round(wall_s, 2),
        "failure": summary.get("failure"),
    }
    row["outcome"] = outcome_of(row) if row["ok"] else "failed"
    return row


def _inprocess_point(doc: dict[str, Any], policy: str) -> dict[str, Any]:
    """One in-process point (in a worker process): the summary row, or the failure as a row."""
    t0 = time.perf_counter()
    try:
        summary = simulate_inprocess(doc, policy=policy)
    except Exception as exc:  # a point that fails is reported in sweep_failed.csv, the sweep goes on
        return _row({"ok": False, "failure": f"{type(exc).__name__}: {exc}"}, time.perf_counter() - t0)
    return _row(summary, time.perf_counter() - t0)


@dataclass(frozen=True, slots=True)
class SweepResult:
    """What `run_sweep` wrote: the CSV, the figure (None for more than two parameters), the mode it ran in."""

    csv_path: Path
    figure: Path | None
    mode: Literal["inprocess", "bus"]
    rows: tuple[dict[str, Any], ...]


def run_sweep(
    path: Path,
    specs: Sequence[SweepSpec],
    out: Path,
    sets: Sequence[str] = (),
    *,
    policies: Sequence[str] = ("dac", "nodac"),
    jobs: int = 1,
    mode: Mode = "auto",
    seed: int | None = None,
    retries: int = 1,
    resume: bool = False,
    cluster: str | None = None,
    on_progress: Callable[[int, int, str], None] | None = None,
) -> SweepResult:
    """Run every point of the grid of ``specs`` for each of ``policies``; write sweep.csv and its figure.

    ``jobs`` points run in parallel: worker processes in-process, launches side by side over the bus (each
    with its own run id, CPU pinning off). A failed bus run is retried ``retries`` times (runs are
    deterministic: a retry only repeats a failed start-up). ``on_progress(done, total, label)`` is called after
    each point. ``cluster``: a dask scheduler's address (``tcp://host:8786``): the in-process points run on its
    workers instead of local processes (`cluster_executor`; ``jobs`` does not apply). Raises `ScenarioError` on
    bad input before anything runs, `SimulationError` after writing the CSV and figure when points failed.
    """
    if not specs:
        raise ScenarioError("give at least one --param dotted.path=start:stop:step")
    if jobs < 1:
        raise ScenarioError(f"--jobs must be >= 1, got {jobs}")
    cols = _columns(specs)
    base = apply_overrides(read_document(path), list(sets))
    has_dac = any(isinstance(f, dict) and f.get("kind") == "dac" for f in (base.get("federates") or {}).values())
    allowed = POLICIES if has_dac else (NO_DAC_POLICY,)
    bad = [p for p in policies if p not in allowed]
    if bad or not policies:
        why = "" if has_dac else f" ({base.get('name', path.stem)} has no DAC agents: its one policy is 'none')"
        raise ScenarioError(f"--policy {bad or list(policies)}: use some of {', '.join(allowed)}{why}")
    if seed is not None:
        base["seed"] = seed
    problem = inprocess_problem(base)
    if mode == "inprocess" and problem:
        raise ScenarioError(f"--mode inprocess: {path} cannot run in-process: {problem}; use --mode bus")
    ran: Literal["inprocess", "bus"] = "inprocess" if mode != "bus" and problem is None else "bus"
    if cluster is not None and ran == "bus":
        why = problem or "--mode bus"
        raise ScenarioError(f"--cluster runs points in-process only, and {path} cannot ({why}); run it without "
                            "--cluster")
    points = list(itertools.product(*(s.values for s in specs)))
    docs: dict[tuple[float, ...], dict[str, Any]] = {}
    for values in points:  # every point validated before the first runs
        doc = apply_overrides(copy.deepcopy(base), [f"{s.path}={_fmt(v)}" for s, v in
                                                              zip(specs, values, strict=True)])
        for pol in policies:
            _with_policy(doc, pol)  # (raises for a scenario without DAC agents)
        parse_scenario(doc, source=f"{path} at {dict(zip(cols, values, strict=True))}",
                       deep=values == points[0])
        docs[values] = doc
    out.mkdir(parents=True, exist_ok=True)
    (out / "points").mkdir(exist_ok=True)
    cases = [(values, pol) for values in points for pol in policies]

    def name_of(values: tuple[float, ...], pol: str) -> str:
        return ",".join(f"{c}={_fmt(v)}" for c, v in zip(cols, values, strict=True)) + f"-{pol}"

    results: dict[tuple[tuple[float, ...], str], dict[str, Any]] = {}
    todo = []
    for values, pol in cases:
        done = out / "points" / f"{name_of(values, pol)}.json"
        if resume and done.exists():
            row = json.loads(done.read_text(encoding="utf-8"))
            if row.get("ok"):
                results[(values, pol)] = row
                continue
        todo.append((values, pol))
    total, finished = len(cases), len(results)
    if on_progress is not None:
        on_progress(finished, total, f"{ran}, {len(todo)} to run")

    def keep(values: tuple[float, ...], pol: str, row: dict[str, Any]) -> None:
        nonlocal finished
        results[(values, pol)] = row
        tmp = out / "points" / f".{name_of(values, pol)}.json.tmp"
        tmp.write_text(json.dumps(row, indent=1), encoding="utf-8")
        tmp.replace(out / "points" / f"{name_of(values, pol)}.json")
        finished += 1
        if on_progress is not None:
            on_progress(finished, total, name_of(values, pol))

    if ran == "inprocess":
        pool: Executor = (cluster_executor(cluster) if cluster is not None else
                          ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn")))
        with pool:
            futures = {pool.submit(_inprocess_point, _with_policy(docs[v], p), "dac" if p == NO_DAC_POLICY else p):
                       (v, p) for v, p in todo}  # ("dac": the agents as configured, here none)
            for fut in as_completed(futures):
                keep(*futures[fut], fut.result())
    else:
        from federates.study.session import run_scenario

        def one(case: tuple[tuple[float, ...], str]) -> dict[str, Any]:
            values, pol = case
            folder = out / name_of(values, pol)
            doc_path = out / "points" / f"{name_of(values, pol)}.scenario.json"
            doc_path.write_text(json.dumps(_with_policy(docs[values], pol)), encoding="utf-8")
            t0 = time.perf_counter()
            summary: dict[str, Any] = {}
            for _ in range(1 + retries):
                res, summary = run_scenario(doc_path, folder, [], progress=False, cpu_pinning=jobs == 1)
                if res.ok:
                    break
            row = _row({"ok": res.ok, **summary}, time.perf_counter() - t0)
            if res.ok and summary.get("freq_min_hz") is None and (folder / "run.mcap").exists():
                from federates.study.metrics import channel_metrics

                row.update(channel_metrics(folder / "run.mcap"))  # no meta.analysis: what the channels did
            return row

        with ThreadPoolExecutor(max_workers=jobs) as tpool:
            tfutures = {tpool.submit(one, case): case for case in todo}
            for tfut in as_completed(tfutures):
                keep(*tfutures[tfut], tfut.result())
    rows = tuple({**dict(zip(cols, values, strict=True)), "policy": pol, **{k: v for k, v in
                  results[(values, pol)].items() if k != "policy"}} for values, pol in cases)
    csv_path = out / "sweep.csv"
    failed = [r for r in rows if not r["ok"]]
    extra = sorted({k for r in rows for k in r if ":" in k})  # channel_metrics columns
    _write_csv(csv_path, cols, [r for r in rows if r["ok"]], extra)
    if failed:
        _write_csv(out / "sweep_failed.csv", cols, failed, extra)
    else:
        (out / "sweep_failed.csv").unlink(missing_ok=True)
    figure = None
    if len(specs) <= 2 and len(failed) < len(rows):
        from federates.study.plotting import PlotError, plot_sweep

        figure = out / "sweep.png"
        title = f"{base.get('name', path.stem)}: " + " × ".join(cols)
        try:
            plot_sweep(csv_path, figure, params=cols, title=title)
        except PlotError:  # (two parameters without frequency metrics): the CSV is the result
            figure = None
    if failed:
        raise SimulationError(f"{len(failed)} of {len(rows)} sweep points failed (listed in "
                              f"{out / 'sweep_failed.csv'}; the others are in {csv_path})")
    return SweepResult(csv_path, figure, ran, rows)


#: how long a sweep waits for the dask scheduler to answer and to have a worker, s
CLUSTER_WAIT_S = 30.0


def cluster_executor(address: str) -> Executor:
    """An executor of the dask scheduler at ``address`` (dask.distributed; ``pip install "cosim[cluster]"``):
    `concurrent.futures` futures computed on its workers, each of which must have this version of cosim
    installed (a point is `_inprocess_point` on the scenario document, which carries everything but the
    feeder files, and the shipped feeders are in the package). Calls are not pure (no caching by arguments).
    `ScenarioError` when nothing answers at ``address`` or it has no worker within `CLUSTER_WAIT_S`."""
    try:
        from distributed import Client
    except ImportError:
        raise ScenarioError('--cluster needs dask.distributed: pip install "cosim[cluster]"') from None
    if address.startswith("tcp://"):  # (a refused port fails at once; dask's client would retry it for the timeout)
        import socket

        host, _, port = address[len("tcp://"):].rpartition(":")
        try:
            with socket.create_connection((host.strip("[]"), int(port)), timeout=CLUSTER_WAIT_S):
                pass
        except (OSError, ValueError) as exc:
            raise ScenarioError(f"--cluster {address}: no dask scheduler answers there ({exc}); start one with "
                                f"`dask scheduler` and workers with `dask worker {address}`") from None
    try:
        client = Client(address, timeout=CLUSTER_WAIT_S)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ScenarioError(f"--cluster {address}: no dask scheduler answers there ({exc}); start one with "
                            f"`dask scheduler` and workers with `dask worker {address}`") from None
    try:
        client.wait_for_workers(1, timeout=CLUSTER_WAIT_S)
    except (OSError, TimeoutError) as exc:
        client.close()
        raise ScenarioError(f"--cluster {address}: the scheduler has no worker after {CLUSTER_WAIT_S:g} s ({exc}); "
                            f"start one with `dask worker {address}`") from None
    return _ClusterExecutor(client)


class _ClusterExecutor(Executor):
    """A dask client's executor (calls not pure: no caching by arguments) that closes the client when shut."""

    def __init__(self, client: Any) -> None:
        self.client, self.inner = client, client.get_executor(pure=False)

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Any:
        return self.inner.submit(fn, *args, **kwargs)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        self.inner.shutdown(wait=wait and not cancel_futures)
        self.client.close()


def _with_policy(doc: dict[str, Any], policy: str) -> dict[str, Any]:
    return doc if policy in ("dac", NO_DAC_POLICY) else apply_policy(copy.deepcopy(doc), policy)


def _cell(v: Any) -> str:
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return repr(round(v, 6))
    return "" if v is None else str(v)


def _write_csv(path: Path, cols: Iterable[str], rows: Sequence[dict[str, Any]], extra: Sequence[str] = ()) -> None:
    cols = list(cols)
    header = [*cols, *SWEEP_COLUMNS, *extra]
    tmp = path.with_name(f".{path.name}.tmp")
    with tmp.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for r in rows:
            w.writerow([_fmt(r[c]) if c in cols else _cell(r.get(c)) for c in header])
    tmp.replace(path)
