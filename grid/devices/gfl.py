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

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from grid.devices._common import A_OP, PHASE_SHIFT, W_REF, as_nodes, check_v_base, positive_sequence
from grid.devices.ride_through import RideThrough, RideThroughSettings, TripEvent

__all__ = ["Gfl", "GflBank", "GflMeasurement", "GflParams"]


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
        default_factory=RideThroughSettings,  # type: ignore[arg-type]  # (mypy without the pydantic plugin)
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
        z = np.zeros(n)
        self.theta, self.x_pll, self.dw = z.copy(), z.copy(), z.copy()
        self.i_dq = np.zeros(n, dtype=complex)  # i_d + j·i_q (pu)
        self.pset, self.q_ref = z.copy(), z.copy()  # pset = P reference (available power), pu
        self._pq = np.zeros(n, dtype=complex)  # P_ref − j·Q_ref: i_ref = _pq / u_d
        self.p_out, self.q_out, self.v_out = z.copy(), z.copy(), z.copy()
        self.i_norton = np.zeros((n, 3), dtype=complex)
        self._inv_s = 1.0 / self.s_base
        self._inv_3vb = 1.0 / (3.0 * self.v_base)
        self._pred: tuple[np.ndarray, ...] | None = None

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
            self.pset[k] = p_ref_pu
        if q_ref_pu is not None:
            self.q_ref[k] = q_ref_pu
        self._pq = self.pset - 1j * self.q_ref

    def initialize(self, v: np.ndarray) -> None:
        """Lock the PLL on the power-flow voltage and start the currents at their references."""
        v = np.asarray(v, dtype=complex).reshape(self.n, 3)
        vp = positive_sequence(v) / self.v_base
        self.theta = np.angle(vp)
        self.x_pll[:] = 0.0
        self.dw[:] = 0.0
        self.i_dq = self._refs(np.abs(vp) + 0j, np.abs(vp) > self.v_block)
        self._inject(self.i_dq, self.theta)
        self._measure(v)

    def _refs(self, u: np.ndarray, live: np.ndarray) -> np.ndarray:
        """Current references i_d + j·i_q = (P − jQ)/u_d, each part limited to ±i_max; 0 without voltage."""
        i_ref = self._pq / np.maximum(u.real, self.v_block)
        lim = self.i_max
        if (np.abs(i_ref.real) > lim).any() or (np.abs(i_ref.imag) > lim).any():
            i_ref = (np.minimum(np.maximum(i_ref.real, -lim), lim)
                     + 1j * np.minimum(np.maximum(i_ref.imag, -lim), lim))
        return i_ref * live

    def _inject(self, i_dq: np.ndarray, theta: np.ndarray) -> None:
        ia = i_dq * np.exp(1j * theta) * (self.i_base * self.online)
        self.i_norton = ia[:, None] * PHASE_SHIFT[None, :]

    def _measure(self, v: np.ndarray) -> np.ndarray:
        """Terminal P, Q, mean |V| (stored) and the positive-sequence voltage (pu, returned)."""
        s = v * self.i_norton.conj()
        s = s[:, 0] + s[:, 1] + s[:, 2]
        self.p_out, self.q_out = s.real * self._inv_s, s.imag * self._inv_s
        av = np.abs(v)
        self.v_out = (av[:, 0] + av[:, 1] + av[:, 2]) * self._inv_3vb
        return (v[:, 0] + A_OP * v[:, 1] + (A_OP * A_OP) * v[:, 2]) * self._inv_3vb

    def predict(self, v: np.ndarray, dt: float) -> None:
        """Euler predictor from the terminal voltages (n, 3, V) of the latest solve."""
        vp = self._measure(v)
        u = vp * np.exp(-1j * self.theta)  # u_d + j·u_q in the PLL frame
        live = np.abs(vp) > self.v_block
        u_q = u.imag * live
        d_x = self.ki * u_q
        dw = self.kp * u_q + self.x_pll
        d_i = (self._refs(u, live) - self.i_dq) / self.tif
        th_h = self.theta + dt * dw
        i_h = self.i_dq + dt * d_i
        self._pred = (d_x, dw, d_i, self.x_pll + dt * d_x, th_h, i_h)
        self.dw = dw
        self._inject(i_h, th_h)

    def correct(self, v: np.ndarray, dt: float) -> None:
        """Trapezoidal corrector from the predictor solve's terminal voltages."""
        if self._pred is None:
            raise RuntimeError("GflBank.correct() called without a preceding predict()")
        d_x0, dw0, d_i0, x_h, th_h, i_h = self._pred
        self._pred = None
        vp = self._measure(v)
        u = vp * np.exp(-1j * th_h)
        live = np.abs(vp) > self.v_block
        u_q = u.imag * live
        h = 0.5 * dt
        self.x_pll = self.x_pll + h * (d_x0 + self.ki * u_q)
        self.theta = self.theta + h * (dw0 + self.kp * u_q + x_h)
        self.i_dq = self.i_dq + h * (d_i0 + (self._refs(u, live) - i_h) / self.tif)
        self.dw = self.kp * u_q + self.x_pll
        self._inject(self.i_dq, self.theta)

    @property
    def f_hz(self) -> np.ndarray:
        """PLL frequency (Hz)."""
        return (self.dw + W_REF) / (2.0 * np.pi)

    def check_ride_through(self, t_s: float, dt: float, v: np.ndarray) -> list[TripEvent]:
        """Advance the 1547 trip timers with the PLL frequency and the phase voltages v (n, 3, V).

        A trip zeroes the injection at once; the caller re-solves the network before the next step.
        """
        if not self.n:
            return []
        vm = np.abs(v) / self.v_base[:, None]
        was = self.online.copy()
        events = self.ride.update(t_s, dt, self.f_hz, vm.min(axis=1), vm.max(axis=1))
        if events:
            back = self.online & ~was
            self.i_dq = np.where(back, 0.0, self.i_dq)  # restart from zero current on reconnection
            self._inject(self.i_dq, self.theta)
        return events

    def measurement(self, k: int) -> GflMeasurement:
        """Local measurements of device k."""
        return GflMeasurement(f_hz=float(self.f_hz[k]), p_pu=float(self.p_out[k]), q_pu=float(self.q_out[k]),
                              v_pu=float(self.v_out[k]), p_ref_pu=float(self.pset[k]),
                              online=bool(self.online[k]))


