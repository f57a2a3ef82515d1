"""IEEE 1547-2018 shall-trip settings and the trip timers of a DER (physics.md §5).

Frequency trip settings are the same for Categories I–III (Table 18: OF2 62.0 Hz/0.16 s, OF1 61.2 Hz/300 s,
UF1 58.5 Hz/300 s, UF2 56.5 Hz/0.16 s); voltage settings depend on the category (Tables 11–13).

Timer semantics: each band (UF2, UF1, OF1, OF2, UV2, UV1, OV1, OV2) has its own timer that accumulates the
step length while the signal is beyond that band's threshold and resets to zero as soon as it is back inside,
so a trip needs a *continuous* excursion of at least the clearing time (checked to within one step).  A deeper
excursion also runs the milder band's timer (below 56.5 Hz the UF1 timer runs too), as the standard's
"shall trip" regions nest.  Voltage is checked per phase against the nominal L-N voltage.  After a trip the
DER stays off until every signal has been inside the continuous range for ``reconnect_s``.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

__all__ = ["BANDS", "Category", "RideThrough", "RideThroughSettings", "TripEvent"]


class Category(enum.Enum):
    """IEEE 1547-2018 abnormal-performance category."""

    I = "I"
    II = "II"
    III = "III"


# (UV2 pu, s), (UV1 pu, s), (OV1 pu, s), (OV2 pu, s) defaults per category (1547-2018 Tables 11-13)
_VOLTAGE_DEFAULTS: dict[Category, tuple[tuple[float, float], ...]] = {
    Category.I: ((0.45, 0.16), (0.70, 2.0), (1.10, 2.0), (1.20, 0.16)),
    Category.II: ((0.45, 0.16), (0.70, 10.0), (1.10, 2.0), (1.20, 0.16)),
    Category.III: ((0.50, 2.0), (0.88, 21.0), (1.10, 13.0), (1.20, 0.16)),
}

BANDS = ("UF2", "UF1", "OF1", "OF2", "UV2", "UV1", "OV1", "OV2")


class RideThroughSettings(BaseModel):
    """Shall-trip thresholds and clearing times; defaults are 1547-2018 Category II."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    uf2_hz: float = Field(56.5, ge=50.0, le=57.0, description="UF2 threshold (Hz), range 50–57")
    uf2_s: float = Field(0.16, ge=0.16, le=1000.0, description="UF2 clearing time (s), range 0.16–1000")
    uf1_hz: float = Field(58.5, ge=50.0, le=59.0, description="UF1 threshold (Hz), range 50–59")
    uf1_s: float = Field(300.0, ge=180.0, le=1000.0, description="UF1 clearing time (s), range 180–1000")
    of1_hz: float = Field(61.2, ge=61.0, le=66.0, description="OF1 threshold (Hz), range 61–66")
    of1_s: float = Field(300.0, ge=180.0, le=1000.0, description="OF1 clearing time (s), range 180–1000")
    of2_hz: float = Field(62.0, ge=61.8, le=66.0, description="OF2 threshold (Hz), range 61.8–66")
    of2_s: float = Field(0.16, ge=0.16, le=1000.0, description="OF2 clearing time (s), range 0.16–1000")
    uv2_pu: float = Field(0.45, ge=0.0, le=0.50, description="UV2 threshold (pu of nominal L-N)")
    uv2_s: float = Field(0.16, ge=0.16, le=21.0, description="UV2 clearing time (s)")
    uv1_pu: float = Field(0.70, ge=0.0, le=0.88, description="UV1 threshold (pu)")
    uv1_s: float = Field(10.0, ge=2.0, le=50.0, description="UV1 clearing time (s)")
    ov1_pu: float = Field(1.10, ge=1.10, le=1.20, description="OV1 threshold (pu)")
    ov1_s: float = Field(2.0, ge=1.0, le=13.0, description="OV1 clearing time (s)")
    ov2_pu: float = Field(1.20, gt=1.0, description="OV2 threshold (pu); 1547-2018 default 1.20")
    ov2_s: float = Field(0.16, gt=0, description="OV2 clearing time (s); 1547-2018 default 0.16")
    reconnect_s: float | None = Field(300.0, gt=0, description="clean time before reconnecting; None: never")

    @model_validator(mode="after")
    def _nested(self) -> RideThroughSettings:
        problems = []
        if not self.uf2_hz < self.uf1_hz:
            problems.append(f"uf2_hz ({self.uf2_hz}) must be below uf1_hz ({self.uf1_hz})")
        if not self.of1_hz < self.of2_hz:
            problems.append(f"of1_hz ({self.of1_hz}) must be below of2_hz ({self.of2_hz})")
        if not self.ov1_pu < self.ov2_pu:
            problems.append(f"ov1_pu ({self.ov1_pu}) must be below ov2_pu ({self.ov2_pu})")
        if not self.uv2_pu < self.uv1_pu:
            problems.append(f"uv2_pu ({self.uv2_pu}) must be below uv1_pu ({self.uv1_pu})")
        if problems:
            raise ValueError("; ".join(problems))
        return self

    @classmethod
    def for_category(cls, category: Category, **overrides: float | None) -> RideThroughSettings:
        """Default settings of a category (frequency is category-independent), with overrides."""
        (uv2, uv2_s), (uv1, uv1_s), (ov1, ov1_s), (ov2, ov2_s) = _VOLTAGE_DEFAULTS[category]
        values: dict[str, float | None] = {
            "uv2_pu": uv2, "uv2_s": uv2_s, "uv1_pu": uv1, "uv1_s": uv1_s,
            "ov1_pu": ov1, "ov1_s": ov1_s, "ov2_pu": ov2, "ov2_s": ov2_s,
        }
        values.update(overrides)
        return cls(**values)

    def thresholds(self) -> tuple[np.ndarray, np.ndarray]:
        """(thresholds, clearing times) in the order of :data:`BANDS`."""
        thr = [self.uf2_hz, self.uf1_hz, self.of1_hz, self.of2_hz,
               self.uv2_pu, self.uv1_pu, self.ov1_pu, self.ov2_pu]
        clr = [self.uf2_s, self.uf1_s, self.of1_s, self.of2_s, self.uv2_s, self.uv1_s, self.ov1_s, self.ov2_s]
        return np.array(thr), np.array(clr)


