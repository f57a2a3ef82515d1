"""``kind: player``: what `Player.check` finds in a file and its mapping (every problem at once, one line each),
and which row a step plays."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from federates.apps.player import Player, PlayerParams, read_table
from federates.engine.timing import MS, SECOND


def _check(tmp_path: Path, csv: str, publish: Any = None) -> list[str]:
    (tmp_path / "p.csv").write_text(csv)
    return Player.check("p", PlayerParams(file=str(tmp_path / "p.csv"), publish=publish), None)


def test_a_good_file_has_no_problems_and_its_times_in_ns(tmp_path: Path) -> None:
    assert _check(tmp_path, "t_s,a,b\n0,1,2\n0.001,3,4\n\n2.5,5,6\n") == []
    unit, columns, times, values, problems = read_table(tmp_path / "p.csv")
    assert (unit, columns, problems) == (SECOND, ["a", "b"], [])
    assert times == [0, MS, 2_500 * MS] and values == [[1, 2], [3, 4], [5, 6]]
    (tmp_path / "n.csv").write_text("t_ns,a\n0,1\n7,2\n")
    assert read_table(tmp_path / "n.csv")[2] == [0, 7]


def test_every_problem_of_the_file_is_one_line(tmp_path: Path) -> None:
    problems = _check(tmp_path, "t_s,p,closed\n0,1,1\n0,1,1\n-1,1,1\n1,nan,1\n2,x,1\n3,1\n4,-0.5,1\n",
                      {"block": {"type": "LoadScale", "columns": {"p_scale": "p", "z": "p"}},
                       "sw": {"type": "SwitchState", "columns": {"closed": "shut"}}, "v": "p"})
    text = "\n".join(problems)
    assert all("\n" not in p for p in problems)
    for said in ("row 3: time 0 does not come after the row before", "row 4: time -1 is negative",
                 "row 5, column p: 'nan' is not a finite number", "row 6, column p: 'x' is not a finite number",
                 "row 7: 2 cells, the header has 3", "params.publish.block: LoadScale has no field z",
                 "params.publish.sw: no column shut in p.csv (it has p, closed)"):
        assert said in text, (said, text)
    # a value the message refuses, when the mapping is right: a negative load scale
    assert any("the row at t = 4 s gives LoadScale.p_scale -0.5" in p for p in _check(
        tmp_path, "t_s,p\n0,1\n4,-0.5\n", {"block": {"type": "LoadScale", "columns": {"p_scale": "p"}}})), text


def test_a_file_without_a_time_column_or_missing_is_one_problem(tmp_path: Path) -> None:
    assert _check(tmp_path, "time,a\n0,1\n") == [
        f"{tmp_path / 'p.csv'}: the first column is 'time'; name it t_s (seconds) or t_ns (ns)"]
    missing = Player.check("p", PlayerParams(file="nosuch.csv"), None)
    assert len(missing) == 1 and missing[0].startswith("params.file: player file nosuch.csv not found"), missing


def test_validate_refuses_a_broken_player_with_exit_2(tmp_path: Path) -> None:
    (tmp_path / "p.csv").write_text("t_s,a\n0,1\n0,2\n")
    doc = {"name": "pl", "stop_time": "1s", "federates": {
        "area1": {"kind": "toy.area", "period": "10ms", "params": {"neighbour": "area2"}},
        "area2": {"kind": "toy.area", "period": "10ms", "params": {"neighbour": "area1"}},
        "p": {"kind": "player", "period": "10ms", "params": {"file": "p.csv", "publish": {"a": "b"}}}}}
    (tmp_path / "s.json").write_text(json.dumps(doc))
    res = subprocess.run([sys.executable, "-m", "federates.cli", "validate", str(tmp_path / "s.json")],
                         capture_output=True, text=True, timeout=120, cwd="/")
    assert res.returncode == 2, res.stderr
    assert "row 3: time 0 does not come after the row before" in res.stderr
    assert "params.publish.a: no column b in p.csv (it has a)" in res.stderr


class _Out:
    def __init__(self) -> None:
        self.sent: list[Any] = []

    def publish(self, msg: Any) -> None:
        self.sent.append(msg)


@pytest.mark.parametrize(("grants", "played"), [
    ([0, 10 * MS, 20 * MS, 30 * MS], [1.0, 2.0, 4.0]),  # rows at 0, 10 ms, 15 and 20 ms (the last of them), 30
    ([0, 100 * MS], [1.0, 4.0]),                        # one step past every row: the last one
])
def test_a_step_plays_the_last_row_not_played(tmp_path: Path, grants: list[int], played: list[float]) -> None:
    (tmp_path / "p.csv").write_text("t_s,v\n0,1\n0.010,2\n0.015,3\n0.020,4\n")
    player = Player("p", PlayerParams(file=str(tmp_path / "p.csv")), None, None, tmp_path)  # type: ignore[arg-type]
    from federates.apps.player import _messages

    _types, player.times, player.series, problems = _messages(player.params, tmp_path / "p.csv")
    assert problems == []
    out = _Out()
    player.pubs, player.next_row = {"v": out}, 0  # type: ignore[dict-item]
    for g in grants:
        player._play_to(g)
    assert [m.value for m in out.sent] == played


def test_a_gridlabd_player_file_is_read_with_its_times(tmp_path: Path) -> None:
    """GridLAB-D's player format: absolute ``YYYY-MM-DD HH:MM:SS [TZ]`` and relative ``+N[s|m|h|d]`` times,
    ``#`` comments; t = 0 at the first time; one column ``value``."""
    (tmp_path / "load.player").write_text("# a load shape\n2000-01-01 00:00:00 PST,1.0\n+30s,1.1\n+0.5m,1.2\n"
                                          "2000-01-01 00:02:00,1.3\n+1h,0.9\n")
    unit, columns, times, values, problems = read_table(tmp_path / "load.player")
    assert problems == [] and columns == ["value"] and unit == 1
    assert times == [0, 30 * SECOND, 60 * SECOND, 120 * SECOND, 3720 * SECOND]
    assert values == [[1.0], [1.1], [1.2], [1.3], [0.9]]
    (tmp_path / "bad.player").write_text("+1s,1.0\n2000-01-01 00:00:00,1\n2000-13-01 00:00:00,2\n+2x,3\n"
                                         "2000-01-01 00:00:00,4\n")
    text = "\n".join(read_table(tmp_path / "bad.player")[4])
    for said in ("line 1: '+1s': a relative time is +N with s, m, h or d, after an absolute one",
                 "line 3: '2000-13-01 00:00:00' is not a time", "line 4: '+2x'",
                 "row 5: time 0 does not come after the row before"):
        assert said in text, (said, text)
