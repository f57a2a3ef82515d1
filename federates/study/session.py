"""``cosim run`` end to end: resolve the scenario, launch, show progress, summarise the recorded log."""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from federates.engine.timing import SECOND
from federates.errors import CosimError, ScenarioError
from federates.launch.outdir import claim_output, write_atomically
from federates.launch.runner import LaunchResult, describe_failure, launch
from federates.scenario import apply_overrides, parse_scenario, read_document
from federates.scenario.cost import cost_warning

__all__ = ["prepare", "realtime_factor", "run_prepared", "run_scenario", "summarize_run"]


def prepare(
    path: Path, sets: list[str], *, seed: int | None = None, no_dac: bool = False
) -> tuple[Any, dict[str, Any]]:
    """Read, override (``--set``, ``--seed``, ``--no-dac``) and validate a scenario."""
    doc = read_document(path)
    doc = apply_overrides(doc, list(sets))
    if seed is not None:
        if seed < 0:
            raise ScenarioError(f"--seed must be >= 0, got {seed}")
        doc["seed"] = seed
    if no_dac:
        feds = doc.get("federates") or {}
        dacs = [n for n, f in feds.items() if isinstance(f, dict) and f.get("kind") == "dac"]
        if not dacs:
            raise ScenarioError(f"--no-dac: scenario {path} has no federate of kind 'dac'")
        for n in dacs:
            feds[n].setdefault("params", {})["enabled"] = False
    return parse_scenario(doc, source=str(path)), doc


def realtime_factor(stop_ns: int, wall_s: float) -> float | None:
    """Simulated seconds per wall-clock second of the run's execution, to 0.01 (None without a wall time)."""
    return round(stop_ns / SECOND / wall_s, 2) if wall_s else None


def summarize_run(res: LaunchResult, scenario: Any, *, dac: bool | None = None) -> dict[str, Any]:
    """Build summary.json from the recorded log (the log is the source of truth, not the processes)."""
    summary: dict[str, Any] = {
        "scenario": scenario.name,
        "run_id": res.run_id,
        "ok": res.ok,
        "dac": dac,
        "seed": scenario.seed,
        "sim_s": scenario.stop_time / SECOND,
        "wall_s": round(res.exec_wall_s, 3),
        "total_wall_s": round(res.wall_s, 3),
        "realtime_factor": realtime_factor(scenario.stop_time, res.exec_wall_s),
    }
    if res.cpu_s:
        # where the CPU went: the federate with the most main-thread CPU per simulated second bounds the speed
        summary["cpu_s"] = res.cpu_s
    log = res.out_dir / "run.mcap"
    if scenario.record and log.exists():
        from federates.recording.mcaplog import summarize

        s = summarize(log)
        summary["messages"] = sum(c.message_count for c in s.channels if not c.topic.endswith("/@time"))
        summary["records"] = s.message_count
        end = next((m.data for m in s.metadata if m.name == "end"), {})
        if end.get("missing_batches"):  # (the log lacks these frames: federates.apps.recorder.missing_batches)
            summary["missing_batches"] = json.loads(end["missing_batches"])
        summary["steps"] = max((c.message_count for c in s.channels if c.topic.endswith("/@time")), default=0)
        analysis = scenario.meta.get("analysis")
        if analysis:
            from federates.study.metrics import analyse

            summary.update(analyse(log, scenario))
        elif s.message_count:  # no paper metrics: the generic figure of whatever the federates published
            from federates.study.plotting import PlotError, plot_run

            try:
                summary["figure"] = str(plot_run(log, log.parent / "figure.png",
                                                 title=f"{scenario.name} ({log.parent.name})").path)
            except PlotError as exc:  # (a log of strings only): the run is fine, it has no figure
                summary["figure_skipped"] = str(exc)
    if not res.ok:
        summary["failure"] = describe_failure(res)
        summary["interrupted"] = res.interrupted
        if res.end_wall_ns:  # when the failure was found (the coordinator or the launcher), ns since the epoch
            summary["end_wall_ns"] = res.end_wall_ns
    return summary


