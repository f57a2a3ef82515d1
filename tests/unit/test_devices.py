"""Device models on their own: each one against an in-test single-bus circuit or an ideal voltage source."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from grid.devices import (
    Category,
    Diesel,
    DieselParams,
    Gfl,
    GflParams,
    Gfm,
    GfmParams,
    RideThrough,
    RideThroughSettings,
)
from grid.devices.diesel import GovernorMode

V_LN = 277.1363
BAL = np.exp(-2j * np.pi / 3 * np.arange(3))
DT = 1e-3


class OneBus:
    """A device on a bus with a per-phase load admittance y_load (S): V = (Y_dev + y_load·I)⁻¹·I_N."""

    def __init__(self, dev, y_load: complex) -> None:
        self.dev = dev
        self.y_load = y_load

    def v(self) -> np.ndarray:
        y = self.dev.norton_admittance() + np.eye(3) * self.y_load
        return np.linalg.solve(y, self.dev.norton_current())

    def step(self) -> np.ndarray:
        self.dev.predict(self.v(), DT)
        self.dev.correct(self.v(), DT)
        return self.v()


def _gfm_on_load(p_load_w: float, **params: float) -> tuple[Gfm, OneBus]:
    par = GfmParams(rated_power_va=200e3, **params)
    gfm = Gfm(par, [0, 1, 2], V_LN, "g")
    v0 = V_LN * BAL
    y_load = p_load_w / 3.0 / V_LN**2  # resistive load drawing p_load_w at 1 pu
    gfm.initialize(v0, complex(p_load_w, 0.0))
    return gfm, OneBus(gfm, y_load)


# ---- parameter validation -------------------------------------------------------------------------------
def test_gfm_params_defaults_are_gridlabd() -> None:
    p = GfmParams(rated_power_va=1e5)
    assert (p.rfilter, p.xfilter, p.mp, p.mq, p.tp, p.kiv, p.kppmax, p.kipmax, p.pmax, p.pmin, p.imax) == (
        0.01, 0.15, 3.77, 0.05, 0.01, 5.86, 3.0, 30.0, 1.5, 0.0, 2.0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"rated_power_va": 0.0}, "greater than 0"),
        ({"rated_power_va": 1e5, "mp": -1.0}, "greater than 0"),
        ({"rated_power_va": 1e5, "e_min": 1.3}, "e_min"),
        ({"rated_power_va": 1e5, "pmin": 2.0}, "pmin"),
        ({"rated_power_va": 1e5, "tpp": 0.1}, "Extra inputs"),
    ],
)
def test_gfm_params_rejects_bad_values(kwargs: dict, match: str) -> None:
    with pytest.raises(ValidationError, match=match):
        GfmParams(**kwargs)


def test_diesel_params_rejects_inconsistent_reactances() -> None:
    with pytest.raises(ValidationError, match="Xd > X'd"):
        DieselParams(rated_power_va=1e6, xdp=2.5)
    with pytest.raises(ValidationError, match="X''q must equal X''d"):
        DieselParams(rated_power_va=1e6, xqpp=0.2)


def test_ride_through_settings_follow_1547_tables() -> None:
    cat = {c: RideThroughSettings.for_category(c) for c in Category}
    for s in cat.values():  # frequency: Table 18, identical for all categories
        assert (s.uf2_hz, s.uf2_s, s.uf1_hz, s.uf1_s, s.of1_hz, s.of1_s, s.of2_hz, s.of2_s) == (
            56.5, 0.16, 58.5, 300.0, 61.2, 300.0, 62.0, 0.16)
    assert (cat[Category.I].uv1_pu, cat[Category.I].uv1_s) == (0.70, 2.0)
    assert (cat[Category.II].uv1_pu, cat[Category.II].uv1_s) == (0.70, 10.0)
    assert (cat[Category.III].uv1_pu, cat[Category.III].uv1_s) == (0.88, 21.0)
    assert (cat[Category.III].uv2_pu, cat[Category.III].uv2_s) == (0.50, 2.0)
    assert (cat[Category.III].ov1_s, cat[Category.I].ov1_s) == (13.0, 2.0)


def test_ride_through_settings_outside_adjustable_range_raise() -> None:
    with pytest.raises(ValidationError, match="less than or equal to 57"):
        RideThroughSettings(uf2_hz=58.0)
    with pytest.raises(ValidationError, match=r"greater than or equal to 0\.16"):
        RideThroughSettings(of2_s=0.1)


# ---- GFM ------------------------------------------------------------------------------------------------
def test_gfm_initialisation_is_an_equilibrium() -> None:
    gfm, bus = _gfm_on_load(60e3)
    m0 = gfm.measurement()
    for _ in range(500):
        bus.step()
    m = gfm.measurement()
    # the Norton source reproduces the power flow: no drift beyond round-off in 0.5 s
    assert abs(m.f_hz - 60.0) < 1e-9
    assert abs(m.p_pu - m0.p_pu) < 1e-9
    assert abs(m.p_pu - 0.3) < 1e-9  # 60 kW of 200 kVA
    assert m.pset_pu == pytest.approx(0.3, abs=1e-12)


def test_gfm_pset_step_moves_frequency_instantly() -> None:
    """GridLAB-D form (physics.md §1.4): ω = ω0 + mp·(Pset − p) is algebraic in Pset."""
    gfm, bus = _gfm_on_load(60e3)
    gfm.set_pset(0.4)
    bus.step()
    # one step later p has hardly moved (constant-Z load), so f jumps by mp/2π·ΔPset; 0.5 % covers the
    # 1 ms of filter motion
    assert gfm.measurement().f_hz - 60.0 == pytest.approx(3.77 / (2 * math.pi) * 0.1, rel=5e-3)


def test_gfm_steady_frequency_follows_droop() -> None:
    gfm, bus = _gfm_on_load(60e3)
    gfm.set_pset(0.1)
    for _ in range(1000):
        bus.step()
    m = gfm.measurement()
    # settled (Tp = 10 ms, 1 s run): f = f0 + mp/2π·(Pset − P) to 1e-6 Hz with the P actually delivered
    assert m.f_hz == pytest.approx(60.0 + 3.77 / (2 * math.pi) * (0.1 - m.p_pu), abs=1e-6)
    assert m.p_pu == pytest.approx(0.3, abs=1e-6)  # the voltage loop holds 1 pu: the load is still served


def test_gfm_current_limit_holds_imax() -> None:
    gfm, bus = _gfm_on_load(60e3)
    bus.y_load = 50.0 / (V_LN**2 / (200e3 / 3))  # a 0.02 pu fault at the terminal
    i_base = 200e3 / (3 * V_LN)
    v = bus.v()
    prospective = np.abs(gfm.norton_current() - gfm.norton_admittance() @ v).max() / i_base
    assert prospective > 4.0  # without the limit the fault current would exceed 2 pu by far
    for _ in range(50):
        v = bus.step()
        i_term = gfm.norton_current() - gfm.norton_admittance() @ v
        # the limit is enforced against the voltage of the latest solve (as GridLAB-D does), so after the
        # next solve the current may exceed Imax by the effect of one step's voltage change: 1 %
        assert np.abs(i_term).max() <= 2.0 * i_base * 1.01
    assert gfm.measurement().current_limited


def test_gfm_correct_without_predict_is_an_error() -> None:
    gfm, bus = _gfm_on_load(60e3)
    with pytest.raises(RuntimeError, match="predict"):
        gfm.correct(bus.v(), DT)


# ---- GFL ------------------------------------------------------------------------------------------------
def _run_gfl(freq_hz, seconds: float, gfl: Gfl, t0: float = 0.0) -> list:
    """Drive a GFL from an ideal source whose frequency is freq_hz(t); returns the trip events."""
    trips = []
    phase = 0.0
    v_prev = V_LN * BAL
    n = round(seconds / DT)
    for k in range(1, n + 1):
        t = t0 + k * DT
        phase += 2 * math.pi * (freq_hz(t) - 60.0) * DT
        v = V_LN * BAL * np.exp(1j * phase)
        gfl.predict(v_prev, DT)  # predictor: voltage at the start of the step
        gfl.correct(v, DT)  # corrector: voltage at its end (what the predictor's network solve returns)
        trips += gfl.check_ride_through(t, DT, v)
        v_prev = v
    return trips


def test_gfl_tracks_frequency_and_power_references() -> None:
    gfl = Gfl(GflParams(rated_power_va=100e3), [0, 1, 2], V_LN, "pv", p_ref_pu=0.6, q_ref_pu=0.1)
    gfl.initialize(V_LN * BAL)
    trips = _run_gfl(lambda t: 60.5, 0.6, gfl)
    m = gfl.measurement()
    assert trips == []
    assert m.f_hz == pytest.approx(60.5, abs=1e-3)  # PLL locked (kp 50, ki 900 settle in ~0.2 s)
    assert m.p_pu == pytest.approx(0.6, abs=1e-3)  # at 1 pu voltage P = i_d, Q = −i_q
    assert m.q_pu == pytest.approx(0.1, abs=1e-3)


def test_gfl_trips_on_uf2_and_injects_nothing() -> None:
    gfl = Gfl(GflParams(rated_power_va=100e3), [0, 1, 2], V_LN, "pv", p_ref_pu=0.5)
    gfl.initialize(V_LN * BAL)
    trips = _run_gfl(lambda t: 56.0 if t > 0.1 else 60.0, 0.5, gfl)
    assert len(trips) == 1
    assert trips[0].device == "pv" and trips[0].reason.startswith("UF2")
    # the PLL needs a few tens of ms to follow the 4 Hz step, then the 0.16 s clearing time runs
    assert 0.1 + 0.16 <= trips[0].t_s <= 0.1 + 0.16 + 0.05
    assert not gfl.measurement().online
    assert np.all(gfl.norton_current() == 0)


def test_gfl_rides_through_a_short_excursion() -> None:
    gfl = Gfl(GflParams(rated_power_va=100e3), [0, 1, 2], V_LN, "pv", p_ref_pu=0.5)
    gfl.initialize(V_LN * BAL)
    assert _run_gfl(lambda t: 56.0 if 0.1 < t <= 0.2 else 60.0, 0.6, gfl) == []
    assert gfl.measurement().online


# ---- ride-through timers (exact timing, signals given directly) ---------------------------------------
def _timers(settings: RideThroughSettings | None = None) -> RideThrough:
    return RideThrough([settings or RideThroughSettings()], ["der"])


def _feed(rt: RideThrough, f_seq, dt: float = DT, v: float = 1.0, t0: float = 0.0):
    out = []
    for k, f in enumerate(f_seq, start=1):
        out += rt.update(t0 + k * dt, dt, np.array([f]), np.array([v]), np.array([v]))
    return out


@pytest.mark.parametrize("n_below", [160, 161, 400])
def test_uf2_trips_at_exactly_the_clearing_time(n_below: int) -> None:
    rt = _timers()
    trips = _feed(rt, [60.0] * 100 + [56.0] * n_below + [60.0] * 10)
    assert len(trips) == 1
    # the 160th sample below 56.5 Hz trips: t = 0.100 + 0.160 s (to within one step by construction)
    assert trips[0].t_s == pytest.approx(0.100 + 0.160, abs=1e-9)
    assert "UF2" in trips[0].reason


@settings(max_examples=40, deadline=None)
@given(lead=st.integers(0, 50), below=st.integers(1, 300), f_low=st.floats(50.0, 56.49))
def test_uf2_trips_iff_the_excursion_reaches_the_clearing_time(lead: int, below: int, f_low: float) -> None:
    rt = _timers()
    trips = _feed(rt, [60.0] * lead + [f_low] * below + [60.0] * 5)
    if below >= 160:  # 160 samples of 1 ms = the 0.16 s clearing time
        assert len(trips) == 1
        assert trips[0].t_s == pytest.approx((lead + 160) * DT, abs=1e-9)
    else:
        assert trips == []


def test_uf2_excursion_one_step_short_does_not_trip() -> None:
    rt = _timers()
    assert _feed(rt, [60.0] * 100 + [56.0] * 159 + [60.0] * 10) == []


def test_timer_resets_when_back_inside() -> None:
    rt = _timers()
    # 2 × 100 ms below UF2 separated by one sample at 57 Hz: neither excursion reaches 0.16 s
    assert _feed(rt, [56.0] * 100 + [57.0] + [56.0] * 100 + [60.0]) == []


def test_uf1_long_clearing_time() -> None:
    rt = _timers()
    dt = 0.5
    trips = _feed(rt, [58.0] * 600 + [60.0], dt=dt)  # 58.0 Hz: inside UF1 (58.5), above UF2
    assert len(trips) == 1
    assert trips[0].reason.startswith("UF1")
    assert trips[0].t_s == pytest.approx(300.0, abs=dt)


def test_deep_underfrequency_also_runs_the_uf1_timer() -> None:
    """Nested shall-trip regions: a long stay below 56.5 Hz with UF2 disabled (1000 s) trips on UF1."""
    rt = _timers(RideThroughSettings(uf2_s=1000.0))
    trips = _feed(rt, [56.0] * 700, dt=0.5)
    assert [t.reason[:3] for t in trips] == ["UF1"]


def test_category_iii_undervoltage_uv2() -> None:
    rt = _timers(RideThroughSettings.for_category(Category.III))
    trips = _feed(rt, [60.0] * 300, dt=0.01, v=0.4)  # below UV2 0.50 pu (clearing 2.0 s)
    assert len(trips) == 1 and trips[0].reason.startswith("UV2")
    assert trips[0].t_s == pytest.approx(2.0, abs=0.01)


def test_reconnects_after_clean_period() -> None:
    rt = _timers(RideThroughSettings(reconnect_s=5.0))
    ev = _feed(rt, [63.0] * 20 + [60.0] * 60, dt=0.1)  # OF2 for 2 s, then 6 s clean
    assert [e.reason[:3] for e in ev] == ["OF2", "rec"]
    assert ev[0].t_s == pytest.approx(0.2)  # 2nd sample: 0.2 s ≥ 0.16 s
    assert ev[1].t_s == pytest.approx(2.0 + 5.0)  # back inside from t = 2.1 s, 50 clean samples later
    assert rt.online[0]


# ---- diesel ---------------------------------------------------------------------------------------------
def test_diesel_initialisation_is_an_equilibrium() -> None:
    v_ln = 2401.78
    dg = Diesel(DieselParams(rated_power_va=1e6), [0, 1, 2], v_ln, "dg")
    s0 = complex(600e3, 200e3)
    y_load = np.conj(s0 / 3) / v_ln**2  # constant impedance drawing s0 at 1 pu
    dg.initialize(v_ln * BAL, s0)
    bus = OneBus(dg, y_load)
    np.testing.assert_allclose(bus.v(), v_ln * BAL, rtol=1e-9)  # Norton reproduces the power flow
    for _ in range(1000):
        bus.step()
    m = dg.measurement()
    # 1 s at equilibrium: speed, power and voltage stay put (round-off only)
    assert abs(m.f_hz - 60.0) < 1e-7
    assert m.p_pu == pytest.approx(0.6, abs=1e-7)
    assert m.q_pu == pytest.approx(0.2, abs=1e-7)
    assert m.p_mech_pu == pytest.approx(0.6 + 0.00625 * (0.6**2 + 0.2**2), abs=1e-6)  # + I²Ra losses


def test_diesel_redispatch_validation() -> None:
    dg = Diesel(DieselParams(rated_power_va=1e6, governor=GovernorMode.ISOCHRONOUS), [0, 1, 2], 2401.78)
    dg.initialize(2401.78 * BAL, complex(5e5, 0))
    with pytest.raises(ValueError, match="isochronous"):
        dg.redispatch(p_ref_pu=0.3)
    with pytest.raises(ValueError, match="55–65 Hz"):
        dg.redispatch(f_ref_hz=70.0)
    dg.redispatch(f_ref_hz=60.2)
    assert dg.measurement().f_ref_hz == pytest.approx(60.2)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_update_rows_gives_the_timers_and_events_of_update(seed: int) -> None:
    """The Python-float path (`update_rows`, the GFL bank's) against the array path on the same random signals
    around every threshold of three devices (one disabled), through trips and reconnections: bit-identical."""
    rng = np.random.default_rng(seed)
    cat3 = RideThroughSettings.for_category(Category.III).model_copy(update={"reconnect_s": 0.05})
    settings = [RideThroughSettings(reconnect_s=0.05), None, cat3]
    a = RideThrough(settings, ["d1", "d2", "d3"])
    b = RideThrough(settings, ["d1", "d2", "d3"])
    ev_a: list = []
    ev_b: list = []
    all_online = 0
    # runs of 1-300 steps of 1 ms at one level each, mostly inside the continuous range, often beyond one
    # threshold (f 56.3-62.2 Hz, V 0.4-1.25 pu), NaN now and then
    for _ in range(150):
        n = int(rng.integers(1, 300))
        f = np.where(rng.random(3) < 0.5, 60.0, rng.uniform(56.3, 62.2, 3))
        lo = np.where(rng.random(3) < 0.5, 1.0, rng.uniform(0.4, 1.25, 3))
        hi = lo + rng.uniform(0.0, 0.1, 3)
        if rng.random() < 0.05:
            f[rng.integers(3)] = np.nan
        for _ in range(n):
            t = 1e-3 * len(ev_a)  # (any time stamp; the same for both)
            all_online += bool(b.online.all())
            ev_a += a.update(t, DT, f, lo, hi)
            ev_b += b.update_rows(t, DT, f.tolist(), lo.tolist(), hi.tolist())
            np.testing.assert_array_equal(b.timers, a.timers)
            np.testing.assert_array_equal(b.online, a.online)
    assert ev_b == ev_a
    # (both paths were exercised: trips, reconnections, and most steps with every device online)
    assert sum("rec" in e.reason for e in ev_a) > 3 and all_online > 5000
