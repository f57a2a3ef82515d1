"""What a federate of `kind: fmu` costs against the Python federate it stands in for, in one invocation.

Alternates N pairs of `cosim run`: scenarios/two_area.yaml (area1 a `toy.area`) and examples/fmu/two_area_fmu.yaml
(area1 an FMI 2.0 FMU of the same equations, built here with gcc), and reports the medians of area1's main-thread
CPU and of the execution wall time, and their ratios (FMU / Python). Both runs record the same values
(tests/integration/test_fmu.py); the difference is fmpy's ctypes calls per step (set the input, doStep, read
three outputs) against a few lines of Python arithmetic.

    python bench/fmu_federate.py --pairs 10
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.fmu_helpers import AREA_INIT, AREA_STEP, AREA_VARS, build_fmu  # noqa: E402


def _run(scenario: Path, out: Path) -> tuple[float, float]:
    subprocess.run([sys.executable, "-m", "federates.cli", "run", str(scenario), "--out", str(out), "-q"],
                   check=True, capture_output=True, timeout=300, cwd=ROOT)
    s = json.loads((out / "summary.json").read_text())
    return float(s["cpu_s"]["area1"]["main_thread"]), float(s["wall_s"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=10)
    a = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="cosim-bench-fmu-"))
    try:
        shutil.copy(ROOT / "examples" / "fmu" / "two_area_fmu.yaml", work / "two_area_fmu.yaml")
        build_fmu(work, "area", AREA_VARS, AREA_STEP, init_c=AREA_INIT, version=2)
        runs: dict[str, list[tuple[float, float]]] = {"python": [], "fmu": []}
        for i in range(a.pairs):
            runs["python"].append(_run(ROOT / "scenarios" / "two_area.yaml", work / f"py{i}"))
            runs["fmu"].append(_run(work / "two_area_fmu.yaml", work / f"fmu{i}"))
        med = {k: (statistics.median(c for c, _ in v), statistics.median(w for _, w in v)) for k, v in runs.items()}
        steps = 501  # (5 s at 10 ms, t = 0 included)
        for k, (cpu, wall) in med.items():
            print(f"{k:7s} area1 main-thread CPU {cpu:.3f} s ({cpu / steps * 1e6:.0f} us/step), wall {wall:.3f} s")
        cpu_ratio, wall_ratio = (med["fmu"][i] / med["python"][i] for i in (0, 1))
        print(f"ratio fmu/python: CPU {cpu_ratio:.2f}, wall {wall_ratio:.2f} (medians of {a.pairs} alternating pairs)")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