class Gfl:
    """One GFL with the per-device contract of docs/grid-api.md (a bank of one)."""

    def __init__(self, params: GflParams, nodes: Sequence[int], v_base: float, name: str = "gfl",
                 *, p_ref_pu: float = 0.0, q_ref_pu: float = 0.0) -> None:
        self.bank = GflBank([params], [nodes], [v_base], [name])
        self.bank.set_refs(0, p_ref_pu, q_ref_pu)
        self.name = name
        self.nodes = self.bank.nodes[0]

    def norton_admittance(self) -> np.ndarray:
        """Zero: a current source."""
        return self.bank.admittance(0)

    def norton_current(self) -> np.ndarray:
        """(3,) injected current (A)."""
        return self.bank.i_norton[0].copy()

    def initialize(self, v: np.ndarray, s: complex | None = None) -> None:
        """Lock on the power-flow voltage (3, V); ``s`` is implied by the references and ignored."""
        self.bank.initialize(np.asarray(v, dtype=complex)[None, :])

    def predict(self, v_terminal: np.ndarray, dt: float) -> None:
        """Euler predictor."""
        self.bank.predict(np.asarray(v_terminal, dtype=complex)[None, :], dt)

    def correct(self, v_terminal: np.ndarray, dt: float) -> None:
        """Trapezoidal corrector."""
        self.bank.correct(np.asarray(v_terminal, dtype=complex)[None, :], dt)

    def check_ride_through(self, t_s: float, dt: float, v_terminal: np.ndarray) -> list[TripEvent]:
        """Advance the trip timers one step."""
        return self.bank.check_ride_through(t_s, dt, np.asarray(v_terminal, dtype=complex)[None, :])

    def measurement(self) -> GflMeasurement:
        """Local measurements."""
        return self.bank.measurement(0)
