"""Grid-forming inverter: CERTS droop exactly as GridLAB-D ``inverter_dyn`` (GRID_FORMING, CONSTANT_DC_BUS).

Model (physics.md §1; GridLAB-D ``generators/inverter_dyn.cpp`` and ``cblock.cpp``):

- P, Q, V measurement low-pass filters (Tp, Tq, Tv) on the terminal power and the mean phase-voltage
  magnitude.
- P–f droop in the GridLAB-D (algebraic) form ``Δω = mp·(Pset − p) + Δω_Pmax + Δω_Pmin``: a step in ``Pset``
  moves the frequency instantly (§1.4), unlike the paper's first-order ODE.  Δω_Pmax/Δω_Pmin are the CERTS
  overload-mitigation PI loops, clamped to [−w_lim, 0] and [0, w_lim].
- Q–V droop ``V_ref = Vset − mq·q + ΔV_Qmax + ΔV_Qmin`` and the PI voltage loop giving the EMF magnitude E.
- Balanced internal EMF E∠θ_abc behind Z_f = Rfilter + jXfilter, converted to a Norton source; the terminal
  current is limited to ``imax`` per phase at its own angle (the Norton current is recomputed from the limited
  current), first at the previous solve's voltage (`predict`/`correct`), then at each network solve's own voltage
  (`GfmBank.relimit`, called by the simulator until the limit holds at the solution), as GridLAB-D applies it at
  every Newton-Raphson iteration (physics.md §11).

Stepping mirrors GridLAB-D's ``Cblock``: the predictor is forward Euler, the corrector trapezoidal, and the
blocks downstream of a filter are driven by the filter output *of the same pass* (so the angle integrator sees
Δω(p̂) in the predictor and Δω(p) in the corrector).  Only PSET_MODE is modelled (fset = 60 Hz).
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from grid.devices._common import W_REF, MeasuredRows, SingleDevice, as_nodes, check_v_base, positive_sequence

_BAL_ANGLES = np.array([0.0, -2.0 * np.pi / 3.0, 2.0 * np.pi / 3.0])

__all__ = ["LIMIT_REL_TOL", "Gfm", "GfmBank", "GfmMeasurement", "GfmParams"]

LIMIT_REL_TOL = 1e-7
"""relative overshoot of Imax (per phase) that `GfmBank.relimit` leaves in place after a network solve: of the order
of the current change that the solver's voltage tolerance (1e-8 pu) lets through the filter admittance
(|Y_f| = 1/|Z_f| ≈ 6.7 pu at the defaults, ~7e-8 pu of current)"""

class GfmParams(BaseModel):
    """GFM parameters; defaults are GridLAB-D ``inverter_dyn::create`` values (per unit on the rating)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    rated_power_va: float = Field(gt=0, description="three-phase rating S_base (VA)")
    rfilter: float = Field(0.01, gt=0, description="filter resistance (pu)")
    xfilter: float = Field(0.15, gt=0, description="filter reactance (pu)")
    tp: float = Field(0.01, gt=0, description="P measurement filter time constant (s)")
    tq: float = Field(0.01, gt=0, description="Q measurement filter time constant (s)")
    tv: float = Field(0.01, gt=0, description="V measurement filter time constant (s)")
    mp: float = Field(3.77, gt=0, description="P–f droop (rad/s per pu); 3.77 = 1 % of 2π·60")
    mq: float = Field(0.05, ge=0, description="Q–V droop (pu V per pu Q)")
    kpv: float = Field(0.0, ge=0, description="voltage loop proportional gain (pu/pu)")
    kiv: float = Field(5.86, ge=0, description="voltage loop integral gain (1/s)")
    e_max: float = Field(1.25, gt=0, description="upper limit of the internal EMF (pu)")
    e_min: float = Field(0.0, ge=0, description="lower limit of the internal EMF (pu)")
    kppmax: float = Field(3.0, ge=0, description="Pmax/Pmin loop proportional gain (rad/s per pu)")
    kipmax: float = Field(30.0, ge=0, description="Pmax/Pmin loop integral gain (rad/s² per pu)")
    w_lim: float = Field(200.0, gt=0, description="saturation of the Pmax/Pmin loop outputs (rad/s)")
    pmax: float = Field(1.5, description="overload-mitigation upper threshold (pu)")
    pmin: float = Field(0.0, description="overload-mitigation lower threshold (pu)")
    kpqmax: float = Field(3.0, ge=0, description="Qmax/Qmin loop proportional gain (pu V per pu Q)")
    kiqmax: float = Field(20.0, ge=0, description="Qmax/Qmin loop integral gain (pu V per pu Q per s)")
    qmax: float = Field(10.0, description="Qmax threshold (pu); the default 10 disables the loop")
    qmin: float = Field(-10.0, description="Qmin threshold (pu); the default −10 disables the loop")
    v_lim: float = Field(10.0, gt=0, description="saturation of the Qmax/Qmin loop outputs (pu)")
    imax: float = Field(2.0, gt=0, description="terminal current limit per phase (pu)")

    @model_validator(mode="after")
    def _ordered_limits(self) -> GfmParams:
        problems = []
        if self.e_min >= self.e_max:
            problems.append(f"e_min ({self.e_min}) must be below e_max ({self.e_max})")
        if self.pmin >= self.pmax:
            problems.append(f"pmin ({self.pmin}) must be below pmax ({self.pmax})")
        if self.qmin >= self.qmax:
            problems.append(f"qmin ({self.qmin}) must be below qmax ({self.qmax})")
        if problems:
            raise ValueError("; ".join(problems))
        return self