@dataclass(frozen=True)
class TripEvent:
    """A DER trip (or reconnection): which device, when (s), and why."""

    device: str
    t_s: float
    reason: str


_UNDER = np.array([True, True, False, False, True, True, False, False])
_IS_F = np.array([True, True, True, True, False, False, False, False])


def _trip(name: str, t_s: float, band: int, sig: float, threshold: float, timer_s: float,
          clearing_s: float) -> TripEvent:
    """The trip of device `name` in band `band` (index into `BANDS`), its cause spelled out."""
    unit = "Hz" if _IS_F[band] else "pu"
    side = "<" if _UNDER[band] else ">"
    return TripEvent(name, float(t_s), f"{BANDS[band]}: {sig:.4g} {unit} {side} {threshold:.4g} {unit} for "
                                       f"{timer_s:.3f} s (clearing time {clearing_s:g} s)")


class RideThrough:
    """Trip timers of a set of DERs, vectorised over devices and bands."""

    def __init__(self, settings: Sequence[RideThroughSettings | None], names: Sequence[str]) -> None:
        if len(settings) != len(names):
            raise ValueError("one ride-through setting (or None) per device is required")
        n = len(names)
        self.names = tuple(names)
        self.enabled = np.array([s is not None for s in settings], dtype=bool)
        thr = np.full((n, len(BANDS)), np.nan)
        clr = np.full((n, len(BANDS)), np.inf)
        recon = np.full(n, np.inf)
        for k, s in enumerate(settings):
            if s is not None:
                thr[k], clr[k] = s.thresholds()
                recon[k] = s.reconnect_s if s.reconnect_s is not None else np.inf
        self.threshold, self.clearing, self.reconnect_s = thr, clr, recon
        self._tl = [[0.0] * len(BANDS) for _ in range(n)]  # the timers (s), per device and band (`timers`)
        self._clean = [0.0] * n  # clean time (s) of a tripped device (`clean_s`)
        self.online = np.ones(n, dtype=bool)
        self._on = [True] * n  # (``online`` as Python bools, kept equal to it)
        # per device for `update_rows`: enabled, thresholds, clearing times − 1e-9 s and the reconnection time
        # − 1e-9 s as Python floats
        self._rows_k = [(bool(en_k), thr_k, [c - 1e-9 for c in clr_k], float(rc) - 1e-9)
                        for en_k, thr_k, clr_k, rc in zip(self.enabled.tolist(), thr.tolist(), clr.tolist(),
                                                          recon.tolist(), strict=True)]
        # mildest thresholds (UF1, OF1, UV1, OV1) bound the continuous range; disabled devices: unbounded
        en = self.enabled
        self._in_lo = np.vstack([np.where(en, thr[:, 1], -np.inf), np.where(en, thr[:, 5], -np.inf)])
        self._in_hi = np.vstack([np.where(en, thr[:, 2], np.inf), np.where(en, thr[:, 6], np.inf)])
        self._quiet = True

    @property
    def timers(self) -> np.ndarray:
        """Time (s) each device's signal has been beyond each band's threshold (n, bands; a copy)."""
        return np.array(self._tl, dtype=float).reshape(len(self.names), len(BANDS))

    @timers.setter
    def timers(self, value: np.ndarray) -> None:
        self._tl = np.asarray(value, dtype=float).reshape(len(self.names), len(BANDS)).tolist()

    @property
    def clean_s(self) -> np.ndarray:
        """Time (s) each tripped device's signals have been inside every threshold (0 while online; a copy)."""
        return np.array(self._clean, dtype=float)

    @clean_s.setter
    def clean_s(self, value: np.ndarray) -> None:
        self._clean = np.asarray(value, dtype=float).reshape(len(self.names)).tolist()

    def update_rows(self, t_s: float, dt: float, f_hz: list[float], v_min_pu: list[float],
                    v_max_pu: list[float]) -> list[TripEvent]:
        """`update` with the signals as Python floats: the same timers and events from the same float operations
        per device and band, on Python numbers (a few devices: numpy's per-call overhead would cost more than the
        arithmetic)."""
        trips: list[TripEvent] = []
        back: list[TripEvent] = []
        running = False
        on = self._on
        clean_s = self._clean
        for k, ((en, thr, due, _), tk, f, v_lo, v_hi) in enumerate(
                zip(self._rows_k, self._tl, f_hz, v_min_pu, v_max_pu, strict=True)):
            if not en:
                continue  # (a disabled device's timers stay 0, it never trips)
            # the bands in the order of BANDS: UF2, UF1 (under), OF1, OF2 (over), UV2, UV1 (under), OV1, OV2 (over)
            t0 = tk[0] + dt if f < thr[0] else 0.0
            t1 = tk[1] + dt if f < thr[1] else 0.0
            t2 = tk[2] + dt if f > thr[2] else 0.0
            t3 = tk[3] + dt if f > thr[3] else 0.0
            t4 = tk[4] + dt if v_lo < thr[4] else 0.0
            t5 = tk[5] + dt if v_lo < thr[5] else 0.0
            t6 = tk[6] + dt if v_hi > thr[6] else 0.0
            t7 = tk[7] + dt if v_hi > thr[7] else 0.0
            new = [t0, t1, t2, t3, t4, t5, t6, t7]
            self._tl[k] = new
            beyond = bool(t0 or t1 or t2 or t3 or t4 or t5 or t6 or t7)  # (a running timer is positive)
            running = running or beyond
            if beyond and on[k]:
                for b in range(len(BANDS)):
                    if new[b] >= due[b]:
                        sig = f if _IS_F[b] else v_lo if _UNDER[b] else v_hi
                        trips.append(_trip(self.names[k], t_s, b, sig, thr[b], new[b], self.clearing[k, b]))
                        on[k] = False
                        clean_s[k] = 0.0
                        self.online[k] = False
                        break
        if not all(on):  # reconnection after a clean period (every signal inside every threshold)
            for k, (en, _, _, recon) in enumerate(self._rows_k):
                if on[k] or not en:
                    clean_s[k] = 0.0
                    continue
                c = clean_s[k] + dt if not any(self._tl[k]) else 0.0
                if c >= recon:
                    back.append(TripEvent(self.names[k], float(t_s),
                                          f"reconnect after {c:.1f} s inside the continuous range"))
                    on[k] = True
                    self.online[k] = True
                    c = 0.0
                clean_s[k] = c
        self._quiet = not running and all(on)
        return trips + back

    def update(self, t_s: float, dt: float, f_hz: np.ndarray, v_min_pu: np.ndarray,
               v_max_pu: np.ndarray) -> list[TripEvent]:
        """Advance the timers by one step of ``dt`` with the signals at ``t_s``; returns trips/reconnections.

        ``f_hz``: each device's frequency measurement; ``v_min_pu``/``v_max_pu``: its lowest and highest phase
        voltage (pu of nominal L-N).
        """
        n = len(self.names)
        if not n:
            return []
        # fast path: everything inside the continuous range, no timer running, everybody online
        if self._quiet and ((f_hz > self._in_lo[0]) & (f_hz < self._in_hi[0]) & (v_min_pu > self._in_lo[1])
                            & (v_max_pu < self._in_hi[1])).all():
            return []
        sig = np.where(_IS_F, f_hz[:, None], np.where(_UNDER, v_min_pu[:, None], v_max_pu[:, None]))
        beyond = np.where(_UNDER, sig < self.threshold, sig > self.threshold) & self.enabled[:, None]
        self.timers = np.where(beyond, self.timers + dt, 0.0)
        events: list[TripEvent] = []
        # a 1e-9 s margin absorbs the rounding of summed float steps (160 × 1 ms ≠ 0.16 exactly)
        due = (self.timers >= self.clearing - 1e-9) & self.online[:, None]
        if due.any():
            for k in np.flatnonzero(due.any(axis=1)):
                b = int(np.flatnonzero(due[k])[0])
                events.append(_trip(self.names[k], t_s, b, sig[k, b], self.threshold[k, b], self.timers[k, b],
                                    self.clearing[k, b]))
                self.online[k] = False
                self.clean_s[k] = 0.0
        # reconnection after a clean period (every signal inside every threshold)
        off = ~self.online & self.enabled
        if off.any():
            clean = ~beyond.any(axis=1)
            self.clean_s = np.where(off & clean, self.clean_s + dt, 0.0)
            back = off & (self.clean_s >= self.reconnect_s - 1e-9)
            for k in np.flatnonzero(back):
                msg = f"reconnect after {self.clean_s[k]:.1f} s inside the continuous range"
                events.append(TripEvent(self.names[k], float(t_s), msg))
                self.online[k] = True
                self.clean_s[k] = 0.0
        self._on = self.online.tolist()
        self._quiet = bool(self.online.all() and not self.timers.any())
        return events
