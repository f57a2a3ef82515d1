"""Ruff, as configured in pyproject.toml, passes on every Python file of the project (a lint error fails the
suite instead of waiting for someone to run ruff by hand)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_ruff_check_passes() -> None:
    ruff = shutil.which("ruff") or shutil.which("ruff", path=str(Path(sys.executable).parent))
    assert ruff, "ruff is in the test extras: pip install -e '.[test]'"
    res = subprocess.run([ruff, "check", "--no-cache", "federates", "grid", "dac", "bench", "tests", "examples"],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)  # fmt: skip
    assert res.returncode == 0, res.stdout + res.stderr
