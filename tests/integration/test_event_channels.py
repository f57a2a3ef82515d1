"""Events as channels of their own, in full runs of the paper scenarios: the scheduled switching and re-dispatch
(``grid/events/scheduled``) at their times, the attacker's records (``attacker/record/<gfm>``) over the attack
window; no channel in the file without messages (the planned empty ones listed in ``empty_channels``); and the
Foxglove layout each run writes has the app's format, names only topics and fields the run recorded, and is the
one shipped in ``scenarios/foxglove/``. (Trips: test_scenarios.py, the black start without DAC; dropped forged
messages on ``@security``: test_security_bus.py.)"""

from __future__ import annotations

import json
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from foxglove_layout import layout_problems, log_channels

from federates.recording.mcaplog import read_messages, summarize
from federates.study.session import run_scenario

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]
S = 1_000_000_000
MS = 1_000_000
Run = tuple[Path, dict[str, list[tuple[int, Any]]]]


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory: pytest.TempPathFactory) -> Callable[[str], Run]:
    """``name -> (run folder, topic -> [(log time ns, message)])`` of a full run of scenarios/<name>.yaml, each
    run once per module."""
    done: dict[str, Run] = {}

    def get(name: str) -> Run:
        if name not in done:
            out = tmp_path_factory.mktemp(name) / "run"
            res, _ = run_scenario(ROOT / "scenarios" / f"{name}.yaml", out, [], progress=False)
            assert res.ok, res.reason
            by_topic: dict[str, list[tuple[int, Any]]] = defaultdict(list)
            for m in read_messages(out / "run.mcap"):
                by_topic[m.topic].append((m.log_time_ns, m.data))
            done[name] = out, dict(by_topic)
        return done[name]

    return get


def _events(recorded: list[tuple[int, Any]]) -> list[tuple[int, list[tuple[str, str, float, str]]]]:
    return [(t, [(e["kind"], e["target"], e["at_s"], e["detail"]) for e in m["events"]]) for t, m in recorded]


def test_black_start_records_its_switching_and_redispatch_at_their_times(paper_run: Callable[[str], Run]) -> None:
    _, got = paper_run("black_start")
    # one GridEvents value in the grid step that applies them (the 1 ms step to t, for events due in (t - dt, t])
    assert _events(got["grid/events/scheduled"]) == [
        (2 * S, [("switch", "Sw4", 2.0, "opened")]),
        (8 * S, [("redispatch", g, 8.0, "f_ref_hz=60.0") for g in ("dg1", "dg2", "dg3")]),
        (12 * S, [("switch", "Sw7", 12.0, "closed")]),
    ]
    assert "grid/events/trip" not in got and "grid/events/collapse" not in got  # with DAC: no trip, no collapse


def test_cyber_attack_records_the_switching_and_every_attacked_message(paper_run: Callable[[str], Run]) -> None:
    _, got = paper_run("cyber_attack")
    assert _events(got["grid/events/scheduled"]) == [
        (1 * S, [("switch", "Sw4", 1.0, "opened")]),
        (12 * S, [("switch", "Sw7", 12.0, "closed")]),
    ]
    assert "attacker/record/gfm1" not in got  # not a target: no record, so no channel in the file
    for gfm in ("gfm2", "gfm3"):
        records = got[f"attacker/record/{gfm}"]
        # the secondary publishes every 100 ms; the attacker forwards (and records) each 1 ms later, from 2 s
        # (its start) up to 16 s (its end, exclusive)
        assert [t for t, _ in records] == [k * 100 * MS + 1 * MS for k in range(20, 160)]
        sent = dict(got[f"secondary/pset/{gfm}"])
        masked = next(v["p_pu"] for t, v in reversed(got[f"secondary/pset/{gfm}"]) if t < 2 * S)
        for t, r in records:
            assert r["target"] == f"secondary/pset/{gfm}" and r["mode"] == "mask"
            assert r["original_pu"] == sent[t - 1 * MS]["p_pu"]  # what the secondary sent, 1 ms before
            assert r["forged_pu"] == masked  # the last value seen before the attack, throughout
        forwarded = {t: v["p_pu"] for t, v in got[f"attacker/pset/{gfm}"] if 2 * S <= t < 16 * S}
        assert set(forwarded.values()) == {masked}


@pytest.mark.parametrize("name", ["black_start", "cyber_attack"])
def test_no_channel_without_messages_is_declared(paper_run: Callable[[str], Run], name: str) -> None:
    out, _ = paper_run(name)
    summary = summarize(out / "run.mcap")
    assert summary.channels and all(c.message_count > 0 for c in summary.channels), summary.channels
    empty = set(next(dict(m.data) for m in summary.metadata if m.name == "empty_channels"))
    declared = {c.topic for c in summary.channels}
    assert {"grid/events/trip", "grid/events/collapse", "grid/@security", "grid/@msg"} <= empty
    assert not empty & declared


@pytest.mark.parametrize("name", ["black_start", "cyber_attack", pytest.param("transients", marks=pytest.mark.slow)])
def test_the_written_layout_names_recorded_fields_and_is_the_shipped_one(
    paper_run: Callable[[str], Run], name: str
) -> None:
    out, _ = paper_run(name)
    written = json.loads((out / "foxglove_layout.json").read_text())
    assert layout_problems(written, log_channels(out / "run.mcap")) == []
    assert written == json.loads((ROOT / "scenarios" / "foxglove" / f"{name}.json").read_text())
