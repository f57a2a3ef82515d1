"""Scenarios and runs from Python (a notebook, a script): load or build a scenario, run it, read the results
as pandas DataFrames.

::

    import federates

    doc = federates.load_scenario("scenarios/two_area.yaml", set=["stop_time=2s"])
    doc["federates"]["area1"]["params"]["load_step_pu"] = 0.2      # a plain dict: edit it in code
    result = federates.run(doc, out="runs/two_area_nb")              # the same processes as `cosim run`
    f = result.log.frame("area1/f_hz")                               # pandas, units in f.attrs["units"]

`run` launches exactly what ``cosim run`` launches (coordinator, recorder, one process per federate over
zenoh) and writes the same files; it raises `SimulationError` naming the federate when the run fails
(``check=False`` returns the failed result instead).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from federates.errors import ScenarioError, SimulationError
from federates.recording.tables import Log, open_log
from federates.scenario import apply_overrides, parse_scenario, read_document

__all__ = ["RunResult", "load_scenario", "run"]


def load_scenario(
    path: str | Path, *, set: Sequence[str] = (), seed: int | None = None
) -> dict[str, Any]:
    """A scenario file as a plain dict, with ``set`` overrides (``dotted.path=value``, as ``cosim run --set``)
    and ``seed`` applied, validated (`ScenarioError` lists every problem). Edit it and pass it to `run`."""
    p = Path(path)
    doc = apply_overrides(read_document(p), list(set))
    if seed is not None:
        doc["seed"] = seed
    parse_scenario(copy.deepcopy(doc), source=str(p))
    return doc


@dataclass(frozen=True)
class RunResult:
    """What a run left in ``out_dir``: its summary (summary.json) and its log."""

    ok: bool
    out_dir: Path
    summary: dict[str, Any]
    failure: str = ""

    @property
    def log(self) -> Log:
        """The recorded log (``run.mcap``) for reading as DataFrames."""
        return open_log(self.out_dir / "run.mcap")


def run(
    scenario: Mapping[str, Any] | str | Path,
    *,
    out: str | Path | None = None,
    set: Sequence[str] = (),
    seed: int | None = None,
    live: int | None = None,
    check: bool = True,
) -> RunResult:
    """Run a scenario (a document from `load_scenario`, or a file) as ``cosim run`` does; block until it ends.

    ``out``: the output folder (default ``runs/<name>``). ``live``: serve the run to Foxglove on that port
    (``cosim run --live``; 0 picks a free one), printing its address. Raises `ScenarioError` for a bad
    scenario and `SimulationError` when the run fails, unless ``check`` is false.
    """
    from federates.launch.runner import describe_failure
    from federates.study.session import run_prepared

    if isinstance(scenario, str | Path):
        doc = load_scenario(scenario, set=set, seed=seed)
    elif isinstance(scenario, Mapping):
        doc = apply_overrides(copy.deepcopy(dict(scenario)), list(set))
        if seed is not None:
            doc["seed"] = seed
    else:
        raise ScenarioError(f"run() takes a scenario document (dict) or a file path, not {type(scenario).__name__}")
    parsed = parse_scenario(copy.deepcopy(doc), source="scenario")
    out_dir = Path(out) if out is not None else Path("runs") / parsed.name
    res, summary = run_prepared(parsed, doc, out_dir, progress=False, live=live, announce=print)
    result = RunResult(res.ok, out_dir, summary, "" if res.ok else describe_failure(res))
    if check and not res.ok:
        raise SimulationError(f"{result.failure} (partial log and summary in {out_dir})")
    return result
