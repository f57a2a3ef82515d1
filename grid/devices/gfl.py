"""Grid-following inverter: PLL + current injection (GridLAB-D ``inverter_dyn`` GFL_CURRENT_SOURCE mode).

Model (physics.md §1b):

- PLL on the positive-sequence terminal voltage: u_q = Im(V₊·e^{−jθ}), Δω = kp·u_q + ∫ki·u_q, dθ/dt = Δω,
  f = (Δω + ω_ref)/2π.  (GridLAB-D runs one PLL per phase; a balanced positive-sequence PLL is used here so
  the injection stays balanced on an unbalanced bus.)
- Current references i_d = P_ref/u_d, i_q = −Q_ref/u_d, each limited to ±``i_max``, through a first-order lag
  ``tif``; the injected current is (i_d + j i_q)·e^{jθ} on phase a, balanced on b and c.  It is a pure current
  source (no admittance stamped), so it never forms voltage: in a de-energised island it injects nothing.
- "PV at available power": P_ref is the available power, changed with ``set_refs`` (no frequency-watt or
  volt-var functions are modelled).
- Ride-through: IEEE 1547-2018 trip timers (:mod:`grid.devices.ride_through`) on the PLL frequency and the
  per-phase terminal voltages; a tripped GFL injects zero current.
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from grid.devices._common import A_OP, PHASE_SHIFT, W_REF, SingleDevice, as_nodes, check_v_base, positive_sequence
from grid.devices.ride_through import RideThrough, RideThroughSettings, TripEvent

__all__ = ["Gfl", "GflBank", "GflMeasurement", "GflParams"]

_PS0, _PS1, _PS2 = (complex(x) for x in PHASE_SHIFT)
_A1 = complex(A_OP)
_A2 = complex(A_OP * A_OP)


class GflParams(BaseModel):
    """GFL parameters; defaults are GridLAB-D ``inverter_dyn`` values."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    rated_power_va: float = Field(gt=0, description="three-phase rating S_base (VA)")
    kp_pll: float = Field(50.0, gt=0, description="PLL proportional gain (rad/s per pu)")
    ki_pll: float = Field(900.0, gt=0, description="PLL integral gain (rad/s² per pu)")
    tif: float = Field(0.005, gt=0, description="current-reference lag (s)")
    i_max: float = Field(1.0, gt=0, description="limit on each of i_d, i_q (pu)")
    v_block_pu: float = Field(0.05, gt=0, lt=1, description="no current below this terminal voltage (pu)")
    ride_through: RideThroughSettings | None = Field(
        default_factory=RideThroughSettings,
        description="IEEE 1547-2018 trip settings (Category II defaults); None disables trips",
    )


@dataclass(frozen=True)
class GflMeasurement:
    """Local measurements of one GFL."""

    f_hz: float
    p_pu: float
    q_pu: float
    v_pu: float
    p_ref_pu: float
    online: bool


