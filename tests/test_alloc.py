"""federates.alloc: large buffers made and dropped step after step stop costing a page fault per page."""

from __future__ import annotations

import os
import platform
import subprocess
import sys

import pytest

pytestmark = pytest.mark.skipif(
    sys.platform != "linux" or platform.libc_ver()[0] != "glibc", reason="glibc's mallopt (Linux)"
)

# the recorder batch's layout (federates.recbatch.BatchWriter._layout): ~380 kB of text joined, prefixed, encoded
_PROBE = """
import resource, sys
from federates.alloc import tune
applied = tune() if sys.argv[1] == "1" else False
texts = ['{"f_hz":59.999999999999986,"v_pu":1.0001730967739835}' * 2] * 2800
slot = "\\x00" * 31
for _ in range(5):
    (slot + slot.join(texts)).encode()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(50):
    (slot + slot.join(texts)).encode()
print(applied, (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 50)
"""


def _faults(tuned: bool, env: dict[str, str] | None = None) -> tuple[bool, float]:
    out = subprocess.run(
        [sys.executable, "-c", _PROBE, "1" if tuned else "0"], capture_output=True, text=True, check=True,
        env={**os.environ, **(env or {})}, timeout=60,
    ).stdout.split()  # fmt: skip
    return out[0] == "True", float(out[1])


def test_tuned_allocator_reuses_large_buffers() -> None:
    applied, tuned = _faults(True)
    assert applied
    _, default = _faults(False)
    if default < 20:
        pytest.skip(f"this glibc reuses such buffers by itself ({default:.0f} faults a call)")
    assert tuned < 5, (tuned, default)  # ~0 here, against ~155 (one per 4 KiB page of the two buffers)


def test_tuning_can_be_turned_off() -> None:
    applied, _ = _faults(True, {"COSIM_MALLOC_TUNE": "0"})
    assert not applied
