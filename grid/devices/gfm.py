"""Grid-forming inverter: CERTS droop exactly as GridLAB-D ``inverter_dyn`` (GRID_FORMING, CONSTANT_DC_BUS).

Model (physics.md §1; GridLAB-D ``generators/inverter_dyn.cpp`` and ``cblock.cpp``):

- P, Q, V measurement low-pass filters (Tp, Tq, Tv) on the terminal power and the mean phase-voltage
  magnitude.
- P–f droop in the GridLAB-D (algebraic) form ``Δω = mp·(Pset − p) + Δω_Pmax + Δω_Pmin``: a step in ``Pset``
  moves the frequency instantly (§1.4), unlike the paper's first-order ODE.  Δω_Pmax/Δω_Pmin are the CERTS
  overload-mitigation PI loops, clamped to [−w_lim, 0] and [0, w_lim].
- Q–V droop ``V_ref = Vset − mq·q + ΔV_Qmax + ΔV_Qmin`` and the PI voltage loop giving the EMF magnitude E.
- Balanced internal EMF E∠θ_abc behind Z_f = Rfilter + jXfilter, converted to a Norton source; the terminal
  current is limited to ``imax`` at the same angle (the EMF is recomputed from the limited current).

Stepping mirrors GridLAB-D's ``Cblock``: the predictor is forward Euler, the corrector trapezoidal, and the
blocks downstream of a filter are driven by the filter output *of the same pass* (so the angle integrator sees
Δω(p̂) in the predictor and Δω(p) in the corrector).  Only PSET_MODE is modelled (fset = 60 Hz).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from grid.devices._common import W_REF, as_nodes, check_v_base

__all__ = ["Gfm", "GfmBank", "GfmMeasurement", "GfmParams"]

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

class GfmBank:
    """All GFMs of a simulation, advanced together (vectorised over devices)."""

    def __init__(
        self,
        params: Sequence[GfmParams],
        nodes: Sequence[Sequence[int]] | np.ndarray,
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
        for name in ("tp", "tq", "tv", "mp", "mq", "kpv", "kiv", "e_max", "e_min", "kppmax", "kipmax",
                     "w_lim", "pmax", "pmin", "kpqmax", "kiqmax", "qmax", "qmin", "v_lim", "imax"):
            setattr(self, name, col(name))
        z = np.zeros(n)
        # states (corrected values at the end of the last step)
        self.p, self.q, self.v = z.copy(), z.copy(), z.copy()
        self.x_v = z.copy()  # voltage-loop integrator
        self.x_pmax, self.x_pmin, self.x_qmax, self.x_qmin = z.copy(), z.copy(), z.copy(), z.copy()
        self.theta = np.zeros((n, 3))
        self.pset = z.copy()
        self.vset = np.ones(n)
        # outputs of the latest pass
        self.e_mag = np.ones(n)
        self.dw = z.copy()
        self.i_norton = np.zeros((n, 3), dtype=complex)
        self.limited = np.zeros(n, dtype=bool)
        self.p_out, self.q_out, self.v_out = z.copy(), z.copy(), z.copy()
        self._pred: tuple[np.ndarray, ...] | None = None
        self.initialized = False

    # ---- network interface -------------------------------------------------------------------------
    def admittance(self, k: int) -> np.ndarray:
        """Norton admittance of device k (3×3, S): the filter admittance on the diagonal, phases uncoupled."""
        return np.eye(3) * self.yf[k]

    def terminal_current(self, v: np.ndarray) -> np.ndarray:
        """Terminal currents (n, 3) in A for terminal voltages v (n, 3)."""
        return self.i_norton - self.yf[:, None] * v

    def initialize(self, v: np.ndarray, i_term: np.ndarray) -> None:
        """Set states consistent with a power-flow solution (GridLAB-D first deltamode entry).

        The EMF per phase is V + Z_f·I; E is its mean magnitude and θ its phase angles, so the Norton source
        reproduces the power flow.  Pset = P0, Vset = v0 + mq·q0 and all PI integrators start at zero.
        """
        v = np.asarray(v, dtype=complex).reshape(self.n, 3)
        i_term = np.asarray(i_term, dtype=complex).reshape(self.n, 3)
        e = v / self.v_base[:, None] + self.zf_pu[:, None] * i_term / self.i_base[:, None]
        s = (v * i_term.conj()).sum(axis=1)
        self.p = s.real / self.s_base
        self.q = s.imag / self.s_base
        self.v = np.abs(v).mean(axis=1) / self.v_base
        self.pset = self.p.copy()
        self.vset = self.v + self.mq * self.q
        self.e_mag = np.abs(e).mean(axis=1)
        self.x_v = self.e_mag.copy()
        self.theta = np.angle(e)
        self.x_pmax[:] = self.x_pmin[:] = self.x_qmax[:] = self.x_qmin[:] = 0.0
        self.dw = np.zeros(self.n)
        self.p_out, self.q_out, self.v_out = self.p.copy(), self.q.copy(), self.v.copy()
        self.i_norton = (self.e_mag / self.zf_pu * self.i_base)[:, None] * np.exp(1j * self.theta)
        self._limit_current(v)
        self._pred = None
        self.initialized = True

    # ---- integration ---------------------------------------------------------------------------------
    def _measure(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        i_term = self.i_norton - self.yf[:, None] * v
        s = np.einsum("ij,ij->i", v, i_term.conj())
        self.p_out = s.real / self.s_base
        self.q_out = s.imag / self.s_base
        self.v_out = np.abs(v).sum(axis=1) / (3.0 * self.v_base)
        return self.p_out, self.q_out, self.v_out

    def predict(self, v: np.ndarray, dt: float) -> None:
        """Forward-Euler predictor from the terminal voltages v (n, 3, V) of the latest network solve."""
        P, Q, V = self._measure(v)
        dp, dq, dvv = (P - self.p) / self.tp, (Q - self.q) / self.tq, (V - self.v) / self.tv
        ph, qh, vh = self.p + dt * dp, self.q + dt * dq, self.v + dt * dvv
        # PI integrators: derivative from the inputs computed with this pass's filter outputs (Cblock order)
        u_qmax, u_qmin = self.qmax - qh, self.qmin - qh
        d_qmax, d_qmin = self.kiqmax * u_qmax, self.kiqmax * u_qmin
        xqmax_h = np.clip(self.x_qmax + dt * d_qmax, -self.v_lim, 0.0)
        xqmin_h = np.clip(self.x_qmin + dt * d_qmin, 0.0, self.v_lim)
        dvq = (np.clip(xqmax_h + self.kpqmax * u_qmax, -self.v_lim, 0.0)
               + np.clip(xqmin_h + self.kpqmax * u_qmin, 0.0, self.v_lim))
        u_v = self.vset - self.mq * qh + dvq - vh
        d_v = self.kiv * u_v
        xv_h = np.clip(self.x_v + dt * d_v, self.e_min, self.e_max)
        u_pmax, u_pmin = self.pmax - ph, self.pmin - ph
        d_pmax, d_pmin = self.kipmax * u_pmax, self.kipmax * u_pmin
        xpmax_h = np.clip(self.x_pmax + dt * d_pmax, -self.w_lim, 0.0)
        xpmin_h = np.clip(self.x_pmin + dt * d_pmin, 0.0, self.w_lim)
        e_mag = np.clip(xv_h + self.kpv * u_v, self.e_min, self.e_max)
        dw = (self.mp * (self.pset - ph) + np.clip(xpmax_h + self.kppmax * u_pmax, -self.w_lim, 0.0)
              + np.clip(xpmin_h + self.kppmax * u_pmin, 0.0, self.w_lim))
        theta_h = self.theta + dt * dw[:, None]
        self._pred = (dp, dq, dvv, ph, qh, vh, d_qmax, d_qmin, d_v, d_pmax, d_pmin, dw)
        self.e_mag, self.dw = e_mag, dw
        self._set_source(e_mag, theta_h, v)

    def correct(self, v: np.ndarray, dt: float) -> None:
        """Trapezoidal corrector from the terminal voltages v (n, 3, V) of the predictor's network solve."""
        if self._pred is None:
            raise RuntimeError("GfmBank.correct() called without a preceding predict()")
        (dp0, dq0, dv0, ph, qh, vh, d_qmax0, d_qmin0, d_v0, d_pmax0, d_pmin0, dw0) = self._pred
        self._pred = None
        P, Q, V = self._measure(v)
        h = 0.5 * dt
        self.p = self.p + h * (dp0 + (P - ph) / self.tp)
        self.q = self.q + h * (dq0 + (Q - qh) / self.tq)
        self.v = self.v + h * (dv0 + (V - vh) / self.tv)
        u_qmax, u_qmin = self.qmax - self.q, self.qmin - self.q
        self.x_qmax = np.clip(self.x_qmax + h * (d_qmax0 + self.kiqmax * u_qmax), -self.v_lim, 0.0)
        self.x_qmin = np.clip(self.x_qmin + h * (d_qmin0 + self.kiqmax * u_qmin), 0.0, self.v_lim)
        dvq = (np.clip(self.x_qmax + self.kpqmax * u_qmax, -self.v_lim, 0.0)
               + np.clip(self.x_qmin + self.kpqmax * u_qmin, 0.0, self.v_lim))
        u_v = self.vset - self.mq * self.q + dvq - self.v
        self.x_v = np.clip(self.x_v + h * (d_v0 + self.kiv * u_v), self.e_min, self.e_max)
        u_pmax, u_pmin = self.pmax - self.p, self.pmin - self.p
        self.x_pmax = np.clip(self.x_pmax + h * (d_pmax0 + self.kipmax * u_pmax), -self.w_lim, 0.0)
        self.x_pmin = np.clip(self.x_pmin + h * (d_pmin0 + self.kipmax * u_pmin), 0.0, self.w_lim)
        e_mag = np.clip(self.x_v + self.kpv * u_v, self.e_min, self.e_max)
        dw = (self.mp * (self.pset - self.p) + np.clip(self.x_pmax + self.kppmax * u_pmax, -self.w_lim, 0.0)
              + np.clip(self.x_pmin + self.kppmax * u_pmin, 0.0, self.w_lim))
        self.theta = self.theta + h * (dw0 + dw)[:, None]
        self.e_mag, self.dw = e_mag, dw
        self._set_source(e_mag, self.theta, v)

    def _set_source(self, e_mag: np.ndarray, theta: np.ndarray, v: np.ndarray) -> None:
        self.i_norton = (e_mag / self.zf_pu * self.i_base)[:, None] * np.exp(1j * theta)
        self._limit_current(v)

    def _limit_current(self, v: np.ndarray) -> None:
        """Imax: scale a phase current above the limit back to Imax at the same angle (as GridLAB-D)."""
        i_term = self.i_norton - self.yf[:, None] * v
        mag = np.abs(i_term) / self.i_base[:, None]
        over = mag > self.imax[:, None]
        self.limited = over.any(axis=1)
        if self.limited.any():
            scale = np.where(over, self.imax[:, None] / np.maximum(mag, 1e-300), 1.0)
            self.i_norton = i_term * scale + self.yf[:, None] * v

    # ---- outputs -----------------------------------------------------------------------------------
    @property
    def f_hz(self) -> np.ndarray:
        """Droop frequency of each GFM (Hz)."""
        return (self.dw + W_REF) / (2.0 * np.pi)

    def set_pset(self, k: int, pset_pu: float) -> None:
        """Change the droop set-point of device k (pu of its rating); takes effect in the next pass."""
        if not np.isfinite(pset_pu) or abs(pset_pu) > 10.0:
            raise ValueError(f"Pset of {self.names[k]} must be finite and within ±10 pu, got {pset_pu}")
        self.pset[k] = pset_pu

    def measurement(self, k: int) -> GfmMeasurement:
        """Local measurements of device k after the latest pass."""
        p, q = float(self.p_out[k]), float(self.q_out[k])
        return GfmMeasurement(
            f_hz=float(self.f_hz[k]), p_pu=p, q_pu=q, s_pu=float(np.hypot(p, q)), v_pu=float(self.v_out[k]),
            pset_pu=float(self.pset[k]), current_limited=bool(self.limited[k]),
        )

