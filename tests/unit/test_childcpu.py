"""`federates.launch.childcpu`: a reaped child's CPU seconds from the launcher's RUSAGE_CHILDREN."""

from __future__ import annotations

import subprocess
import sys
from typing import Any

import pytest

from federates.launch.childcpu import ChildCpu

pytest.importorskip("resource")

BURN = "import time\nt = time.process_time()\nwhile time.process_time() - t < {s}:\n    pass\n"


def _burner(seconds: float) -> subprocess.Popen[Any]:
    return subprocess.Popen([sys.executable, "-c", BURN.format(s=seconds)])


def test_the_reaped_child_gets_its_cpu_and_a_child_not_watched_none() -> None:
    cpu = ChildCpu({"busy"})
    busy, other = _burner(0.4), _burner(0.2)
    for name, p in (("busy", busy), ("other", other)):
        with cpu.reaping({name: p}):
            p.wait(timeout=60)
    assert set(cpu.cpu_s) == {"busy"}
    assert 0.4 <= cpu.cpu_s["busy"] < 5.0, cpu.cpu_s  # (the burn, plus the interpreter's start-up)


def test_a_call_that_reaps_nothing_measures_nothing() -> None:
    cpu = ChildCpu({"busy"})
    p = _burner(0.3)
    with cpu.reaping({"busy": p}):
        running = p.poll() is None  # (a 0.3 s burn just started: running, unless the machine stalled it)
    if running:
        assert cpu.cpu_s == {}
    with cpu.reaping({"busy": p}):
        p.wait(timeout=60)
    assert cpu.cpu_s["busy"] >= 0.3


def test_report_keeps_a_federates_own_figures_and_adds_the_measured_ones() -> None:
    cpu = ChildCpu({"probe", "area1"})
    cpu.cpu_s = {"probe": 1.25, "area1": 9.0}
    got = cpu.report({"area1": {"process": 0.5, "main_thread": 0.4}})
    assert got == {"area1": {"process": 0.5, "main_thread": 0.4}, "probe": {"process": 1.25}}