def run_scenario(
    path: Path,
    out: Path | None,
    sets: list[str],
    *,
    seed: int | None = None,
    no_dac: bool = False,
    progress: bool = True,
    cpu_pinning: bool = True,
    live: int | None = None,
    announce: Callable[[str], None] | None = None,
    label: str | None = None,
) -> tuple[LaunchResult, dict[str, Any]]:
    """Run a scenario over the bus into ``out`` (default ``runs/<name>[-nodac]``) and write summary.json;
    ``label`` names the run on its progress bar (default: the scenario's name, "(no DAC)" with ``no_dac``);
    ``live``/``announce`` as `run_prepared`."""
    scenario, doc = prepare(path, sets, seed=seed, no_dac=no_dac)
    out_dir = out or Path("runs") / (scenario.name + ("-nodac" if no_dac else ""))
    has_dac = any(f.kind == "dac" for f in scenario.active().values())
    dac_on = None if not has_dac else not no_dac
    return run_prepared(
        scenario, doc, out_dir, dac=dac_on, progress=progress, cpu_pinning=cpu_pinning, live=live, announce=announce,
        label=label or scenario.name + (" (no DAC)" if no_dac else ""),
    )


def run_prepared(
    scenario: Any,
    doc: dict[str, Any],
    out_dir: Path,
    *,
    dac: bool | None = None,
    progress: bool = True,
    cpu_pinning: bool = True,
    live: int | None = None,
    announce: Callable[[str], None] | None = None,
    label: str | None = None,
) -> tuple[LaunchResult, dict[str, Any]]:
    """Launch a validated scenario into ``out_dir`` (held by this run alone, `claim_output`) and write
    summary.json (atomically, after removing the previous run's) and a Foxglove layout for its log
    (`federates.study.layouts`); ``live``: serve the run over the Foxglove WebSocket protocol on that port
    (`federates.study.live`), saying where through ``announce``; ``label`` names the progress bar (default:
    the scenario's name)."""
    warning = cost_warning(scenario)
    if warning:
        print(warning, file=sys.stderr)
    with claim_output(out_dir):
        # a summary beside this run's log must describe this run: the previous one's goes now
        (out_dir / "summary.json").unlink(missing_ok=True)
        if live is not None and scenario.record:
            from federates.study.live import LiveView

            with LiveView(out_dir / "run.mcap", port=live) as view:
                if announce is not None:
                    announce(f"live: {view.url} (Foxglove: Open connection -> Foxglove WebSocket)")
                res = _launch_with_progress(
                    scenario, doc, out_dir, progress=progress, cpu_pinning=cpu_pinning, name=label or scenario.name)
                summary = summarize_run(res, scenario, dac=dac)
            summary["live"] = view.stats()
        else:
            res = _launch_with_progress(
                scenario, doc, out_dir, progress=progress, cpu_pinning=cpu_pinning, name=label or scenario.name)
            summary = summarize_run(res, scenario, dac=dac)
        log = out_dir / "run.mcap"
        if scenario.record and log.exists():
            from federates.study.layouts import write_layout

            summary["foxglove_layout"] = str(write_layout(log))
        try:
            write_atomically(out_dir / "summary.json", json.dumps(summary, indent=2))
        except OSError as exc:  # (a full disk: no summary rather than half of one)
            raise CosimError(f"could not write {out_dir / 'summary.json'}: {exc.strerror or exc}") from None
    return res, summary


def _launch_with_progress(
    scenario: Any, doc: dict[str, Any], out_dir: Path, *, progress: bool, cpu_pinning: bool, name: str
) -> LaunchResult:
    if progress and sys.stderr.isatty():
        from rich.markup import escape
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        with Progress(
            TextColumn(f"[bold]{escape(name)}[/]"),
            BarColumn(),
            TextColumn("{task.fields[sim]:>8.3f} / {task.fields[stop]:.1f} s sim"),
            TextColumn("{task.fields[rtf]:>6.2f}× real time"),
            TimeElapsedColumn(),
            transient=False,
        ) as bar:
            task = bar.add_task("run", total=scenario.stop_time, sim=0.0, stop=scenario.stop_time / SECOND, rtf=0.0)

            def on_progress(sim: int, stop: int, elapsed: float) -> None:
                bar.update(task, completed=sim, sim=sim / SECOND, rtf=(sim / SECOND) / elapsed if elapsed else 0)

            res = launch(scenario, doc, out_dir, on_progress=on_progress, cpu_pinning=cpu_pinning)
            if res.ok:  # the last progress report is up to 0.25 s old (or never came): show the run complete,
                # at the real-time factor summary.json reports
                bar.update(task, completed=scenario.stop_time, sim=scenario.stop_time / SECOND,
                           rtf=realtime_factor(scenario.stop_time, res.exec_wall_s) or 0.0)
    else:
        res = launch(scenario, doc, out_dir, cpu_pinning=cpu_pinning)
    return res


__all__ += ["CosimError"]
