"""Shared constants and helpers for the device banks (internal)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

F_NOMINAL_HZ = 60.0
W_REF = 2.0 * math.pi * F_NOMINAL_HZ
"""Rotating-frame speed (rad/s): every network phasor is expressed in a frame turning at 2π·60."""

PHASE_SHIFT = np.exp(-2j * np.pi / 3 * np.arange(3))
"""Balanced a, b, c rotation (1, a², a) so that a positive-sequence quantity x maps to x·PHASE_SHIFT."""

A_OP = np.exp(2j * np.pi / 3)


def positive_sequence(x: np.ndarray) -> np.ndarray:
    """Positive-sequence component of (n, 3) abc phasors (phase-a referred)."""
    return (x[:, 0] + A_OP * x[:, 1] + A_OP * A_OP * x[:, 2]) / 3.0


def as_nodes(nodes: Sequence[int] | np.ndarray) -> np.ndarray:
    """Validate a device's three terminal node indices (phases a, b, c of its bus)."""
    arr = np.asarray(nodes, dtype=np.int64)
    if arr.shape != (3,):
        raise ValueError(f"a three-phase device needs exactly 3 terminal nodes, got shape {arr.shape}")
    if len(set(arr.tolist())) != 3 or (arr < 0).any():
        raise ValueError(f"terminal nodes must be 3 distinct non-negative indices, got {arr.tolist()}")
    return arr


def check_v_base(v_base: float) -> float:
    """Nominal line-to-neutral voltage of the device's bus (V); must be positive and finite."""
    if not (math.isfinite(v_base) and v_base > 0.0):
        raise ValueError(f"v_base (line-to-neutral V) must be positive and finite, got {v_base}")
    return float(v_base)


class MeasuredRows:
    """``p_out``, ``q_out``, ``v_out`` arrays from the bank's ``_meas`` rows (p, q, |v| in pu, one per device).

    The diesel and GFM banks keep their latest-pass measurements as rows of Python floats (cheaper than arrays
    for a handful of devices); these views build the arrays on demand.
    """

    _meas: list[Any]

    @property
    def p_out(self) -> np.ndarray:
        """Terminal active power of the latest pass (pu)."""
        return np.array([m[0] for m in self._meas], dtype=float)

    @property
    def q_out(self) -> np.ndarray:
        """Terminal reactive power of the latest pass (pu)."""
        return np.array([m[1] for m in self._meas], dtype=float)

    @property
    def v_out(self) -> np.ndarray:
        """Mean terminal phase-voltage magnitude of the latest pass (pu)."""
        return np.array([m[2] for m in self._meas], dtype=float)


class SingleDevice:
    """The per-device contract of docs/grid-api.md on top of a bank of one (shared by Gfm, Diesel, Gfl)."""

    bank: Any
    name: str
    nodes: np.ndarray

    def _attach(self, bank: Any, name: str) -> None:
        self.bank = bank
        self.name = name
        self.nodes = bank.nodes[0]

    def norton_admittance(self) -> np.ndarray:
        """3×3 Norton admittance (S); zero for a current source."""
        return self.bank.admittance(0)

    def norton_current(self) -> np.ndarray:
        """(3,) Norton source current (A) for the present state."""
        return self.bank.i_norton[0].copy()

    def predict(self, v_terminal: np.ndarray, dt: float) -> None:
        """Euler predictor from the terminal voltages (3, V)."""
        self.bank.predict(np.asarray(v_terminal, dtype=complex)[None, :], dt)

    def correct(self, v_terminal: np.ndarray, dt: float) -> None:
        """Trapezoidal corrector from the terminal voltages (3, V) of the predictor solve."""
        self.bank.correct(np.asarray(v_terminal, dtype=complex)[None, :], dt)
