"""A synthetic recorded run (the grid federate's channels, with and without DAC) and a check of written PNGs,
for the figure and CLI tests."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from federates.engine.messages import (
    AttackRecord,
    BusMeasurement,
    CollapseEvent,
    DieselMeasurement,
    GflMeasurement,
    GfmMeasurement,
    Setpoint,
    TripEvent,
    TripEvents,
)
from federates.recording.mcaplog import McapLog

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
MIN_PNG_BYTES = 20_000  # a blank 4-panel figure at 150 dpi is ~10 kB; curves, legends and text add more
DT_NS = 10_000_000  # 10 ms steps
STEPS = 2000  # 20 s


def freq(t: float, dac: bool) -> float:
    """Islanding over-frequency at 1 s, load pick-up dip at 12 s (deeper without DAC)."""
    f = 60.0 + (0.3 if t >= 1 else 0.0) * math.exp(-max(t - 1, 0) / 2)
    if t >= 12:
        f -= (2.5 if dac else 4.0) * math.exp(-(t - 12) / 1.5) * min((t - 12) * 5, 1)
    return f


def write_log(
    path: Path,
    *,
    ratings_kva: dict[str, str] | None = None,
    dac: bool = True,
    attack: bool = True,
    trips: bool = True,
    events: bool = True,
    close: bool = True,
    scenario: dict[str, Any] | None = None,
) -> None:
    log = McapLog(path)
    if scenario is not None:  # as the recorder stores it
        log.add_metadata("scenario", {"resolved_json": json.dumps(scenario)})
    for g in ("gfm1", "gfm2"):
        log.register_model(f"grid/gfm/{g}", GfmMeasurement)
        log.register_model(f"secondary/pset/{g}", Setpoint)
        if dac:
            log.register_model(f"dac-{g}/pset", Setpoint)
        if attack:
            log.register_model(f"attacker/pset/{g}", Setpoint)
    for name in ("pv1", "pv2"):
        rating = (ratings_kva or {}).get(name)
        log.register_model(
            f"grid/gfl/{name}", GflMeasurement, metadata=None if rating is None else {"rating_kva": rating}
        )
    for name, model in (
        ("grid/diesel/dg1", DieselMeasurement),
        ("grid/bus/b57", BusMeasurement),
        ("grid/events/trip", TripEvents),
        ("grid/events/collapse", CollapseEvent),
        ("attacker/record", AttackRecord),
    ):
        log.register_model(name, model)
    tripped_at = None if dac else 13.0
    for k in range(STEPS):
        t_ns, t = k * DT_NS, k * DT_NS / 1e9
        f = freq(t, dac)
        for j, g in enumerate(("gfm1", "gfm2")):
            p_star = 0.5 + 0.1 * j + (0.2 if attack and t >= 5 else 0.0)
            p_dac = min(1.0, p_star + max(0.0, 59.9 - f) * 0.8)
            log.write(
                f"grid/gfm/{g}",
                t_ns,
                k,
                GfmMeasurement(
                    f_hz=f + 0.01 * j, p_pu=p_dac * 0.95, q_pu=0.1, s_pu=p_dac, v_pu=1.0, pset_pu=p_dac
                ),
            )
            if k % 100 == 0:  # secondary at 1 Hz
                log.write(f"secondary/pset/{g}", t_ns, k, Setpoint(p_pu=0.5 + 0.1 * j))
                if attack:
                    log.write(f"attacker/pset/{g}", t_ns, k, Setpoint(p_pu=p_star))
                    log.write(
                        "attacker/record",
                        t_ns,
                        k,
                        AttackRecord(
                            target=f"secondary/pset/{g}",
                            mode="bias",
                            original_pu=0.5 + 0.1 * j,
                            forged_pu=p_star if t < 15 else None,
                        ),
                    )
            if dac:
                log.write(f"dac-{g}/pset", t_ns, k, Setpoint(p_pu=p_dac))
        for name in ("pv1", "pv2"):
            off = tripped_at is not None and t >= tripped_at and (trips or name == "pv1")
            log.write(
                f"grid/gfl/{name}",
                t_ns,
                k,
                GflMeasurement(f_hz=f, p_pu=0.0 if off else 0.8, q_pu=0.0, v_pu=1.0, tripped=off),
            )
        log.write(
            "grid/diesel/dg1", t_ns, k, DieselMeasurement(f_hz=f - 0.02, p_pu=0.6, q_pu=0.2, pref_pu=0.6)
        )
        log.write("grid/bus/b57", t_ns, k, BusMeasurement(f_hz=f + 0.005, v_pu=0.99))
        if events and tripped_at is not None and k == round(tripped_at * 100):
            names = ("pv1", "pv2") if trips else ("pv1",)
            log.write("grid/events/trip", t_ns, k, TripEvents(trips=[
                TripEvent(device=name, kind="gfl", t_s=t, reason="UF2 f<56.5 Hz for 0.16 s") for name in names]))
        if events and not dac and k == 1900:
            log.write("grid/events/collapse", t_ns, k, CollapseEvent(
                t_s=t, cause="solver_diverged", reason="no convergence"))
    if close:
        log.close()


def check_png(path: Path) -> None:
    assert path.read_bytes()[:8] == PNG_MAGIC
    assert path.stat().st_size > MIN_PNG_BYTES
