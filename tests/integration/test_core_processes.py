"""The co-simulation core with real processes over real zenoh sessions on 127.0.0.1.

Covers issue 2's list: delivery lag exactly as documented (with and without the same-time option), multi-rate
periods, determinism of the recorded content, a dead or stalled federate named within 2 s, a missing
federate named at start, two concurrent runs on one bus, bad scenarios.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from conftest import launch_doc
from mcap.reader import make_reader

from federates.engine.sched import RECORDER_SLICE_NS
from federates.engine.timing import MS
from federates.recording.batch import WINDOW_NS
from federates.recording.mcaplog import iter_messages, iter_raw_messages, summarize

pytestmark = pytest.mark.integration


def counters_doc(stop_ms: int = 12, **extra: Any) -> dict[str, Any]:
    return {
        "name": "delivery",
        "stop_time": f"{stop_ms}ms",
        "timeout": "20s",
        "federates": {
            "a": {"kind": "toy.counter", "period": "1ms"},
            "b": {"kind": "toy.counter", "period": "1ms", "params": {"listen": ["a/count"]}},
            "c": {"kind": "toy.counter", "period": "1ms", "same_time": True, "params": {"listen": ["a/count"]}},
            "d": {"kind": "toy.counter", "period": "3ms", "params": {"listen": ["a/count"]}},
            "e": {
                "kind": "toy.counter",
                "period": "1ms",
                "offset": "0ms",
                "params": {"listen": ["a/count"], "interruptible": True, "request_every": "5ms"},
            },
            **extra,
        },
    }


def seen(out: Path, name: str) -> list[list[Any]]:
    return json.loads((out / f"{name}.seen.json").read_text())["seen"]


def test_delivery_lag_exact_with_and_without_same_time(tmp_path: Path) -> None:
    res = launch_doc(counters_doc(), tmp_path)
    assert res.ok, res.reason + str(res.stderr)
    # a publishes value k at its k-th grant (t = k ms) and -1 while initialising (t = -1).
    b = seen(tmp_path, "b")
    assert b[0] == [0, "a/count", -1, -1.0]
    assert b[1:] == [[k * MS, "a/count", (k - 1) * MS, float(k - 1)] for k in range(1, 13)]  # lag: one step
    c = seen(tmp_path, "c")
    assert c == [[0, "a/count", -1, -1.0], [0, "a/count", 0, 0.0]] + [
        [k * MS, "a/count", k * MS, float(k)] for k in range(1, 13)
    ]  # same-time option: no lag
    d = seen(tmp_path, "d")  # period 3 ms: every value exactly once, all of them, in order
    assert [row[3] for row in d] == [-1.0, *[float(k) for k in range(12)]]
    assert all(row[0] == (row[2] // (3 * MS) + 1) * 3 * MS for row in d[1:])
    e = seen(tmp_path, "e")  # next-event requests every 5 ms, woken at the first visible value (1 ms later)
    assert [row[2] for row in e] == [-1, *[k * MS for k in range(12)]]
    assert all(row[0] == row[2] + MS for row in e[1:])


def _content(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    out: dict[str, list[tuple[int, bytes]]] = {}
    for m in iter_messages(path):
        out.setdefault(m.topic, []).append((m.log_time_ns, json.dumps(m.data, sort_keys=True).encode()))
    return out


def _channel_table(path: Path) -> tuple[list[tuple[int, str, bytes]], list[tuple[int, str, int]]]:
    """The log's schemas and channels as its summary lists them: (id, name, data), (id, topic, schema id)."""
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return ([(s.id, s.name, s.data) for s in summary.schemas.values()],
            [(c.id, c.topic, c.schema_id) for c in summary.channels.values()])  # fmt: skip


def _file_order(path: Path) -> list[tuple[str, int]]:
    return [(m.topic, m.log_time_ns) for m in iter_raw_messages(path, time_order=False)]