@dataclass(frozen=True)
class GfmMeasurement:
    """Local measurements of one GFM (what a DAC at the inverter sees)."""

    f_hz: float
    """droop frequency (Δω + ω_ref)/2π"""
    p_pu: float
    """terminal active power, pu of the rating"""
    q_pu: float
    """terminal reactive power, pu of the rating"""
    s_pu: float
    """terminal apparent power, pu of the rating"""
    v_pu: float
    """mean phase-voltage magnitude at the terminal, pu of the nominal L-N voltage"""
    pset_pu: float
    """active droop set-point in force"""
    current_limited: bool
    """True when the Imax limit is active on any phase"""

class GfmBank(MeasuredRows):
    """All GFMs of a simulation, advanced together (vectorised over devices)."""

    obs_idx: np.ndarray  # (n, 3) indices of the bank's nodes among the solver's observed ones (set by GridSim)

    def __init__(
        self,
        params: Sequence[GfmParams],
        nodes: Sequence[Sequence[int] | np.ndarray] | np.ndarray,
        v_base: Sequence[float] | np.ndarray,
        names: Sequence[str] | None = None,
    ) -> None:
        n = len(params)
        if len(nodes) != n or len(v_base) != n:
            raise ValueError(
                f"got {n} parameter sets, {len(nodes)} node triples and {len(v_base)} base voltages"
            )
        self.n = n
        self.names = tuple(names) if names is not None else tuple(f"gfm{i}" for i in range(n))
        if len(self.names) != n:
            raise ValueError("one name per GFM is required")
        self.params = tuple(params)
        self.nodes = np.array([as_nodes(nd) for nd in nodes], dtype=np.int64).reshape(n, 3)

        def col(name: str) -> np.ndarray:
            return np.array([getattr(p, name) for p in params], dtype=float)

        self.s_base = col("rated_power_va")
        self.v_base = np.array([check_v_base(float(v)) for v in v_base], dtype=float)
        self.i_base = self.s_base / (3.0 * self.v_base)
        z_base = self.v_base**2 / (self.s_base / 3.0)
        self.zf_pu = col("rfilter") + 1j * col("xfilter")
        self.yf = 1.0 / (self.zf_pu * z_base)  # S, per phase
        # parameter columns (one value per device)
        self.tp, self.tq, self.tv = col("tp"), col("tq"), col("tv")
        self.mp, self.mq, self.kpv = col("mp"), col("mq"), col("kpv")
        self.kiv, self.e_max, self.e_min = col("kiv"), col("e_max"), col("e_min")
        self.kppmax, self.kipmax, self.w_lim = col("kppmax"), col("kipmax"), col("w_lim")
        self.pmax, self.pmin, self.kpqmax = col("pmax"), col("pmin"), col("kpqmax")
        self.kiqmax, self.qmax, self.qmin = col("kiqmax"), col("qmax"), col("qmin")
        self.v_lim, self.imax = col("v_lim"), col("imax")
        # stacked parameters so that one numpy call covers every device and block
        self._tau = np.vstack([self.tp, self.tq, self.tv])  # P, Q, V filters
        # PI blocks (rows): Qmax, Qmin (ΔV, driven by q) and Pmax, Pmin (Δω, driven by p)
        self._pi_thr = np.vstack([self.qmax, self.qmin, self.pmax, self.pmin])
        self._pi_kp = np.vstack([self.kpqmax, self.kpqmax, self.kppmax, self.kppmax])
        self._pi_ki = np.vstack([self.kiqmax, self.kiqmax, self.kipmax, self.kipmax])
        zero = np.zeros(n)
        self._pi_lo = np.vstack([-self.v_lim, zero, -self.w_lim, zero])
        self._pi_hi = np.vstack([zero, self.v_lim, zero, self.w_lim])
        self._pi_src = np.array([1, 1, 0, 0])  # which filter output drives each PI row
        self._e_scale = self.i_base / self.zf_pu  # A per pu of EMF
        self._inv_s = 1.0 / self.s_base
        self._inv_3vb = 1.0 / (3.0 * self.v_base)
        self._i_lim = (self.imax * self.i_base)[:, None]
        # per-device constants as Python numbers for the scalar kernel (see `predict`)
        # per device: its constants (floats, and the filter admittance yf, complex) unpacked by position
        self._kc: list[tuple[Any, ...]] = [
            (*(float(a) for a in (
                self.tp[k], self.tq[k], self.tv[k], self.mp[k], self.mq[k], self.kpv[k], self.kiv[k],
                self.e_max[k], self.e_min[k], self.kppmax[k], self.kipmax[k], self.w_lim[k], self.pmax[k],
                self.pmin[k], self.kpqmax[k], self.kiqmax[k], self.qmax[k], self.qmin[k], self.v_lim[k],
                self._inv_s[k], self._inv_3vb[k], self.imax[k] * self.i_base[k])),
             complex(self._e_scale[k]), complex(self.yf[k]))
            for k in range(n)
        ]
        # (Y_f in S, Imax in A, Imax·(1 + LIMIT_REL_TOL) in A) per device for `relimit`
        self._relim = [(complex(self.yf[k]), float(self._i_lim[k, 0]), float(self._i_lim[k, 0]) * (1.0 + LIMIT_REL_TOL))
                       for k in range(n)]
        # states (corrected values at the end of the last step), one list per device:
        # [p̂, q̂, v̂ (filters), x_Qmax, x_Qmin, x_Pmax, x_Pmin (PI integrators), x_v, θa, θb, θc]
        self._x: list[list[Any]] = [[0.0] * 11 for _ in range(n)]  # (floats and complex, by position)
        self._pset = [0.0] * n
        self._vset = [1.0] * n
        # outputs of the latest pass: E, Δω, unfiltered P, Q (pu) and mean |V| (pu) at the terminal
        self._e_mag = [1.0] * n
        self._dw = [0.0] * n
        self._meas: list[list[float]] = [[0.0, 0.0, 0.0] for _ in range(n)]
        self._limited = [False] * n
        self._inorton = [(0j, 0j, 0j)] * n
        #: the change of the Norton currents (A; phases a, b, c per device, flat) made by the latest `relimit`
        #: that changed any (the simulator's warm start for the re-solve that follows)
        self.relimit_delta: list[complex] = [0j] * (3 * n)
        self._pred: list[tuple[Any, ...]] | None = None
        self._rows: list[tuple[Any, ...]] | None = None  # `out_rows` of the corrector
        self.initialized = False

    # ---- state views (arrays, for callers and tests; the kernel works on the lists) --------------------
    @property
    def filt(self) -> np.ndarray:
        """Filtered p, q, v (3, n; pu)."""
        return np.array([x[0:3] for x in self._x], dtype=float).reshape(self.n, 3).T.copy()

    @property
    def x_pi(self) -> np.ndarray:
        """PI integrators (4, n): Qmax, Qmin (ΔV) and Pmax, Pmin (Δω)."""
        return np.array([x[3:7] for x in self._x], dtype=float).reshape(self.n, 4).T.copy()

    @property
    def x_v(self) -> np.ndarray:
        """Voltage-loop integrators (pu)."""
        return np.array([x[7] for x in self._x], dtype=float)

    @property
    def theta(self) -> np.ndarray:
        """EMF phase angles (n, 3; rad, in the 60 Hz frame)."""
        return np.array([x[8:11] for x in self._x], dtype=float).reshape(self.n, 3)

    @property
    def e_mag(self) -> np.ndarray:
        """Internal EMF magnitude of the latest pass (pu)."""
        return np.array(self._e_mag, dtype=float)

    @property
    def dw(self) -> np.ndarray:
        """Droop frequency deviation of the latest pass (rad/s)."""
        return np.array(self._dw, dtype=float)

    @property
    def pset(self) -> np.ndarray:
        """Droop set-points (pu)."""
        return np.array(self._pset, dtype=float)

    @property
    def vset(self) -> np.ndarray:
        """Voltage set-points (pu)."""
        return np.array(self._vset, dtype=float)

    @property
    def limited(self) -> np.ndarray:
        """True where the Imax limit was active on any phase in the latest pass."""
        return np.array(self._limited, dtype=bool)

    @property
    def meas(self) -> np.ndarray:
        """Unfiltered P, Q (pu) and mean |V| (pu) at the terminal in the latest pass (3, n)."""
        return np.array(self._meas, dtype=float).reshape(self.n, 3).T.copy()

    # ---- network interface -------------------------------------------------------------------------
    def admittance(self, k: int) -> np.ndarray:
        """Norton admittance of device k (3×3, S): the filter admittance on the diagonal, phases uncoupled."""
        return np.eye(3) * self.yf[k]

    def terminal_current(self, v: np.ndarray) -> np.ndarray:
        """Terminal currents (n, 3) in A for terminal voltages v (n, 3)."""
        return self.i_norton - self.yf[:, None] * v

    def initialize(self, v: np.ndarray, i_term: np.ndarray) -> None:
        """Set states consistent with a power-flow solution (GridLAB-D first deltamode entry).

        The EMF per phase is V + Z_f·I; E is its mean magnitude and θ balanced (120° apart) at the angle of
        its positive sequence.  When the power flow already modelled the source as a balanced EMF behind Z_f
        (as ``GridSim`` does) this reproduces it exactly.  Pset = P0, Vset = v0 + mq·q0 and all PI integrators
        start at zero.
        """
        v = np.asarray(v, dtype=complex).reshape(self.n, 3)
        i_term = np.asarray(i_term, dtype=complex).reshape(self.n, 3)
        e = v / self.v_base[:, None] + self.zf_pu[:, None] * i_term / self.i_base[:, None]
        s = (v * i_term.conj()).sum(axis=1)
        p0, q0 = s.real / self.s_base, s.imag / self.s_base
        v0 = np.abs(v).mean(axis=1) / self.v_base
        vset = v0 + self.mq * q0
        e_mag = np.abs(e).mean(axis=1)
        # balanced internal EMF (GridLAB-D: angles 120° apart from the power flow): anchored at the angle of
        # the positive-sequence EMF, so on an unbalanced bus the source's positive sequence matches the flow
        theta = np.angle(positive_sequence(e))[:, None] + _BAL_ANGLES[None, :]
        for k in range(self.n):
            self._x[k] = [float(p0[k]), float(q0[k]), float(v0[k]), 0.0, 0.0, 0.0, 0.0, float(e_mag[k]),
                          *(float(t) for t in theta[k])]
            self._meas[k] = [float(p0[k]), float(q0[k]), float(v0[k])]
        self._pset = p0.tolist()
        self._vset = vset.tolist()
        self._e_mag = e_mag.tolist()
        self._dw = [0.0] * self.n
        i_n = self._e_scale[:, None] * e_mag[:, None] * np.exp(1j * theta)
        self._inorton = [tuple(row) for row in i_n.tolist()]
        vl = v.tolist()
        for k in range(self.n):
            self._limit_k(k, vl[k])
        self._pred = None
        self._rows = None
        self.initialized = True

    # ---- integration (scalar kernel) -------------------------------------------------------------------
    # Limits are inline conditionals ``lo if x < lo else hi if x > hi else x``: as np.minimum(np.maximum())
    # they pass NaN through, at a fraction of the cost of the min()/max() builtins.
    # GFMs are few (one to a handful per microgrid).  At that size numpy's per-call overhead (~0.5 µs per
    # operation, ~70 operations per pass) costs several times more than plain float arithmetic, so the
    # equations run as a loop over devices on Python floats (the diesel bank does the same).
    def _measure_k(self, k: int, vk: list[complex]) -> list[float]:
        """Unfiltered P, Q (pu) and mean |V| (pu) of device k for terminal voltages vk and its source."""
        kc = self._kc[k]
        yf = kc[23]
        ia, ib, ic = self._inorton[k]
        va, vb, vc = vk
        s = (va * (ia - yf * va).conjugate() + vb * (ib - yf * vb).conjugate()
             + vc * (ic - yf * vc).conjugate())
        m = [s.real * kc[19], s.imag * kc[19], (abs(va) + abs(vb) + abs(vc)) * kc[20]]
        self._meas[k] = m
        return m

    def predict(self, v: np.ndarray | list[list[complex]], dt: float) -> None:
        """Forward-Euler predictor from the terminal voltages v (n, 3, V; or rows of Python complex) of the latest
        network solve.

        As in GridLAB-D's Cblock, the integrators downstream of the filters are driven by the *predicted*
        filter outputs, and E and Δω are the block outputs at the predicted states.
        """
        vl = v if isinstance(v, list) else v.tolist()
        pred = []
        exp = cmath.exp
        self._rows = None
        # (the bank's lists as locals: an attribute lookup per use costs more than the arithmetic it feeds)
        xs, inorton, meas, e_mags, dws = self._x, self._inorton, self._meas, self._e_mag, self._dw
        limited, vsets, psets = self._limited, self._vset, self._pset
        for k, (x, kc, vk) in enumerate(zip(xs, self._kc, vl, strict=True)):
            (tp, tq, tv, mp, mq, kpv, kiv, e_max, e_min, kppmax, kipmax, w_lim, pmax, pmin, kpqmax, kiqmax, qmax,
             qmin, v_lim, inv_s, inv_3vb, i_lim, e_scale, yf) = kc
            # unfiltered P, Q, mean |V| at the terminal (as `_measure_k`)
            ia, ib, ic = inorton[k]
            va, vb, vc = vk
            ya, yb, yc = yf * va, yf * vb, yf * vc
            sm = va * (ia - ya).conjugate() + vb * (ib - yb).conjugate() + vc * (ic - yc).conjugate()
            m0, m1, m2 = sm.real * inv_s, sm.imag * inv_s, (abs(va) + abs(vb) + abs(vc)) * inv_3vb
            meas[k] = [m0, m1, m2]
            x0, x1, x2 = x[0], x[1], x[2]
            dfp = (m0 - x0) / tp
            dfq = (m1 - x1) / tq
            dfv = (m2 - x2) / tv
            fp = x0 + dt * dfp
            fq = x1 + dt * dfq
            fv = x2 + dt * dfv
            # PI rows: Qmax, Qmin (ΔV, driven by q), Pmax, Pmin (Δω, driven by p)
            u0, u1, u2, u3 = qmax - fq, qmin - fq, pmax - fp, pmin - fp
            d0, d1, d2, d3 = kiqmax * u0, kiqmax * u1, kipmax * u2, kipmax * u3
            h0 = x[3] + dt * d0
            h0 = -v_lim if h0 < -v_lim else 0.0 if h0 > 0.0 else h0
            h1 = x[4] + dt * d1
            h1 = 0.0 if h1 < 0.0 else v_lim if h1 > v_lim else h1
            h2 = x[5] + dt * d2
            h2 = -w_lim if h2 < -w_lim else 0.0 if h2 > 0.0 else h2
            h3 = x[6] + dt * d3
            h3 = 0.0 if h3 < 0.0 else w_lim if h3 > w_lim else h3
            y0 = h0 + kpqmax * u0
            y1 = h1 + kpqmax * u1
            y01 = ((-v_lim if y0 < -v_lim else 0.0 if y0 > 0.0 else y0)
                   + (0.0 if y1 < 0.0 else v_lim if y1 > v_lim else y1))
            y0 = h2 + kppmax * u2
            y1 = h3 + kppmax * u3
            y23 = ((-w_lim if y0 < -w_lim else 0.0 if y0 > 0.0 else y0)
                   + (0.0 if y1 < 0.0 else w_lim if y1 > w_lim else y1))
            u_v = vsets[k] - mq * fq + y01 - fv
            d_v = kiv * u_v
            x_v_h = x[7] + dt * d_v
            x_v_h = e_min if x_v_h < e_min else e_max if x_v_h > e_max else x_v_h
            e_mag = x_v_h + kpv * u_v
            e_mag = e_min if e_mag < e_min else e_max if e_mag > e_max else e_mag
            dw = mp * (psets[k] - fp) + y23
            pred.append((dfp, dfq, dfv, fp, fq, fv, d0, d1, d2, d3, d_v, dw))
            e_mags[k] = e_mag
            dws[k] = dw
            a = e_scale * e_mag  # (as `_set_source_k`, then the Imax check of `_limit_k`)
            ddw = dt * dw
            na, nb, nc = a * exp(1j * (x[8] + ddw)), a * exp(1j * (x[9] + ddw)), a * exp(1j * (x[10] + ddw))
            inorton[k] = (na, nb, nc)
            if abs(na - ya) > i_lim or abs(nb - yb) > i_lim or abs(nc - yc) > i_lim:
                self._limit_k(k, vk)
            else:
                limited[k] = False
        self._pred = pred

    def correct(self, v: np.ndarray | list[list[complex]], dt: float) -> None:
        """Trapezoidal corrector from the terminal voltages v (n, 3, V; or rows) of the predictor's network solve."""
        if self._pred is None:
            raise RuntimeError("GfmBank.correct() called without a preceding predict()")
        pred = self._pred
        self._pred = None
        h = 0.5 * dt
        vl = v if isinstance(v, list) else v.tolist()
        exp = cmath.exp
        rows = []
        c2pi = 2.0 * math.pi
        xs, inorton, meas, e_mags, dws = self._x, self._inorton, self._meas, self._e_mag, self._dw
        limited, vsets, psets = self._limited, self._vset, self._pset
        for k, (x, kc, vk, pk) in enumerate(zip(xs, self._kc, vl, pred, strict=True)):
            (tp, tq, tv, mp, mq, kpv, kiv, e_max, e_min, kppmax, kipmax, w_lim, pmax, pmin, kpqmax, kiqmax, qmax,
             qmin, v_lim, inv_s, inv_3vb, i_lim, e_scale, yf) = kc
            dfp0, dfq0, dfv0, fp_h, fq_h, fv_h, d00, d10, d20, d30, d_v0, dw0 = pk
            ia, ib, ic = inorton[k]
            va, vb, vc = vk
            ya, yb, yc = yf * va, yf * vb, yf * vc
            sm = va * (ia - ya).conjugate() + vb * (ib - yb).conjugate() + vc * (ic - yc).conjugate()
            m0, m1, m2 = sm.real * inv_s, sm.imag * inv_s, (abs(va) + abs(vb) + abs(vc)) * inv_3vb
            meas[k] = [m0, m1, m2]
            fp = x[0] + h * (dfp0 + (m0 - fp_h) / tp)
            fq = x[1] + h * (dfq0 + (m1 - fq_h) / tq)
            fv = x[2] + h * (dfv0 + (m2 - fv_h) / tv)
            u0, u1, u2, u3 = qmax - fq, qmin - fq, pmax - fp, pmin - fp
            x0 = x[3] + h * (d00 + kiqmax * u0)
            x0 = -v_lim if x0 < -v_lim else 0.0 if x0 > 0.0 else x0
            x1 = x[4] + h * (d10 + kiqmax * u1)
            x1 = 0.0 if x1 < 0.0 else v_lim if x1 > v_lim else x1
            x2 = x[5] + h * (d20 + kipmax * u2)
            x2 = -w_lim if x2 < -w_lim else 0.0 if x2 > 0.0 else x2
            x3 = x[6] + h * (d30 + kipmax * u3)
            x3 = 0.0 if x3 < 0.0 else w_lim if x3 > w_lim else x3
            y0 = x0 + kpqmax * u0
            y1 = x1 + kpqmax * u1
            y01 = ((-v_lim if y0 < -v_lim else 0.0 if y0 > 0.0 else y0)
                   + (0.0 if y1 < 0.0 else v_lim if y1 > v_lim else y1))
            y0 = x2 + kppmax * u2
            y1 = x3 + kppmax * u3
            y23 = ((-w_lim if y0 < -w_lim else 0.0 if y0 > 0.0 else y0)
                   + (0.0 if y1 < 0.0 else w_lim if y1 > w_lim else y1))
            u_v = vsets[k] - mq * fq + y01 - fv
            x_v = x[7] + h * (d_v0 + kiv * u_v)
            x_v = e_min if x_v < e_min else e_max if x_v > e_max else x_v
            e_mag = x_v + kpv * u_v
            e_mag = e_min if e_mag < e_min else e_max if e_mag > e_max else e_mag
            pset = psets[k]
            dw = mp * (pset - fp) + y23
            dth = h * (dw0 + dw)
            tha, thb, thc = x[8] + dth, x[9] + dth, x[10] + dth
            xs[k] = [fp, fq, fv, x0, x1, x2, x3, x_v, tha, thb, thc]
            e_mags[k] = e_mag
            dws[k] = dw
            a = e_scale * e_mag
            na, nb, nc = a * exp(1j * tha), a * exp(1j * thb), a * exp(1j * thc)
            inorton[k] = (na, nb, nc)
            if abs(na - ya) > i_lim or abs(nb - yb) > i_lim or abs(nc - yc) > i_lim:
                self._limit_k(k, vk)
            else:
                limited[k] = False
            rows.append(((dw + W_REF) / c2pi, m0, m1, m2, pset))
        self._rows = rows

    def _set_source_k(self, k: int, e_mag: float, tha: float, thb: float, thc: float, vk: list[complex]) -> None:
        a = self._kc[k][22] * e_mag
        self._inorton[k] = (a * cmath.exp(1j * tha), a * cmath.exp(1j * thb), a * cmath.exp(1j * thc))
        self._limit_k(k, vk)

    def _limit_k(self, k: int, vk: list[complex]) -> None:
        """Imax: scale a phase current above the limit back to Imax at the same angle (as GridLAB-D)."""
        kc = self._kc[k]
        yf, i_lim = kc[23], kc[21]
        na, nb, nc = self._inorton[k]
        va, vb, vc = vk
        ta, tb, tc = na - yf * va, nb - yf * vb, nc - yf * vc
        ma, mb, mc = abs(ta), abs(tb), abs(tc)
        if ma > i_lim or mb > i_lim or mc > i_lim:
            self._limited[k] = True
            it, mag = (ta, tb, tc), (ma, mb, mc)
            self._inorton[k] = tuple(
                it[j] * (i_lim / max(mag[j], 1e-300) if mag[j] > i_lim else 1.0) + yf * vk[j] for j in range(3))
        else:
            self._limited[k] = False

    def relimit(self, v: list[list[complex]]) -> bool:
        """Re-apply Imax at the terminal voltages v (rows of three complex, V) of a network solve; True if any
        Norton current changed (the caller then solves the network again).

        GridLAB-D applies the limit inside its Newton-Raphson power flow: ``inverter_dyn::updateCurrInjection``
        runs at every NR iteration and, per phase, scales the terminal current I_i = I_N,i − Y_f·V_i back to Imax
        at its angle and rewrites the injection, I_N,i ← Imax·I_i/|I_i| + Y_f·V_i.  Once the solve converges,
        |I_i| ≤ Imax holds at the *solved* voltage.  `predict`/`correct` limit at the voltage of the previous
        solve; as a Norton source behind Y_f the current then moves by Y_f·ΔV in the solve that follows.  Called
        after each solve until it returns False, this method gives GridLAB-D's fixed point.  As there, a current
        that fell below Imax is left where it is: within one step the limit only lowers currents.  A phase
        changes only if |I_i| > Imax·(1 + LIMIT_REL_TOL).
        """
        changed = False
        inorton = self._inorton
        for k, (yf, i_lim, lim) in enumerate(self._relim):
            va, vb, vc = v[k]
            ia, ib, ic = inorton[k]
            ta, tb, tc = ia - yf * va, ib - yf * vb, ic - yf * vc
            ma, mb, mc = abs(ta), abs(tb), abs(tc)
            if ma > lim or mb > lim or mc > lim:
                if not changed:
                    old = list(inorton)
                inorton[k] = (ta * (i_lim / ma) + yf * va if ma > lim else ia,
                              tb * (i_lim / mb) + yf * vb if mb > lim else ib,
                              tc * (i_lim / mc) + yf * vc if mc > lim else ic)
                self._limited[k] = True
                changed = True
        if changed:
            self.relimit_delta = [a - b for new, prev in zip(inorton, old, strict=True)
                                  for a, b in zip(new, prev, strict=True)]
        return changed

    def out_rows(self) -> list[tuple[float, float, float, float, float]]:
        """(f Hz, p pu, q pu, v pu, pset pu) per device, as Python floats (the simulator's outputs)."""
        if self._rows is not None:
            return self._rows
        c = 2.0 * math.pi
        return [((dw + W_REF) / c, m[0], m[1], m[2], ps)
                for dw, m, ps in zip(self._dw, self._meas, self._pset, strict=True)]

    @property
    def i_norton(self) -> np.ndarray:
        """Norton source currents (n, 3; A) of the latest pass."""
        return np.array(self._inorton, dtype=complex).reshape(self.n, 3)

    def norton_rows(self) -> list[tuple[complex, complex, complex]]:
        """The Norton currents per device as Python complex numbers (the simulator's injection assembly)."""
        return self._inorton

    @property
    def f_hz(self) -> np.ndarray:
        """Droop frequency of each GFM (Hz)."""
        return np.array([(dw + W_REF) / (2.0 * math.pi) for dw in self._dw], dtype=float)

    def set_pset(self, k: int, pset_pu: float) -> None:
        """Change the droop set-point of device k (pu of its rating); takes effect in the next pass."""
        if not math.isfinite(pset_pu) or abs(pset_pu) > 10.0:
            raise ValueError(f"Pset of {self.names[k]} must be finite and within ±10 pu, got {pset_pu}")
        self._pset[k] = float(pset_pu)
        self._rows = None

    def measurement(self, k: int) -> GfmMeasurement:
        """Local measurements of device k after the latest pass."""
        p, q = float(self.p_out[k]), float(self.q_out[k])
        return GfmMeasurement(
            f_hz=float(self.f_hz[k]), p_pu=p, q_pu=q, s_pu=float(np.hypot(p, q)), v_pu=float(self.v_out[k]),
            pset_pu=float(self.pset[k]), current_limited=bool(self.limited[k]),
        )

class Gfm(SingleDevice):
    """One GFM with the per-device contract of docs/grid-api.md (a bank of one)."""

    def __init__(self, params: GfmParams, nodes: Sequence[int], v_base: float, name: str = "gfm") -> None:
        self._attach(GfmBank([params], [nodes], [v_base], [name]), name)

    def initialize(self, v: np.ndarray, s: complex) -> None:
        """Initialise from a power flow: terminal voltages v (3, V) and the total output power s (VA).

        The terminal current is taken balanced in power (s/3 per phase), which is exact for a balanced bus.
        """
        v = np.asarray(v, dtype=complex)
        i_term = np.conj(s / 3.0 / v)
        self.bank.initialize(v[None, :], i_term[None, :])

    def set_pset(self, pset_pu: float) -> None:
        """New droop set-point (pu)."""
        self.bank.set_pset(0, pset_pu)

    def measurement(self) -> GfmMeasurement:
        """The DAC's local measurements."""
        return self.bank.measurement(0)