class Gfm:
    """One GFM with the per-device contract of docs/grid-api.md (a bank of one)."""

    def __init__(self, params: GfmParams, nodes: Sequence[int], v_base: float, name: str = "gfm") -> None:
        self.bank = GfmBank([params], [nodes], [v_base], [name])
        self.name = name
        self.nodes = self.bank.nodes[0]

    def norton_admittance(self) -> np.ndarray:
        """3×3 Norton admittance (S)."""
        return self.bank.admittance(0)

    def norton_current(self) -> np.ndarray:
        """(3,) Norton source current (A) for the present state."""
        return self.bank.i_norton[0].copy()

    def initialize(self, v: np.ndarray, s: complex) -> None:
        """Initialise from a power flow: terminal voltages v (3, V) and the total output power s (VA).

        The terminal current is taken balanced in power (s/3 per phase), which is exact for a balanced bus.
        """
        v = np.asarray(v, dtype=complex)
        i_term = np.conj(s / 3.0 / v)
        self.bank.initialize(v[None, :], i_term[None, :])

    def predict(self, v_terminal: np.ndarray, dt: float) -> None:
        """Euler predictor from the terminal voltages (3, V)."""
        self.bank.predict(np.asarray(v_terminal, dtype=complex)[None, :], dt)

    def correct(self, v_terminal: np.ndarray, dt: float) -> None:
        """Trapezoidal corrector from the terminal voltages (3, V) of the predictor solve."""
        self.bank.correct(np.asarray(v_terminal, dtype=complex)[None, :], dt)

    def set_pset(self, pset_pu: float) -> None:
        """New droop set-point (pu)."""
        self.bank.set_pset(0, pset_pu)

    def measurement(self) -> GfmMeasurement:
        """The DAC's local measurements."""
        return self.bank.measurement(0)
