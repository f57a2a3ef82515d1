"""``cosim sweep`` over a grid of two parameters and three policies, in worker processes: one CSV row per
point and policy in grid order, deterministic across job counts, resumable."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import yaml
from scenario_helpers import ALPHA, RATING, short_black_start

from federates.study import sweep as sw

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"




def test_a_two_parameter_sweep_writes_one_row_per_point_and_policy(tmp_path: Path) -> None:
    path = short_black_start(tmp_path)
    specs = [sw.parse_sweep(f"{RATING}=60:80:20"), sw.parse_sweep(f"{ALPHA}=10:50:40")]
    seen: list[tuple[int, int]] = []
    res = sw.run_sweep(path, specs, tmp_path / "out", policies=("dac", "nodac", "ideal"), jobs=2,
                       on_progress=lambda done, n, _: seen.append((done, n)))
    assert res.mode == "inprocess" and res.figure is not None and res.figure.exists()
    with res.csv_path.open(newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    header = list(rows[0])
    assert header == ["rating_kva", "alpha", *sw.SWEEP_COLUMNS]
    assert [(r["rating_kva"], r["alpha"], r["policy"]) for r in rows] == [
        (r, a, p) for r in ("60", "80") for a in ("10", "50") for p in ("dac", "nodac", "ideal")]
    assert all(r["ok"] == "true" and r["outcome"] in sw.OUTCOMES for r in rows)
    assert all(55.0 < float(r["nadir_hz"]) < 59.9 and float(r["nadir_t_s"]) > 0.5 for r in rows)  # the pick-up's
    # no DAC ignores alpha: its rows agree across alpha; the DAC's may not
    nodac = {(r["rating_kva"], r["alpha"]): r["nadir_hz"] for r in rows if r["policy"] == "nodac"}
    assert nodac[("60", "10")] == nodac[("60", "50")]
    assert seen[0] == (0, 12) and seen[-1] == (12, 12) and len(seen) == 13
    # deterministic: the same sweep again (resume off) writes the same CSV, but for the wall time
    again = sw.run_sweep(path, specs, tmp_path / "again", policies=("dac", "nodac", "ideal"), jobs=1)

    def strip(p: Path) -> list[dict[str, str]]:
        with p.open(newline="", encoding="utf-8") as fh:
            return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(fh)]

    assert strip(again.csv_path) == strip(res.csv_path)


def test_resume_keeps_finished_points(tmp_path: Path) -> None:
    path = short_black_start(tmp_path)
    specs = [sw.parse_sweep(f"{RATING}=60:70:10")]
    sw.run_sweep(path, specs, tmp_path / "out", policies=("nodac",))
    point = tmp_path / "out" / "points" / "rating_kva=60-nodac.json"
    row = json.loads(point.read_text())
    row["nadir_hz"] = 12.5  # a marker: resume must take the stored result, not re-run
    point.write_text(json.dumps(row))
    res = sw.run_sweep(path, specs, tmp_path / "out", policies=("nodac",), resume=True)
    assert res.rows[0]["nadir_hz"] == 12.5


def test_a_grid_without_dac_agents_sweeps_in_process_as_configured(tmp_path: Path) -> None:
    doc = yaml.safe_load(short_black_start(tmp_path).read_text(encoding="utf-8"))
    del doc["federates"]["dac-gfm2"]
    path = tmp_path / "no_dac.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    res = sw.run_sweep(path, [sw.parse_sweep(f"{RATING}=75:75:1")], tmp_path / "out", policies=("none",))
    assert res.mode == "inprocess"
    (row,) = res.rows
    assert row["policy"] == "none" and row["ok"] and 56.0 < row["nadir_hz"] < 60.0
