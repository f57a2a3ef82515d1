"""Every problem of a grid description at once, before anything is built: physical ranges of the sources,
their device parameters, protection, load dynamics and events.

``grid_problems(desc)`` takes the grid description as plain data (the grid federate's params, dumped) and
returns one line per problem, ``path: what is wrong (got value); how to fix it``, with ``path`` relative to
the description (``gfm.gfm2.params.rfilter``). The device models (``GfmParams``, ``DieselParams``,
``GflParams``, ``SourceProtection``, ``LoadDynamics``) keep their own signs and consistency rules; every
error of each is reported, one line each, and the ranges below add the upper bounds those models leave open.

Bounds are physical, not tuning advice: wide enough for any distribution-feeder study, narrow enough that a
typo (a rating in VA given as kVA, a time constant in ms given as s, a pu value given in %) is caught.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from pydantic import BaseModel, ValidationError

__all__ = ["RANGES", "grid_problems"]

F0_HZ = 60.0
#: largest source rating, kVA: 100 MVA is beyond any source on a distribution feeder
MAX_RATING_KVA = 1e5
#: (low, high, unit, what) of each physical range, checked inclusive
RANGES: dict[str, tuple[float, float, str, str]] = {
    "rating_kva": (1e-3, MAX_RATING_KVA, "kVA", "a source rating"),
    "v_set_pu": (0.5, 1.5, "pu", "a voltage set-point"),
    "impedance_pu": (0.0, 10.0, "pu", "an impedance on the device's base"),
    "time_constant_s": (1e-6, 3600.0, "s", "a time constant"),
    "lead_s": (0.0, 3600.0, "s", "a lead time constant"),
    "rate_pu_s": (-1e6, 1e6, "pu/s", "a rate limit"),
    "limit_pu": (-100.0, 100.0, "pu", "a limit or threshold"),
    "droop_pu": (0.0, 1.0, "pu", "a droop"),
    "w_rad_s": (0.0, 1e4, "rad/s", "a loop saturation"),
    "inertia_s": (0.01, 30.0, "s", "an inertia constant H"),
    "ref_pu": (-1.5, 1.5, "pu", "a power reference (pu of rating)"),
    "pset_pu": (-10.0, 10.0, "pu", "a set-point"),
    "f_hz": (45.0, 75.0, "Hz", "a frequency"),
    "load_scale": (0.0, 100.0, "", "a load scale"),
    "delay_s": (0.0, 3600.0, "s", "a protection delay"),
    "v_pickup_pu": (0.0, 2.0, "pu", "a voltage pickup"),
    "gain": (0.0, 1e6, "", "a gain"),
}

# device parameters by the range they must lie in (fields not named here keep only the model's own rules)
_GFM = {
    "impedance_pu": ("rfilter", "xfilter"),
    "time_constant_s": ("tp", "tq", "tv"),
    "gain": ("mp", "mq", "kpv", "kiv", "kppmax", "kipmax", "kpqmax", "kiqmax"),
    "limit_pu": ("e_max", "e_min", "pmax", "pmin", "qmax", "qmin", "v_lim", "imax"),
    "w_rad_s": ("w_lim",),
}
_DIESEL = {
    "impedance_pu": ("ra", "xd", "xq", "xdp", "xqp", "xdpp", "xqpp", "xl"),
    "time_constant_s": ("tdop", "tqop", "tdopp", "tqopp", "tpelec", "tact", "tb", "ta", "tb_exc"),
    "inertia_s": ("h",),
    "gain": ("kpgov", "kigov", "kturb", "ka", "d"),
    "lead_s": ("tc", "tc_exc"),
    "rate_pu_s": ("ropen", "rclose"),
    "limit_pu": ("overload_limit", "maxerr", "minerr", "vmax", "vmin", "wfnl", "emax", "emin"),
    "droop_pu": ("r",),
}
_GFL = {"time_constant_s": ("tif",), "gain": ("kp_pll", "ki_pll"), "limit_pu": ("i_max",)}


def _range(path: str, value: Any, kind: str) -> str | None:
    lo, hi, unit, what = RANGES[kind]
    if isinstance(value, str):  # (YAML reads 1e9 as a string; the device models convert it)
        try:
            value = float(value)
        except ValueError:
            return None
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None  # (types are the device models' business)
    u = f" {unit}" if unit else ""
    if not math.isfinite(value) or not lo <= value <= hi:
        return f"{path}: {what} lies in [{lo:g}, {hi:g}]{u}, got {value!r}; correct the value or its unit"
    return None


def _model_problems(path: str, model: type[BaseModel], data: Mapping[str, Any]) -> list[str]:
    """Every validation error of ``model`` on ``data``, one line each."""
    try:
        model.model_validate(dict(data))
    except ValidationError as exc:
        out = []
        for err in exc.errors():
            loc = ".".join(str(p) for p in err["loc"])
            where = f"{path}.{loc}" if loc else path
            got = f" (got {err['input']!r})" if loc and not isinstance(err.get("input"), dict) else ""
            msg = err["msg"].removeprefix("Value error, ")
            out.append(f"{where}: {msg}{got}")
        return out
    return []


def _device(path: str, spec: Mapping[str, Any], model: type[BaseModel], ranges: dict[str, tuple[str, ...]],
            *, voltage_source: bool) -> list[str]:
    problems = []
    rating = spec.get("rating_kva")
    bad = _range(f"{path}.rating_kva", rating, "rating_kva")
    if bad:
        problems.append(bad)
    if voltage_source:
        bad = _range(f"{path}.v_set_pu", spec.get("v_set_pu", 1.0), "v_set_pu")
        if bad:
            problems.append(bad)
        for key, unit in (("p0_kw", "kW"), ("q0_kvar", "kvar")):
            value = spec.get(key)
            if not (isinstance(value, int | float) and isinstance(rating, int | float) and math.isfinite(rating)):
                continue
            if not abs(value) <= 2.0 * rating:
                problems.append(f"{path}.{key}: the initial output lies within ±2× the rating "
                                f"(±{2.0 * rating:g} {unit}), got {value!r}; lower it or raise rating_kva")
    else:
        for key in ("p_ref_pu", "q_ref_pu"):
            bad = _range(f"{path}.{key}", spec.get(key, 0.0), "ref_pu")
            if bad:
                problems.append(bad)
    params = dict(spec.get("params") or {})
    for kind, names in ranges.items():
        for name in names:
            if name in params:
                bad = _range(f"{path}.params.{name}", params[name], kind)
                if bad:
                    problems.append(bad)
    for name in ("z0", "z2"):
        z = params.get(name)
        if isinstance(z, complex | int | float) and not isinstance(z, bool):
            zc = complex(z)
            if not (math.isfinite(zc.real) and math.isfinite(zc.imag)) or zc.real < 0 or abs(zc) > 10.0:
                problems.append(f"{path}.params.{name}: an impedance has R >= 0 and |Z| <= 10 pu, got {z!r}; "
                                "correct the value")
    rated = rating * 1e3 if isinstance(rating, int | float) and math.isfinite(rating) and rating > 0 else 1.0
    seen = {line.partition(":")[0] for line in problems}  # (a value out of its range: once, with the range)
    problems += [line for line in _model_problems(f"{path}.params", model, {**params, "rated_power_va": rated})
                 if line.partition(":")[0] not in seen]
    problems += _protection(f"{path}.protection", spec.get("protection"))
    return problems


def _protection(path: str, prot: Any) -> list[str]:
    from grid.devices.protection import SourceProtection

    if not prot:
        return []
    problems = []
    if isinstance(prot, Mapping):
        for kind, stages in prot.items():
            if not isinstance(stages, list | tuple):
                continue
            for j, stage in enumerate(stages):
                if not isinstance(stage, list | tuple) or len(stage) != 2:
                    continue
                pickup, delay = stage
                where = f"{path}.{kind}[{j}]"
                bad = _range(f"{where} delay", delay, "delay_s")
                if bad:
                    problems.append(bad)
                pick_kind = "f_hz" if kind in ("uf", "of") else "v_pickup_pu" if kind in ("uv", "ov") else None
                bad = _range(f"{where} pickup", pickup, pick_kind) if pick_kind else None
                if bad:
                    problems.append(bad)
    if problems or not isinstance(prot, Mapping):
        return problems
    return _model_problems(path, SourceProtection, prot)


def grid_problems(desc: Mapping[str, Any]) -> list[str]:
    """Every problem of the grid description ``desc`` (see the module docstring); [] when it is physical."""
    from grid.devices.diesel import DieselParams
    from grid.devices.gfl import GflParams
    from grid.devices.gfm import GfmParams
    from grid.loads import LoadDynamics

    problems: list[str] = []
    for name, spec in (desc.get("gfm") or {}).items():
        problems += _device(f"gfm.{name}", spec, GfmParams, _GFM, voltage_source=True)
    for name, spec in (desc.get("diesel") or {}).items():
        problems += _device(f"diesel.{name}", spec, DieselParams, _DIESEL, voltage_source=True)
    for name, spec in (desc.get("gfl") or {}).items():
        problems += _device(f"gfl.{name}", spec, GflParams, _GFL, voltage_source=False)
    bad = _range("load_scale", desc.get("load_scale", 1.0), "load_scale")
    if bad:
        problems.append(bad)
    limits = desc.get("f_limits_hz")
    if isinstance(limits, list | tuple) and len(limits) == 2:
        lo, hi = limits
        if not (isinstance(lo, int | float) and isinstance(hi, int | float) and 0 < lo < F0_HZ < hi <= 2 * F0_HZ):
            problems.append(f"f_limits_hz: the collapse band is [low, high] with 0 < low < {F0_HZ:g} < high <= "
                            f"{2 * F0_HZ:g} Hz, got {list(limits)!r}; e.g. [45, 75]")
    for i, block in enumerate(desc.get("load_blocks") or []):
        if isinstance(block, Mapping):
            problems += _model_problems(f"load_blocks.{i}", LoadDynamics, block)
    for i, ev in enumerate(desc.get("events") or []):
        if not isinstance(ev, Mapping):
            continue
        checks = (("p_scale", "load_scale"), ("q_scale", "load_scale"), ("p_ref_pu", "ref_pu"),
                  ("f_ref_hz", "f_hz"), ("pset_pu", "pset_pu"))
        for key, kind in checks:
            if ev.get(key) is not None:
                bad = _range(f"events.{i}.{key}", ev[key], kind)
                if bad:
                    problems.append(bad)
    return problems