def test_same_scenario_twice_records_identical_content(tmp_path: Path) -> None:
    doc = {
        "name": "two_area",
        "stop_time": "2s",
        "federates": {
            "area1": {
                "kind": "toy.area",
                "period": "10ms",
                "params": {"neighbour": "area2", "load_step_pu": 0.1, "load_step_at": "0.5s", "ki_agc": 0.3},
            },
            "area2": {"kind": "toy.area", "period": "10ms", "params": {"neighbour": "area1", "ki_agc": 0.3}},
            "mon": {"kind": "toy.counter", "period": "100ms", "params": {"listen": ["area1/count"], "log": False}},
            "area1b": {
                "kind": "toy.counter",
                "period": "7ms",
                "same_time": True,
                "params": {"listen": ["mon/count"], "log": False},
            },
        },
    }
    doc["federates"]["mon"]["params"]["listen"] = []
    runs, orders, tables = [], [], []
    for i in range(2):
        out = tmp_path / f"r{i}"
        res = launch_doc(json.loads(json.dumps(doc)), out)
        assert res.ok, res.reason
        runs.append(_content(out / "run.mcap"))
        orders.append(_file_order(out / "run.mcap"))
        tables.append(_channel_table(out / "run.mcap"))
    assert runs[0] == runs[1]
    assert tables[0] == tables[1]  # the same channels with the same ids (each declared at its first message)
    assert "mon/@msg" not in {topic for _, topic, _ in tables[0][1]}  # an empty channel is not declared
    # the file's own order too (windows of simulated time, by sender in one), whenever the batches arrived
    assert orders[0] == orders[1]
    windows = [(t // WINDOW_NS, topic.partition("/")[0]) for topic, t in orders[0]]
    assert [w for w, _ in windows] == sorted(w for w, _ in windows)
    assert len({w for w, _ in windows}) == 21  # 0 to 2 s (the stop time, a grant too) in windows of 100 ms
    later = [w for w in windows if w[0] > 0]  # (window 0 starts with every federate's initial values)
    assert later == sorted(later)
    assert len(runs[0]["area1/f_hz"]) == 201  # init + 200 steps of 10 ms
    f = [json.loads(v)["value"] for _, v in runs[0]["area1/f_hz"]]
    assert min(f) < 59.99  # the load step really happened (the comparison is not vacuous)


def test_recorded_counts_match_published(tmp_path: Path) -> None:
    res = launch_doc(counters_doc(stop_ms=20), tmp_path)
    assert res.ok
    s = summarize(tmp_path / "run.mcap")
    counts = {c.topic: c.message_count for c in s.channels}
    # every counter publishes once while initialising and once per grant (grants at 0 and on its grid)
    assert counts["a/count"] == 1 + 21
    assert counts["d/count"] == 1 + 1 + 6  # grants 0, 3, ..., 18 ms
    assert counts["e/@time"] >= 2


def test_nice_and_cpu_reach_the_processes(tmp_path: Path) -> None:
    """`nice` / `recorder_nice` lower the federate processes' priority; each reports its CPU and priority."""
    import os

    base = os.getpriority(os.PRIO_PROCESS, 0)
    doc = counters_doc(stop_ms=20)
    doc["federates"]["b"]["nice"] = 5
    doc["recorder_nice"] = 7
    res = launch_doc(doc, tmp_path)
    assert res.ok, res.reason
    cpu = res.cpu_s
    assert set(cpu) == {"a", "b", "c", "d", "e", "recorder"}
    assert cpu["b"]["nice"] == max(5, base) and cpu["recorder"]["nice"] == max(7, base)
    assert cpu["a"]["nice"] == base
    assert all(0.0 <= c["main_thread"] <= c["process"] + 0.01 for c in cpu.values()), cpu


@pytest.mark.skipif(not hasattr(os, "SCHED_IDLE"), reason="SCHED_IDLE is Linux's")
def test_the_recorders_main_thread_enters_the_idle_class_only_when_asked_else_gets_a_short_slice(
    tmp_path: Path,
) -> None:
    """`recorder_idle: true` (opt-in, with a niced recorder) puts the recorder's main thread in SCHED_IDLE once
    the run starts, as its report shows; the federates stay normal. By default it stays normal, and so it does
    with ``recorder_nice: 0`` and in parallel launches (``cpu_pinning=False``, as `cosim sweep --jobs` > 1);
    there a niced recorder asks for the shortest time slice instead (`federates.engine.sched`)."""
    if os.sched_getscheduler(0) != os.SCHED_OTHER:
        pytest.skip("this test process itself does not run in the normal class")
    doc = counters_doc(stop_ms=20)
    on = {**doc, "recorder_idle": True}
    runs = {"default": (doc, {}), "on": (on, {}),
            "nice0": ({**on, "recorder_nice": 0}, {}), "parallel": (on, {"cpu_pinning": False})}  # fmt: skip
    seen, slices = {}, {}
    for label, (d, kw) in runs.items():
        res = launch_doc(d, tmp_path / label, **kw)
        assert res.ok, (label, res.reason)
        seen[label] = {name: row.get("sched") for name, row in res.cpu_s.items()}
        slices[label] = {name: row.get("slice_us", 0) for name, row in res.cpu_s.items()}
    assert seen["on"]["recorder"] == "idle", seen
    assert {seen["on"][n] for n in "abcde"} == {"normal"}, seen
    assert seen["default"]["recorder"] == seen["nice0"]["recorder"] == seen["parallel"]["recorder"] == "normal", seen
    # instead, a niced recorder in the normal class asks for the shortest time slice (Linux 6.12+), the others not
    if kernel_sets_time_slices():
        assert slices["default"]["recorder"] == slices["parallel"]["recorder"] == RECORDER_SLICE_NS / 1000, slices
        assert slices["nice0"]["recorder"] > RECORDER_SLICE_NS / 1000, slices
        assert all(slices["default"][n] > RECORDER_SLICE_NS / 1000 for n in "abcde"), slices


def kernel_sets_time_slices() -> bool:
    """Whether this kernel takes and reports a thread's time slice (tried on a throwaway thread)."""
    from federates.engine.sched import set_time_slice, time_slice_ns

    got: list[int] = []

    def probe() -> None:
        if set_time_slice(RECORDER_SLICE_NS):
            got.append(time_slice_ns())

    t = threading.Thread(target=probe)
    t.start()
    t.join()
    return got == [RECORDER_SLICE_NS]


def test_the_recorder_runs_the_on_executing_hook_only_once_it_has_joined(tmp_path: Path) -> None:
    """`cosim federate` moves the recorder's main thread into the idle class (and pins threads) in that hook.
    Run before the recorder had joined, beside two CPU hogs the idle recorder took longer to join than the
    others waited for the plan, and runs aborted with a federate "disappeared"."""
    from federates.apps.base import run_app
    from federates.launch.runner import build_app
    from federates.scenario import parse_scenario

    events: list[str] = []

    class Stop(Exception):
        pass

    class JoiningFederate:  # just what the recorder touches until it reads the plan
        name, run_id = "recorder", "hook"

        def enter_initializing_mode(self) -> None:
            events.append("joined")

        @property
        def plan(self) -> dict[str, Any]:
            events.append("plan read")
            raise Stop

        def interrupt(self) -> None:
            pass

    app = build_app(parse_scenario(counters_doc()), "recorder", tmp_path)
    with pytest.raises(Stop):
        run_app(app, JoiningFederate(), lambda: events.append("on_executing"))  # type: ignore[arg-type]
    assert events == ["joined", "on_executing", "plan read"]


@pytest.mark.skipif(not hasattr(os, "sched_getaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="own_core needs a second CPU to share")
def test_own_core_gives_the_main_thread_a_cpu_and_the_rest_share_the_others(tmp_path: Path) -> None:
    """`own_core` pins that federate's main thread to the first allowed CPU, every other process (and, as
    they report it, main thread) to the remaining ones, except the (niced) recorder, which goes with the
    own-core federate; a sweep's parallel launches turn it off."""
    from federates.launch.runner import claim_own_cores
    from federates.scenario import parse_scenario

    cpus = sorted(os.sched_getaffinity(0))
    doc = counters_doc(stop_ms=20)
    doc["federates"]["b"]["own_core"] = True
    probe = claim_own_cores(parse_scenario(doc))
    if probe is None:  # (the launch below would run unpinned, as it should, and the pinning go untested)
        pytest.skip("another `cosim run` on this machine holds the own_core CPU; rerun when it has finished")
    for h in probe:
        h.close()
    res = launch_doc(doc, tmp_path / "on")
    assert res.ok, res.reason
    assert res.cpu_s["b"]["cpus"] == cpus[:1]
    assert res.cpu_s["recorder"]["cpus"] == cpus[:1], res.cpu_s
    assert all(c["cpus"] == cpus[1:] for n, c in res.cpu_s.items() if n not in ("b", "recorder")), res.cpu_s
    res = launch_doc(doc, tmp_path / "off", cpu_pinning=False)
    assert res.ok, res.reason
    assert all(c["cpus"] == cpus for c in res.cpu_s.values()), res.cpu_s
    # a second launch while another one holds the CPU (two `cosim run` side by side) runs unpinned
    held = claim_own_cores(parse_scenario(doc))
    assert held, "the first claim must succeed"
    try:
        res = launch_doc(doc, tmp_path / "busy")
        assert res.ok, res.reason
        assert all(c["cpus"] == cpus for c in res.cpu_s.values()), res.cpu_s
    finally:
        for h in held:
            h.close()
    again = claim_own_cores(parse_scenario(doc))  # released again
    assert again
    for h in again:
        h.close()


@pytest.mark.skipif(sys.platform == "win32", reason="no unix sockets")
def test_local_launch_links_federates_by_unix_sockets(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A local launch gives each federate a unix-socket listener in a private folder (removed afterwards), and
    the run works over them: peers do not forward for each other, so its frames went over those links.
    ``COSIM_UNIX_LINKS=0`` keeps TCP."""
    log = tmp_path / "argv.log"
    wrapper = tmp_path / "python"
    wrapper.write_text(f'#!/bin/sh\necho "$@" >> {log}\nexec {sys.executable} "$@"\n')
    wrapper.chmod(0o755)
    doc = counters_doc(stop_ms=50)
    res = launch_doc(doc, tmp_path / "unix", python=str(wrapper))
    assert res.ok, res.reason
    lines = [ln for ln in log.read_text().splitlines() if " federate " in f" {ln} "]
    assert len(lines) == len(doc["federates"]) + 1  # + the recorder
    socks = [ln.split("--listen ")[1].split()[0] for ln in lines]
    assert all(s.startswith("unixsock-stream//") and s.endswith(".sock") for s in socks), socks
    assert len(set(socks)) == len(socks)
    folder = Path(socks[0].removeprefix("unixsock-stream/")).parent
    assert not folder.exists(), "the launch removes its socket folder"
    log.unlink()
    monkeypatch.setenv("COSIM_UNIX_LINKS", "0")
    res = launch_doc(doc, tmp_path / "tcp", python=str(wrapper))
    assert res.ok, res.reason
    assert "unixsock" not in log.read_text()


@pytest.mark.parametrize("how", ["kill", "stop", "raise"])
def test_failing_federate_is_named_within_two_seconds(tmp_path: Path, how: str) -> None:
    doc = counters_doc(stop_ms=60_000)
    doc["federates"]["b"]["params"].update({"crash_at": "200ms", "crash_how": how})
    t0 = time.monotonic()
    res = launch_doc(doc, tmp_path, grace_s=3.0)
    assert not res.ok
    assert res.federate == "b", (res.reason, res.federate, res.stderr)
    crashed = int((tmp_path / "b.crash").read_text())
    assert res.end_wall_ns - crashed < 2_000_000_000, (res.end_wall_ns - crashed) / 1e9
    assert all(code != 0 for code in res.exit_codes.values()), res.exit_codes
    assert time.monotonic() - t0 < 30
    # the log is closed cleanly and holds what was recorded up to the abort
    s = summarize(tmp_path / "run.mcap")
    assert any(c.topic == "a/count" and c.message_count > 10 for c in s.channels)
    meta = {m.name: m.data for m in s.metadata}
    assert meta["end"]["status"].startswith("aborted")


def test_missing_federate_is_named_at_start(tmp_path: Path, cosim_cmd: list[str]) -> None:
    sc = tmp_path / "s.json"
    sc.write_text(json.dumps(counters_doc() | {"record": False}))
    from federates.launch.runner import free_port

    ep = f"tcp/127.0.0.1:{free_port()}"
    coord = subprocess.Popen(
        [*cosim_cmd, "coordinator", "--scenario", str(sc), "--run-id", "miss", "--listen", ep, "--join-timeout", "3"],
        stderr=subprocess.PIPE,
        text=True,
    )
    feds = [
        subprocess.Popen(
            [
                *cosim_cmd,
                "federate",
                n,
                "--scenario",
                str(sc),
                "--run-id",
                "miss",
                "--connect",
                ep,
                "--out",
                str(tmp_path),
            ],
            stderr=subprocess.PIPE,
            text=True,
        )
        for n in ("a", "b", "c")
    ]
    _, err = coord.communicate(timeout=30)
    assert coord.returncode == 1
    assert "did not join" in err and "d, e" in err, err
    for f in feds:
        _, ferr = f.communicate(timeout=30)
        assert f.returncode != 0
        assert "did not join" in ferr, ferr  # the federates are told why, too


def test_two_concurrent_runs_share_one_bus(tmp_path: Path, cosim_cmd: list[str]) -> None:
    """Two runs on one bus: a zenoh router that every process of both runs joins as a client."""
    from federates.launch.runner import free_port

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    router = subprocess.Popen([*cosim_cmd, "router", "--listen", ep])
    deadline = time.monotonic() + 30  # clients fail at once if the router is not listening yet: poll for it
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            break
        except OSError:
            assert router.poll() is None and time.monotonic() < deadline, "the router did not start listening"
            time.sleep(0.05)
    procs = []
    for run in ("one", "two"):
        out = tmp_path / run
        out.mkdir()
        sc = out / "s.json"
        sc.write_text(json.dumps(counters_doc(stop_ms=30) | {"record": False}))
        client = ["--mode", "client", "--connect", ep]
        procs.append(subprocess.Popen([*cosim_cmd, "coordinator", "--scenario", str(sc), "--run-id", run, *client]))
        for n in "abcde":
            procs.append(
                subprocess.Popen(
                    [*cosim_cmd, "federate", n, "--scenario", str(sc), "--run-id", run, *client, "--out", str(out)]
                )
            )
    try:
        codes = [p.wait(timeout=60) for p in procs]
    finally:
        router.terminate()
        router.wait(timeout=30)
    assert codes == [0] * len(procs), codes
    assert seen(tmp_path / "one", "b") == seen(tmp_path / "two", "b")
    assert len(seen(tmp_path / "one", "d")) == 31  # init + every value of a, none from the other run


def test_bad_scenario_lists_every_problem_with_its_path(tmp_path: Path, cosim_cmd: list[str]) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "name: bad\nstop_time: -1s\nfederates:\n"
        "  a: {kind: toy.counter, period: 0ms}\n"
        "  b: {kind: nosuch}\n"
        "  c: {kind: toy.area, params: {neighbour: a, h_s: -2}}\n"
        "  d: {kind: toy.counter, perod: 1ms}\n"
    )
    r = subprocess.run([*cosim_cmd, "validate", str(bad)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    for needle in (
        "stop_time",
        "federates.a.period",
        "federates.b.kind: unknown kind 'nosuch'",
        "federates.c.params.h_s",
        "federates.d.perod",
        "remove it or check its spelling",
    ):
        assert needle in r.stderr, (needle, r.stderr)
    r = subprocess.run(
        [*cosim_cmd, "run", str(bad), "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 2 and not (tmp_path / "o").exists()


def test_bad_cli_arguments_exit_2(tmp_path: Path, cosim_cmd: list[str]) -> None:
    sc = tmp_path / "s.json"
    sc.write_text(json.dumps(counters_doc()))
    cases = [
        ["federate", "zz", "--scenario", str(sc), "--run-id", "x", "--check"],
        ["federate", "a", "--scenario", str(sc), "--run-id", "bad/id", "--check"],
        ["federate", "a", "--scenario", str(sc), "--run-id", "x", "--connect", "nonsense", "--check"],
        ["run", str(sc), "--set", "federates.zz.period=1ms"],
        ["run", str(tmp_path / "missing.yaml")],
    ]
    for args in cases:
        r = subprocess.run([*cosim_cmd, *args], capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, (args, r.stderr)
        assert r.stderr.startswith("error:") and len(r.stderr.strip().splitlines()) <= 3, r.stderr
    ok = subprocess.run(
        [*cosim_cmd, "federate", "a", "--scenario", str(sc), "--run-id", "x", "--check"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert ok.returncode == 0, ok.stderr


def test_python_exits_are_prompt() -> None:
    """A process that opened a zenoh session with callback subscribers exits once closed (no hang)."""
    code = (
        "from federates.bus.zenoh_transport import ZenohTransport\n"
        "t = ZenohTransport(); t.watch_tokens('x/*', lambda k, a: None); t.inbox('y/*'); t.close()\n"
    )
    r = subprocess.run([sys.executable, "-c", code], timeout=20)
    assert r.returncode == 0


def test_cpu_plan_needs_a_cpu_left_to_share(monkeypatch: pytest.MonkeyPatch) -> None:
    from federates.launch.runner import CpuPlan, cpu_plan
    from federates.scenario import parse_scenario

    doc = counters_doc(stop_ms=20)
    assert cpu_plan(parse_scenario(doc), [0, 1]) is None  # nobody asks
    doc["federates"]["b"]["own_core"] = True
    doc["federates"]["d"]["own_core"] = True
    sc = parse_scenario(doc)
    # in scenario order; the (niced) recorder on the own cores: it runs while their federates wait
    assert cpu_plan(sc, [3, 1, 2]) == CpuPlan({"b": 1, "d": 2}, frozenset({3}), frozenset({1, 2}))
    assert cpu_plan(sc, [0, 1]) is None  # two own cores would leave nothing for the others
    doc["federates"]["d"]["own_core"] = False
    assert cpu_plan(parse_scenario(doc), [0, 1]) == CpuPlan({"b": 0}, frozenset({1}), frozenset({0}))
    doc["recorder_nice"] = 0  # a recorder at normal priority would compete with "b": it shares the rest
    assert cpu_plan(parse_scenario(doc), [0, 1]) == CpuPlan({"b": 0}, frozenset({1}), frozenset({1}))
    doc.pop("recorder_nice")
    assert cpu_plan(parse_scenario(doc), [0]) is None
    monkeypatch.setenv("COSIM_CPU_PIN", "0")
    assert cpu_plan(parse_scenario(doc), [0, 1]) is None


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2, reason="needs 2 CPUs")
def test_pin_threads_puts_the_recorder_on_its_cpus() -> None:
    """In a fresh process (threads started later inherit the set): a federate's threads go to the shared CPUs,
    the recorder's to the plan's recorder CPUs."""
    cpus = sorted(os.sched_getaffinity(0))[:2]
    code = (
        "import os, sys\n"
        "from federates.launch.runner import CpuPlan, pin_threads\n"
        f"plan = CpuPlan({{'grid': {cpus[0]}}}, frozenset({{{cpus[1]}}}), frozenset({{{cpus[0]}}}))\n"
        "pin_threads(plan, recorder=sys.argv[1] == 'recorder')\n"
        "print(sorted(os.sched_getaffinity(0)))\n"
    )
    for who, want in (("recorder", [cpus[0]]), ("federate", [cpus[1]])):
        r = subprocess.run([sys.executable, "-c", code, who], capture_output=True, text=True, timeout=30)
        assert r.returncode == 0, r.stderr
        assert r.stdout.strip() == str(want), (who, r.stdout)
