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

from grid.devices._common import W_REF, as_nodes, check_v_base, positive_sequence

_BAL_ANGLES = np.array([0.0, -2.0 * np.pi / 3.0, 2.0 * np.pi / 3.0])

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
        # states (corrected values at the end of the last step)
        self.filt = np.zeros((3, n))  # filtered p, q, v (pu)
        self.x_pi = np.zeros((4, n))  # PI integrators
        self.x_v = zero.copy()  # voltage-loop integrator
        self.theta = np.zeros((n, 3))
        self.pset = zero.copy()
        self.vset = np.ones(n)
        # outputs of the latest pass
        self.e_mag = np.ones(n)
        self.dw = zero.copy()
        self.i_norton = np.zeros((n, 3), dtype=complex)
        self.limited = np.zeros(n, dtype=bool)
        self.meas = np.zeros((3, n))  # unfiltered P, Q (pu) and mean |V| (pu) at the terminal
        self._pred: tuple[np.ndarray, ...] | None = None
        self.initialized = False

    @property
    def p_out(self) -> np.ndarray:
        """Terminal active power of the latest pass (pu)."""
        return self.meas[0]

    @property
    def q_out(self) -> np.ndarray:
        """Terminal reactive power of the latest pass (pu)."""
        return self.meas[1]

    @property
    def v_out(self) -> np.ndarray:
        """Mean terminal phase-voltage magnitude of the latest pass (pu)."""
        return self.meas[2]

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
        self.filt = np.vstack([p0, q0, v0])
        self.meas = self.filt.copy()
        self.pset = p0.copy()
        self.vset = v0 + self.mq * q0
        self.e_mag = np.abs(e).mean(axis=1)
        self.x_v = self.e_mag.copy()
        # balanced internal EMF (GridLAB-D: angles 120° apart from the power flow): anchored at the angle of
        # the positive-sequence EMF, so on an unbalanced bus the source's positive sequence matches the flow
        self.theta = np.angle(positive_sequence(e))[:, None] + _BAL_ANGLES[None, :]
        self.x_pi = np.zeros((4, self.n))
        self.dw = np.zeros(self.n)
        self.i_norton = self._e_scale[:, None] * self.e_mag[:, None] * np.exp(1j * self.theta)
        self._limit_current(v)
        self._pred = None
        self.initialized = True

    # ---- integration ---------------------------------------------------------------------------------
    def _measure(self, v: np.ndarray) -> np.ndarray:
        """Unfiltered P, Q (pu) and mean |V| (pu) for terminal voltages v (n, 3) and the present source."""
        s = v * (self.i_norton - self.yf[:, None] * v).conj()
        s = s[:, 0] + s[:, 1] + s[:, 2]
        m = self.meas
        m[0] = s.real
        m[1] = s.imag
        m[:2] *= self._inv_s
        av = np.abs(v)  # (no matmul here: BLAS threading costs more than the sum on a busy machine)
        m[2] = (av[:, 0] + av[:, 1] + av[:, 2]) * self._inv_3vb
        return m

    def predict(self, v: np.ndarray, dt: float) -> None:
        """Forward-Euler predictor from the terminal voltages v (n, 3, V) of the latest network solve.

        As in GridLAB-D's Cblock, the integrators downstream of the filters are driven by the *predicted*
        filter outputs, and E and Δω are the block outputs at the predicted states.
        """
        d_f = (self._measure(v) - self.filt) / self._tau
        f_h = self.filt + dt * d_f
        u_pi = self._pi_thr - f_h[self._pi_src]
        d_pi = self._pi_ki * u_pi
        x_pi_h = np.minimum(np.maximum(self.x_pi + dt * d_pi, self._pi_lo), self._pi_hi)
        y = np.minimum(np.maximum(x_pi_h + self._pi_kp * u_pi, self._pi_lo), self._pi_hi)
        u_v = self.vset - self.mq * f_h[1] + (y[0] + y[1]) - f_h[2]
        d_v = self.kiv * u_v
        x_v_h = np.minimum(np.maximum(self.x_v + dt * d_v, self.e_min), self.e_max)
        e_mag = np.minimum(np.maximum(x_v_h + self.kpv * u_v, self.e_min), self.e_max)
        dw = self.mp * (self.pset - f_h[0]) + (y[2] + y[3])
        self._pred = (d_f, f_h, d_pi, d_v, dw)
        self.e_mag, self.dw = e_mag, dw
        self._set_source(e_mag, self.theta + dt * dw[:, None], v)

    def correct(self, v: np.ndarray, dt: float) -> None:
        """Trapezoidal corrector from the terminal voltages v (n, 3, V) of the predictor's network solve."""
        if self._pred is None:
            raise RuntimeError("GfmBank.correct() called without a preceding predict()")
        d_f0, f_h, d_pi0, d_v0, dw0 = self._pred
        self._pred = None
        h = 0.5 * dt
        self.filt = self.filt + h * (d_f0 + (self._measure(v) - f_h) / self._tau)
        f = self.filt
        u_pi = self._pi_thr - f[self._pi_src]
        self.x_pi = np.minimum(np.maximum(self.x_pi + h * (d_pi0 + self._pi_ki * u_pi), self._pi_lo),
                               self._pi_hi)
        y = np.minimum(np.maximum(self.x_pi + self._pi_kp * u_pi, self._pi_lo), self._pi_hi)
        u_v = self.vset - self.mq * f[1] + (y[0] + y[1]) - f[2]
        self.x_v = np.minimum(np.maximum(self.x_v + h * (d_v0 + self.kiv * u_v), self.e_min), self.e_max)
        e_mag = np.minimum(np.maximum(self.x_v + self.kpv * u_v, self.e_min), self.e_max)
        dw = self.mp * (self.pset - f[0]) + (y[2] + y[3])
        self.theta = self.theta + h * (dw0 + dw)[:, None]
        self.e_mag, self.dw = e_mag, dw
        self._set_source(e_mag, self.theta, v)

    def _set_source(self, e_mag: np.ndarray, theta: np.ndarray, v: np.ndarray) -> None:
        self.i_norton = (self._e_scale * e_mag)[:, None] * np.exp(1j * theta)
        self._limit_current(v)

    def _limit_current(self, v: np.ndarray) -> None:
        """Imax: scale a phase current above the limit back to Imax at the same angle (as GridLAB-D)."""
        i_term = self.i_norton - self.yf[:, None] * v
        mag = np.abs(i_term)
        if (mag > self._i_lim).any():
            over = mag > self._i_lim
            self.limited = over.any(axis=1)
            scale = np.where(over, self._i_lim / np.maximum(mag, 1e-300), 1.0)
            self.i_norton = i_term * scale + self.yf[:, None] * v
        elif self.limited.any():
            self.limited = np.zeros(self.n, dtype=bool)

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