class GflBank:
    """All GFLs of a simulation (vectorised)."""

    obs_idx: np.ndarray  # (n, 3) indices of the bank's nodes among the solver's observed ones (set by GridSim)

    def __init__(
        self,
        params: Sequence[GflParams],
        nodes: Sequence[Sequence[int] | np.ndarray] | np.ndarray,
        v_base: Sequence[float] | np.ndarray,
        names: Sequence[str] | None = None,
    ) -> None:
        n = len(params)
        if len(nodes) != n or len(v_base) != n:
            raise ValueError("one node triple and one base voltage per GFL are required")
        self.n = n
        self.names = tuple(names) if names is not None else tuple(f"gfl{i}" for i in range(n))
        self.params = tuple(params)
        self.nodes = np.array([as_nodes(nd) for nd in nodes], dtype=np.int64).reshape(n, 3)

        def col(name: str) -> np.ndarray:
            return np.array([getattr(p, name) for p in params], dtype=float)

        self.s_base = col("rated_power_va")
        self.v_base = np.array([check_v_base(float(v)) for v in v_base], dtype=float)
        self.i_base = self.s_base / (3.0 * self.v_base)
        self.kp, self.ki, self.tif, self.i_max = col("kp_pll"), col("ki_pll"), col("tif"), col("i_max")
        self.v_block = col("v_block_pu")
        self.ride = RideThrough([p.ride_through for p in params], self.names)
        self._all_on = [True] * self.n  # (`online` as a list while the ride-through is quiet)
        self._inv_s = 1.0 / self.s_base
        self._inv_3vb = 1.0 / (3.0 * self.v_base)
        self._kc = [
            (float(self.kp[k]), float(self.ki[k]), float(self.tif[k]), float(self.i_max[k]), float(self.v_block[k]),
             float(self._inv_s[k]), float(self._inv_3vb[k]), float(self.i_base[k]))
            for k in range(n)
        ]
        # states, one value per device (Python numbers: the scalar kernel below)
        self._theta = [0.0] * n
        self._x_pll = [0.0] * n
        self._dw = [0.0] * n
        self._i_dq = [0j] * n  # i_d + j·i_q (pu)
        self._pset = [0.0] * n  # P reference (available power), pu
        self._q_ref = [0.0] * n
        self._pq = [0j] * n  # P_ref − j·Q_ref: i_ref = _pq / u_d
        self._out = [(0.0, 0.0, 0.0)] * n  # P, Q, mean |V| (pu) of the latest pass
        self._inorton = [(0j, 0j, 0j)] * n
        self._pred: list[tuple[Any, ...]] | None = None  # (floats and complex, by position)
        self._rows: list[tuple[float, float, float, float, float]] | None = None  # `out_rows` of the corrector
        # ride-through fast path: the continuous range per device (f low/high, V low/high), V_base
        ride = self.ride
        self._rt_range = [
            (float(ride._in_lo[0, k]), float(ride._in_hi[0, k]), float(ride._in_lo[1, k]),
             float(ride._in_hi[1, k]), float(self.v_base[k]))
            for k in range(n)
        ]

    # ---- array views of the state (the kernel works on lists) ------------------------------------------
    @property
    def theta(self) -> np.ndarray:
        """PLL angle (rad, in the 60 Hz frame)."""
        return np.array(self._theta, dtype=float)

    @property
    def x_pll(self) -> np.ndarray:
        """PLL integrator (rad/s)."""
        return np.array(self._x_pll, dtype=float)

    @property
    def dw(self) -> np.ndarray:
        """PLL frequency deviation of the latest pass (rad/s)."""
        return np.array(self._dw, dtype=float)

    @property
    def i_dq(self) -> np.ndarray:
        """i_d + j·i_q (pu)."""
        return np.array(self._i_dq, dtype=complex)

    @property
    def pset(self) -> np.ndarray:
        """P references (available power), pu."""
        return np.array(self._pset, dtype=float)

    @property
    def q_ref(self) -> np.ndarray:
        """Q references, pu."""
        return np.array(self._q_ref, dtype=float)

    @property
    def p_out(self) -> np.ndarray:
        """Terminal active power of the latest pass (pu)."""
        return np.array([o[0] for o in self._out], dtype=float)

    @property
    def q_out(self) -> np.ndarray:
        """Terminal reactive power of the latest pass (pu)."""
        return np.array([o[1] for o in self._out], dtype=float)

    @property
    def v_out(self) -> np.ndarray:
        """Mean terminal phase-voltage magnitude of the latest pass (pu)."""
        return np.array([o[2] for o in self._out], dtype=float)

    @property
    def i_d(self) -> np.ndarray:
        """d-axis current (pu)."""
        return self.i_dq.real

    @property
    def i_q(self) -> np.ndarray:
        """q-axis current (pu)."""
        return self.i_dq.imag

    @property
    def online(self) -> np.ndarray:
        """False for tripped GFLs."""
        return self.ride.online

    def admittance(self, k: int) -> np.ndarray:
        """A current source has no Norton admittance."""
        return np.zeros((3, 3), dtype=complex)

    def set_refs(self, k: int, p_ref_pu: float | None, q_ref_pu: float | None = None) -> None:
        """New P (available power) and/or Q references of device k (pu of its rating)."""
        for label, val in (("p_ref_pu", p_ref_pu), ("q_ref_pu", q_ref_pu)):
            if val is not None and not (np.isfinite(val) and abs(val) <= 1.0):
                raise ValueError(f"{self.names[k]}: {label} must be within ±1 pu, got {val}")
        if p_ref_pu is not None:
            self._pset[k] = float(p_ref_pu)
        if q_ref_pu is not None:
            self._q_ref[k] = float(q_ref_pu)
        self._pq[k] = self._pset[k] - 1j * self._q_ref[k]
        self._rows = None

    def initialize(self, v: np.ndarray) -> None:
        """Lock the PLL on the power-flow voltage and start the currents at their references."""
        self._rows = None
        v = np.asarray(v, dtype=complex).reshape(self.n, 3)
        vp = positive_sequence(v) / self.v_base
        self._theta = np.angle(vp).tolist()
        self._x_pll = [0.0] * self.n
        self._dw = [0.0] * self.n
        mag = np.abs(vp).tolist()
        self._i_dq = [self._ref_k(k, complex(mag[k]), mag[k] > self._kc[k][4]) for k in range(self.n)]
        vl = v.tolist()
        for k in range(self.n):
            self._inject_k(k, self._i_dq[k], self._theta[k], bool(self.ride.online[k]))
            self._measure_k(k, vl[k])

    # ---- scalar kernel (GFLs are few: plain floats beat numpy's per-call overhead) ---------------------
    def _ref_k(self, k: int, u: complex, live: bool) -> complex:
        """Current reference i_d + j·i_q = (P − jQ)/u_d, each part limited to ±i_max; 0 without voltage."""
        kc = self._kc[k]
        i_ref = self._pq[k] / max(u.real, kc[4])
        lim = kc[3]
        if abs(i_ref.real) > lim or abs(i_ref.imag) > lim:
            i_ref = complex(min(max(i_ref.real, -lim), lim), min(max(i_ref.imag, -lim), lim))
        return i_ref if live else 0j

    def _inject_k(self, k: int, i_dq: complex, theta: float, online: bool) -> None:
        ia = i_dq * cmath.exp(1j * theta) * (self._kc[k][7] * online)
        self._inorton[k] = (ia * _PS0, ia * _PS1, ia * _PS2)

    def _measure_k(self, k: int, vk: list[complex]) -> complex:
        """Terminal P, Q, mean |V| (stored) and the positive-sequence voltage (pu, returned)."""
        kc = self._kc[k]
        ia, ib, ic = self._inorton[k]
        va, vb, vc = vk
        s = va * ia.conjugate() + vb * ib.conjugate() + vc * ic.conjugate()
        self._out[k] = (s.real * kc[5], s.imag * kc[5], (abs(va) + abs(vb) + abs(vc)) * kc[6])
        return (va + _A1 * vb + _A2 * vc) * kc[6]

    def predict(self, v: np.ndarray | list[list[complex]], dt: float) -> None:
        """Euler predictor from the terminal voltages (n, 3, V; or rows of Python complex) of the latest solve."""
        vl = v if isinstance(v, list) else v.tolist()
        online = self._all_on if self.ride._quiet else self.ride.online.tolist()  # (quiet: all online)
        pred = []
        self._rows = None
        exp = cmath.exp
        a1, a2, ps0, ps1, ps2 = _A1, _A2, _PS0, _PS1, _PS2
        for k, ((va, vb, vc), (kp, ki, tif, lim, v_block, inv_s, inv_3vb, i_base)) in enumerate(
                zip(vl, self._kc, strict=True)):
            # terminal P, Q, mean |V| and the positive-sequence voltage (pu), as `_measure_k`
            ia, ib, ic = self._inorton[k]
            sv = va * ia.conjugate() + vb * ib.conjugate() + vc * ic.conjugate()
            self._out[k] = (sv.real * inv_s, sv.imag * inv_s, (abs(va) + abs(vb) + abs(vc)) * inv_3vb)
            vp = (va + a1 * vb + a2 * vc) * inv_3vb
            theta = self._theta[k]
            u = vp * exp(-1j * theta)  # u_d + j·u_q in the PLL frame
            live = abs(vp) > v_block
            u_q = u.imag if live else 0.0
            d_x = ki * u_q
            x_pll = self._x_pll[k]
            dw = kp * u_q + x_pll
            # current reference, as `_ref_k`
            ud = u.real
            i_ref = self._pq[k] / (v_block if v_block > ud else ud)
            if abs(i_ref.real) > lim or abs(i_ref.imag) > lim:
                i_ref = complex(min(max(i_ref.real, -lim), lim), min(max(i_ref.imag, -lim), lim))
            i_dq = self._i_dq[k]
            d_i = ((i_ref if live else 0j) - i_dq) / tif
            th_h = theta + dt * dw
            i_h = i_dq + dt * d_i
            pred.append((d_x, dw, d_i, x_pll + dt * d_x, th_h, i_h))
            self._dw[k] = dw
            i_a = i_h * exp(1j * th_h) * (i_base * online[k])  # as `_inject_k`
            self._inorton[k] = (i_a * ps0, i_a * ps1, i_a * ps2)
        self._pred = pred

    def correct(self, v: np.ndarray | list[list[complex]], dt: float) -> None:
        """Trapezoidal corrector from the predictor solve's terminal voltages (as for `predict`)."""
        if self._pred is None:
            raise RuntimeError("GflBank.correct() called without a preceding predict()")
        pred = self._pred
        self._pred = None
        vl = v if isinstance(v, list) else v.tolist()
        online = self._all_on if self.ride._quiet else self.ride.online.tolist()  # (quiet: all online)
        h = 0.5 * dt
        exp = cmath.exp
        a1, a2, ps0, ps1, ps2 = _A1, _A2, _PS0, _PS1, _PS2
        rows = []
        c2pi = 2.0 * math.pi
        for k, ((va, vb, vc), (kp, ki, tif, lim, v_block, inv_s, inv_3vb, i_base)) in enumerate(
                zip(vl, self._kc, strict=True)):
            d_x0, dw0, d_i0, x_h, th_h, i_h = pred[k]
            ia, ib, ic = self._inorton[k]
            sv = va * ia.conjugate() + vb * ib.conjugate() + vc * ic.conjugate()
            self._out[k] = (sv.real * inv_s, sv.imag * inv_s, (abs(va) + abs(vb) + abs(vc)) * inv_3vb)
            vp = (va + a1 * vb + a2 * vc) * inv_3vb
            u = vp * exp(-1j * th_h)
            live = abs(vp) > v_block
            u_q = u.imag if live else 0.0
            x_pll = self._x_pll[k] + h * (d_x0 + ki * u_q)
            self._x_pll[k] = x_pll
            self._theta[k] = theta = self._theta[k] + h * (dw0 + kp * u_q + x_h)
            ud = u.real
            i_ref = self._pq[k] / (v_block if v_block > ud else ud)
            if abs(i_ref.real) > lim or abs(i_ref.imag) > lim:
                i_ref = complex(min(max(i_ref.real, -lim), lim), min(max(i_ref.imag, -lim), lim))
            self._i_dq[k] = i_dq = self._i_dq[k] + h * (d_i0 + ((i_ref if live else 0j) - i_h) / tif)
            self._dw[k] = dw = kp * u_q + x_pll
            i_a = i_dq * exp(1j * theta) * (i_base * online[k])
            self._inorton[k] = (i_a * ps0, i_a * ps1, i_a * ps2)
            o = self._out[k]
            rows.append(((dw + W_REF) / c2pi, o[0], o[1], o[2], self._pset[k]))
        self._rows = rows

    def out_rows(self) -> list[tuple[float, float, float, float, float]]:
        """(f Hz, p pu, q pu, v pu, P reference pu) per device, as Python floats (the simulator's outputs)."""
        if self._rows is not None:
            return self._rows
        c = 2.0 * math.pi
        return [((dw + W_REF) / c, o[0], o[1], o[2], ps)
                for dw, o, ps in zip(self._dw, self._out, self._pset, strict=True)]

    @property
    def i_norton(self) -> np.ndarray:
        """Norton source currents (n, 3; A) of the latest pass."""
        return np.array(self._inorton, dtype=complex).reshape(self.n, 3)

    def norton_rows(self) -> list[tuple[complex, complex, complex]]:
        """The Norton currents per device as Python complex numbers (the simulator's injection assembly)."""
        return self._inorton

    @property
    def f_hz(self) -> np.ndarray:
        """PLL frequency (Hz)."""
        return np.array([(dw + W_REF) / (2.0 * math.pi) for dw in self._dw], dtype=float)

    def check_ride_through(self, t_s: float, dt: float, v: np.ndarray | list[list[complex]]) -> list[TripEvent]:
        """Advance the 1547 trip timers with the PLL frequency and the phase voltages v (n, 3, V; or rows).

        A trip zeroes the injection at once; the caller re-solves the network before the next step.
        """
        if not self.n:
            return []
        ride = self.ride
        if ride._quiet:  # fast path (scalar): every device inside its continuous range, no timer running
            inside = True
            two_pi = 2.0 * math.pi
            for (f_lo, f_hi, v_lo, v_hi, v_base), dw, (ua, ub, uc) in zip(
                    self._rt_range, self._dw, v if isinstance(v, list) else v.tolist(), strict=True):
                f = (dw + W_REF) / two_pi
                va, vb, vc = abs(ua) / v_base, abs(ub) / v_base, abs(uc) / v_base
                # (as min(va, vb, vc) > v_lo and max(va, vb, vc) < v_hi; NaN fails every comparison)
                if not (f_lo < f < f_hi and va > v_lo and vb > v_lo and vc > v_lo and va < v_hi and vb < v_hi
                        and vc < v_hi):
                    inside = False
                    break
            if inside:
                return []
        # timers running or a device tripped: the signals as Python floats (`RideThrough.update_rows`)
        two_pi = 2.0 * math.pi
        fs, lo, hi = [], [], []
        for (_, _, _, _, v_base), dw, (ua, ub, uc) in zip(
                self._rt_range, self._dw, v if isinstance(v, list) else v.tolist(), strict=True):
            fs.append((dw + W_REF) / two_pi)
            va, vb, vc = abs(ua) / v_base, abs(ub) / v_base, abs(uc) / v_base
            if not (math.isnan(va) or math.isnan(vb) or math.isnan(vc)):
                lo.append(min(va, vb, vc))
                hi.append(max(va, vb, vc))
            else:  # (NaN propagates, as through numpy's min/max)
                lo.append(math.nan)
                hi.append(math.nan)
        was = ride._on.copy()
        events = ride.update_rows(t_s, dt, fs, lo, hi)
        if events:
            online = ride._on
            for k in range(self.n):
                if online[k] and not was[k]:
                    self._i_dq[k] = 0j  # restart from zero current on reconnection
                self._inject_k(k, self._i_dq[k], self._theta[k], online[k])
        return events

    def measurement(self, k: int) -> GflMeasurement:
        """Local measurements of device k."""
        return GflMeasurement(f_hz=float(self.f_hz[k]), p_pu=float(self.p_out[k]), q_pu=float(self.q_out[k]),
                              v_pu=float(self.v_out[k]), p_ref_pu=float(self.pset[k]),
                              online=bool(self.online[k]))


class Gfl(SingleDevice):
    """One GFL with the per-device contract of docs/grid-api.md (a bank of one)."""

    def __init__(self, params: GflParams, nodes: Sequence[int], v_base: float, name: str = "gfl",
                 *, p_ref_pu: float = 0.0, q_ref_pu: float = 0.0) -> None:
        self._attach(GflBank([params], [nodes], [v_base], [name]), name)
        self.bank.set_refs(0, p_ref_pu, q_ref_pu)

    def initialize(self, v: np.ndarray, s: complex | None = None) -> None:
        """Lock on the power-flow voltage (3, V); ``s`` is implied by the references and ignored."""
        self.bank.initialize(np.asarray(v, dtype=complex)[None, :])

    def check_ride_through(self, t_s: float, dt: float, v_terminal: np.ndarray) -> list[TripEvent]:
        """Advance the trip timers one step."""
        return self.bank.check_ride_through(t_s, dt, np.asarray(v_terminal, dtype=complex)[None, :])

    def measurement(self) -> GflMeasurement:
        """Local measurements."""
        return self.bank.measurement(0)
