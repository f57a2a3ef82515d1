"""``cosim sweep --cluster``: the in-process points on a dask scheduler's workers (here a local cluster of two
worker processes) give the CSV a local sweep gives; a scenario that needs the bus and a scheduler that is not
there are bad input before anything runs."""

from __future__ import annotations

import csv
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from scenario_helpers import RATING, SCENARIOS, short_black_start

from federates.errors import ScenarioError
from federates.study import sweep as sw

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def scheduler() -> Iterator[str]:
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  host="127.0.0.1") as cluster:
        yield str(cluster.scheduler_address)


def _rows(p: Path) -> list[dict[str, str]]:
    with p.open(newline="", encoding="utf-8") as fh:
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(fh)]


def test_a_sweep_on_the_cluster_gives_the_local_sweeps_csv(tmp_path: Path, scheduler: str) -> None:
    path = short_black_start(tmp_path)
    specs = [sw.parse_sweep(f"{RATING}=60:80:20")]
    seen: list[int] = []
    res = sw.run_sweep(path, specs, tmp_path / "cluster", policies=("dac", "nodac"), cluster=scheduler,
                       on_progress=lambda done, n, _: seen.append(done))
    local = sw.run_sweep(path, specs, tmp_path / "local", policies=("dac", "nodac"), jobs=1)
    assert res.mode == "inprocess" and seen == [0, 1, 2, 3, 4]
    rows = _rows(res.csv_path)
    assert len(rows) == 4 and all(r["ok"] == "true" for r in rows)
    assert rows == _rows(local.csv_path)


def test_a_scenario_that_needs_the_bus_is_refused(tmp_path: Path, scheduler: str) -> None:
    with pytest.raises(ScenarioError, match="--cluster runs points in-process only"):
        sw.run_sweep(SCENARIOS / "cyber_attack.yaml", [sw.parse_sweep("federates.dac-gfm1.params.alpha=10:20:10")],
                     tmp_path / "out", cluster=scheduler)


def test_no_scheduler_at_the_address_is_exit_2_in_one_line(tmp_path: Path) -> None:
    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    path = short_black_start(tmp_path)
    res = subprocess.run([sys.executable, "-m", "federates.cli", "sweep", str(path), "--param", f"{RATING}=60:60:1",
                          "--cluster", f"tcp://127.0.0.1:{port}", "-o", str(tmp_path / "out"), "-q"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert lines[-1].startswith(f"error: --cluster tcp://127.0.0.1:{port}: no dask scheduler answers there"), res.stderr
