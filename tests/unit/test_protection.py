"""Voltage-source protection (grid/devices/protection.py) and collapse detection in GridSim: relay timing in
whole steps, pickup reset, clean removal of a tripped source, the ``all_sources_tripped`` collapse, and
bit-identical runs with the relay absent, disabled or never picking up."""

from __future__ import annotations

import math

import numpy as np
import pytest

from grid.devices import DieselParams, GflParams, GfmParams
from grid.devices.protection import ProtectionRelay, SourceProtection
from grid.network import NetworkBuilder
from grid.sim import CollapseCause, DieselSource, GflSource, GfmSource, GridSim, LoadStep, SwitchEvent
from grid.solver import NetworkSolver

V_LN = 277.1363
MS = 1_000_000
NS = 1_000_000_000
Z_LINE = np.eye(3) * (0.05 + 0.05j) * 1000.0 / 5280.0  # 1000 ft of 0.05+j0.05 Ω/mile
FAST_GOV = {"kpgov": 5.0, "kigov": 10.0, "tact": 0.05, "tb": 0.01, "tc": 0.2, "ropen": 50.0, "rclose": -50.0}


# ---- the relay on its own ---------------------------------------------------------------------------------
def _feed(relay: ProtectionRelay, f: list[float], v: float = 1.0, dt_ns: int = MS) -> list[int]:
    """Trip times (ns) of the relay fed the frequencies ``f``, one per step."""
    out = []
    for j, fj in enumerate(f, start=1):
        trip = relay.update(j * dt_ns, fj, v, v)
        if trip is not None:
            out.append(trip.t_ns)
    return out


def test_stage_trips_at_the_end_of_its_nth_consecutive_step_beyond() -> None:
    relay = ProtectionRelay("dg", "diesel", SourceProtection(uf=((57.0, 0.16),)), MS)
    assert relay.steps_to_trip() == [("UF1", 160)]  # 0.16 s at 1 ms
    # 10 steps inside, then beyond from step 11 on: the 160th step beyond is step 170
    assert _feed(relay, [59.0] * 10 + [56.9] * 200) == [170 * MS]
    assert relay.tripped and relay.update(400 * MS, 50.0, 1.0, 1.0) is None  # lockout: no second trip


def test_stage_resets_when_the_signal_recovers_before_its_delay() -> None:
    relay = ProtectionRelay("dg", "diesel", SourceProtection(uf=((57.0, 0.16),)), MS)
    # 159 steps beyond, one step exactly at the pickup (not beyond: f < pickup trips), 159 beyond: no trip
    assert _feed(relay, [56.9] * 159 + [57.0] + [56.9] * 159) == []
    relay = ProtectionRelay("dg", "diesel", SourceProtection(uf=((57.0, 0.16),)), MS)
    # the counter restarts after the recovery: 159 + 1 inside + 160 beyond trips at step 320
    assert _feed(relay, [56.9] * 159 + [59.0] + [56.9] * 160) == [320 * MS]


def test_delay_that_is_not_a_whole_number_of_steps_rounds_up() -> None:
    s = SourceProtection(uf=((57.0, 0.1605),), of=((61.0, 0.0),), uv=((0.5, 0.02),), ov=((1.2, 0.002),))
    relay = ProtectionRelay("g", "gfm", s, 2 * MS)
    # ⌈160.5 ms / 2 ms⌉ = 81; a zero delay trips in the first step beyond; 20 ms / 2 ms = 10; 1
    assert relay.steps_to_trip() == [("UF1", 81), ("OF1", 1), ("UV1", 10), ("OV1", 1)]


def test_the_fastest_due_stage_trips_and_names_itself() -> None:
    s = SourceProtection(uf=((58.5, 1.0), (57.0, 0.05)))
    relay = ProtectionRelay("dg", "diesel", s, MS)
    trips = [relay.update(j * MS, 56.0, 1.0, 1.0) for j in range(1, 60)]
    hit = [t for t in trips if t is not None]
    assert len(hit) == 1 and hit[0].t_ns == 50 * MS and hit[0].stage == "UF2"
    assert hit[0].value == 56.0 and hit[0].pickup == 57.0 and hit[0].delay_s == 0.05
    assert hit[0].reason.startswith("UF2: 56 Hz < 57 Hz")


def test_voltage_stages_use_the_lowest_and_highest_phase() -> None:
    s = SourceProtection(uv=((0.5, 0.0),), ov=((1.1, 0.0),))
    relay = ProtectionRelay("g", "gfm", s, MS)
    assert relay.update(MS, 60.0, 0.51, 1.09) is None
    trip = relay.update(2 * MS, 60.0, 0.49, 1.0)
    assert trip is not None and trip.stage == "UV1"
    relay = ProtectionRelay("g", "gfm", s, MS)
    trip = relay.update(MS, 60.0, 0.9, 1.11)
    assert trip is not None and trip.stage == "OV1"


def test_a_non_finite_signal_counts_as_beyond() -> None:
    relay = ProtectionRelay("g", "gfm", SourceProtection(of=((62.0, 0.0),)), MS)
    assert relay.update(MS, math.nan, 1.0, 1.0) is not None


def test_settings_report_every_problem_at_once() -> None:
    with pytest.raises(ValueError) as err:
        SourceProtection(uf=((61.0, 0.1),), of=((59.0, -1.0),), uv=((1.2, 0.1),), ov=((math.inf, 0.1),))
    msg = str(err.value)
    for part in ("uf[0]", "of[0]", "delay must be >= 0", "uv[0]", "ov[0]"):
        assert part in msg
    assert not SourceProtection().enabled and SourceProtection(ov=((1.2, 0.1),)).enabled


# ---- in the simulation ------------------------------------------------------------------------------------
def _diesel_island(protection: SourceProtection | None, v_set_pu: float = 1.0, **kw) -> GridSim:
    net = NetworkBuilder().add_bus("g", 2401.78).add_load("ld", "g", 500e3, 100e3, model=1).build()
    par = DieselParams(rated_power_va=1e6, **FAST_GOV)
    return GridSim(net, [DieselSource("dg", "g", par, v_set_pu=v_set_pu, protection=protection)],
                   solver=NetworkSolver(net), **kw)


def test_an_island_whose_only_diesel_trips_collapses_when_it_trips() -> None:
    """The diesel holds 0.98 pu (its power-flow set-point), below a 0.99 pu UV pickup from the first step on:
    a 0.05 s delay trips it at the end of step 50 exactly, which collapses its island at that time."""
    sim = _diesel_island(SourceProtection(uv=((0.99, 0.05),)), v_set_pu=0.98)
    rep = sim.advance(1 * NS)
    assert rep.collapsed and rep.collapse_cause == "all_sources_tripped"
    assert rep.collapse_t_ns == 50 * MS and sim.t_ns == 50 * MS  # the run stops at the collapse
    assert [(t.device, t.t_s) for t in rep.trips] == [("dg", 0.05)]
    assert rep.trips[0].reason.startswith("UV1: 0.98")
    (trip,) = sim.dg_trips
    assert (trip.device, trip.kind, trip.t_ns, trip.stage) == ("dg", "diesel", 50 * MS, "UV1")
    assert trip.as_dict()["t_s"] == 0.05
    col = sim.collapse
    assert col is not None and col.cause is CollapseCause.ALL_SOURCES_TRIPPED and col.t_s == 0.05
    assert "dg" in col.reason
    assert sim.outcome() == {"collapse_cause": "all_sources_tripped", "collapse_t_s": 0.05,
                             "collapse_reason": col.reason, "dg_trips": [trip.as_dict()]}
    out = sim.outputs
    assert out.collapse_cause == "all_sources_tripped" and out.online.tolist() == [False]
    assert out.p_w[0] == 0.0 and out.q_var[0] == 0.0


def test_collapse_causes_of_the_existing_checks() -> None:
    net = NetworkBuilder().add_bus("b", V_LN).add_load("ld", "b", 20e3, 0.0, model=1).build()
    par = GfmParams(rated_power_va=200e3, mp=100.0, pmin=-1.0)  # absurd droop: 15.9 Hz per pu
    sim = GridSim(net, [GfmSource("g", "b", par)], solver=NetworkSolver(net),
                  events=[LoadStep(50 * MS, "ld", 11.0, 1.0)])
    rep = sim.advance(1 * NS)
    assert rep.collapse_cause == "frequency_out_of_range" and sim.collapse.cause.value == rep.collapse_cause
    net = NetworkBuilder().add_bus("b", V_LN).add_load("ld", "b", 60e3, 0.0, model=2).build()
    sim = GridSim(net, [GfmSource("g", "b", GfmParams(rated_power_va=200e3))], solver=NetworkSolver(net),
                  events=[LoadStep(20 * MS, "ld", 1e4, 1e4)])
    assert sim.advance(200 * MS).collapse_cause == "voltage_out_of_range"
    assert sim.collapse.t_ns == 20 * MS


def _gfm_diesel(gfm_protection: SourceProtection | None, dg_protection: SourceProtection | None = None,
                events=(), **kw) -> GridSim:
    net = (NetworkBuilder().add_bus("g", V_LN).add_bus("d", V_LN).add_line("l", "g", "d", Z_LINE)
           .add_load("ld", "d", 150e3, 30e3, model=1).build())
    return GridSim(net, [GfmSource("inv", "g", GfmParams(rated_power_va=200e3), p0_w=50e3, protection=gfm_protection),
                         DieselSource("dg", "d", DieselParams(rated_power_va=300e3, **FAST_GOV),
                                      protection=dg_protection)],
                   solver=NetworkSolver(net), events=list(events), dt_ns=2 * MS, **kw)


def test_a_tripped_gfm_leaves_the_network_and_the_diesel_carries_the_load() -> None:
    """An over-frequency stage at 60.001 Hz trips the GFM on the rise that follows a 40 % load drop; the
    diesel then supplies the whole (constant-PQ) load, the island lives on."""
    sim = _gfm_diesel(SourceProtection(of=((60.001, 0.01),)), events=[LoadStep(100 * MS, "ld", 0.6, 1.0)])
    n_fact = sim.solver.factorizations
    out = sim.step(3 * NS)
    assert not out.collapsed
    assert sim.outcome()["collapse_cause"] is None and sim.outcome()["collapse_t_s"] is None
    assert [(t.device, t.t_s > 0.1) for t in out.trips] == [("inv", True)]
    assert sim.dg_trips[0].stage == "OF1" and sim.dg_trips[0].kind == "gfm"
    assert out.online.tolist() == [False, True]
    assert out.p_w[0] == 0.0 and out.q_var[0] == 0.0
    # the diesel alone, on the load bus: the constant-PQ load (90 kW, 30 kvar), nothing flows in the line
    # (1e-6: the solver's tolerance)
    assert out.p_w[1] == pytest.approx(90e3, rel=1e-6)
    assert out.q_var[1] == pytest.approx(30e3, rel=1e-6)
    assert sim.solver.factorizations == n_fact + 1  # the tripped unit's shunt removed: one new factorisation
    # the tripped unit's terminal still reports the network voltage (it sits on an energised bus)
    assert out.v_pu[0] == pytest.approx(out.v_pu[1], abs=0.01)


def test_two_islands_the_one_losing_its_only_source_collapses_the_run() -> None:
    net = (NetworkBuilder().add_bus("a", V_LN).add_bus("b", V_LN).add_switch("sw", "a", "b", closed=False)
           .add_load("la", "a", 50e3, 10e3, model=1).add_load("lb", "b", 40e3, 5e3, model=1).build())
    sim = GridSim(net, [GfmSource("ga", "a", GfmParams(rated_power_va=200e3), v_set_pu=0.98,
                                  protection=SourceProtection(uv=((0.99, 0.02),))),
                        GfmSource("gb", "b", GfmParams(rated_power_va=200e3)),
                        GflSource("pv", "a", GflParams(rated_power_va=50e3), 0.4)],
                  solver=NetworkSolver(net))
    rep = sim.advance(1 * NS)
    assert rep.collapse_cause == "all_sources_tripped" and rep.collapse_t_ns == 20 * MS
    assert "island of ga" in rep.collapse_reason and "gb" not in rep.collapse_reason.split("(")[1]


# ---- defaults change nothing ------------------------------------------------------------------------------
def _trace(sim: GridSim, n: int) -> list[tuple]:
    rows = []
    for k in range(1, n + 1):
        rep = sim.advance(k * 2 * MS)
        rows.append((tuple(sim.source_rows()), sim.online_flags(), tuple(sim.bus_frequencies().values()),
                     tuple(sim.monitored_voltages_pu().values()), rep.trips, rep.collapsed))
    return [*rows, (tuple(sim.voltages().tolist()),)]


@pytest.mark.parametrize("setting", [SourceProtection(), SourceProtection(uf=((50.0, 0.1),), uv=((0.1, 0.0),))],
                         ids=["disabled", "never-picks-up"])
def test_protection_absent_disabled_or_idle_is_bit_identical(setting: SourceProtection) -> None:
    """A load step and an islanding-free 0.6 s run of GFM + diesel: every output of every step equal, bit for
    bit, without protection, with an empty setting and with stages that never pick up."""
    events = [LoadStep(100 * MS, "ld", 1.3, 1.0)]
    ref = _trace(_gfm_diesel(None, None, events), 300)
    got = _trace(_gfm_diesel(setting, setting, events), 300)
    assert got == ref


def test_gfl_ride_through_is_unchanged_next_to_a_protected_source() -> None:
    """The GFL's 1547 UV2 trip in a dead island happens as before when the GFM carries an idle relay."""
    def run(protection: SourceProtection | None) -> list:
        net = (NetworkBuilder().add_bus("a", V_LN).add_bus("b", V_LN).add_switch("sw", "a", "b", closed=True)
               .add_load("la", "a", 50e3, 10e3, model=1).add_load("lb", "b", 40e3, 5e3, model=1).build())
        sim = GridSim(net, [GfmSource("g", "a", GfmParams(rated_power_va=200e3), protection=protection),
                            GflSource("pv", "b", GflParams(rated_power_va=50e3), 0.4)],
                      solver=NetworkSolver(net), events=[SwitchEvent(100 * MS, "sw", closed=False)])
        return [sim.step(k * MS).trips for k in range(1, 400)]

    ref = run(None)
    assert run(SourceProtection(uf=((55.0, 1.0),))) == ref
    assert [t.device for tr in ref for t in tr] == ["pv"]


def test_a_tripped_diesel_runs_on_unloaded_without_breaking_the_run() -> None:
    """The diesel trips on over-frequency after the load drop; the GFM (200 kVA) then carries the 90 kW alone.
    The diesel's own model keeps running at no load for seconds (finite, ignored by the collapse checks)."""
    sim = _gfm_diesel(None, SourceProtection(of=((60.001, 0.01),)), events=[LoadStep(100 * MS, "ld", 0.6, 1.0)])
    out = sim.step(4 * NS)
    assert not out.collapsed and [t.device for t in sim.dg_trips] == ["dg"]
    assert out.online.tolist() == [True, False]
    assert out.p_w[1] == 0.0 and math.isfinite(out.f_hz[1])
    # the load plus the line's I²R (the GFM is at the far end): I = conj(S_phase / V_d) per phase
    v_d = sim.voltages()[sim.network.bus_nodes("d")]
    i = np.conj(complex(90e3, 30e3) / 3 / v_d)
    assert out.p_w[0] == pytest.approx(90e3 + np.sum(np.abs(i) ** 2) * Z_LINE[0, 0].real, rel=1e-6)
    # the GFM alone on its droop line: f = 60 + mp/2π·(Pset − P), Pset = its initial 0.25 pu (2 mHz: settling)
    assert out.f_hz[0] == pytest.approx(60 + 3.77 / (2 * math.pi) * (0.25 - out.p_pu[0]), abs=2e-3)


def test_in_the_simulation_the_relay_sees_the_rotor_frequency_of_each_step() -> None:
    """A +40 % load step dips the diesel's frequency; a UF stage at 59.7 Hz / 50 ms trips it at the end of the
    50th consecutive step below 59.7 Hz of the traced f_hz, collapsing its island at that time.  The twin run
    without protection gives the trace."""
    free = _diesel_island(None, events=[LoadStep(100 * MS, "ld", 1.4, 1.0)])
    below = []
    for k in range(1, 1001):
        free.advance(k * MS)
        below.append(free.source_rows()[0][0] < 59.7)
    first = below.index(True)
    assert all(below[first:first + 50])  # a continuous excursion longer than the delay
    t_trip = (first + 50) * MS  # (step k ends at k ms; `below[j]` is step j + 1)
    sim = _diesel_island(SourceProtection(uf=((59.7, 0.05),)), events=[LoadStep(100 * MS, "ld", 1.4, 1.0)])
    rep = sim.advance(1 * NS)
    assert [t.t_s for t in rep.trips] == [t_trip / NS] and sim.dg_trips[0].stage == "UF1"
    assert rep.collapse_cause == "all_sources_tripped" and rep.collapse_t_ns == t_trip


# ---- loss of synchronism ----------------------------------------------------------------------------------
def _gfm_beside_degov1(load_scale: float, **kw) -> GridSim:
    """A 100 kVA GFM and a 300 kVA DEGOV1 diesel (GridLAB-D's defaults: a slow, integral-dominated governor)
    1000 ft apart, a 90 kW + 20 kvar constant-PQ load scaled by ``load_scale`` at 0.1 s."""
    net = (NetworkBuilder().add_bus("g", V_LN).add_bus("d", V_LN).add_line("l", "g", "d", Z_LINE)
           .add_load("ld", "d", 90e3, 20e3, model=1).build())
    return GridSim(net, [GfmSource("inv", "g", GfmParams(rated_power_va=100e3), p0_w=30e3),
                         DieselSource("dg", "d", DieselParams(rated_power_va=300e3, governor_type="degov1"))],
                   solver=NetworkSolver(net), events=[LoadStep(100 * MS, "ld", load_scale, load_scale)], **kw)


def test_a_current_limited_gfm_beside_a_slow_diesel_slips_a_pole_and_the_run_collapses() -> None:
    """A load step to 270 kW: the GFM runs into its current limit, so its droop frequency no longer falls with
    the diesel's, which the slow governor lets sag; the collapse comes at the first step at which the relative
    angle, integrated from the sources' own frequencies step by step, passes 360°."""
    sim = _gfm_beside_degov1(3.0)
    angle, first_beyond = 0.0, None
    for k in range(1, 3001):
        rep = sim.advance(k * MS)
        (f_inv, *_), (f_dg, *_) = sim.source_rows()
        angle += 2.0 * math.pi * (f_dg - f_inv) * 1e-3
        if first_beyond is None and abs(angle) > 2.0 * math.pi:
            first_beyond = k * MS
        if rep.collapsed:
            break
    assert rep.collapse_cause == "loss_of_synchronism"
    assert first_beyond is not None and rep.collapse_t_ns == first_beyond
    assert 0.3 * NS < rep.collapse_t_ns < 2 * NS
    assert "dg lost synchronism with inv" in rep.collapse_reason and "360°" in rep.collapse_reason
    assert sim.outcome()["collapse_cause"] == "loss_of_synchronism"
    # without the check the run goes on, the two frequencies apart by more than 5 Hz
    off = _gfm_beside_degov1(3.0, max_pole_slip_deg=None)
    rep = off.advance(rep.collapse_t_ns + 100 * MS)
    (f_inv, *_), (f_dg, *_) = off.source_rows()
    assert not rep.collapsed and f_inv - f_dg > 5.0


def test_a_synchronous_transient_stays_far_from_a_pole_slip_and_the_check_changes_nothing() -> None:
    """A load step to 225 kW, which the pair rides through: bit-identical outputs with and without the check,
    the relative angle (integrated as the check does) never beyond 30°."""
    ref = _trace(_gfm_beside_degov1(2.5, dt_ns=2 * MS, max_pole_slip_deg=None), 1500)
    sim = _gfm_beside_degov1(2.5, dt_ns=2 * MS)
    assert _trace(sim, 1500) == ref
    angle, worst = 0.0, 0.0
    for rows, *_ in ref[:-1]:
        angle += 2.0 * math.pi * (rows[1][0] - rows[0][0]) * 2e-3
        worst = max(worst, abs(angle))
    assert 0.01 < math.degrees(worst) < 30.0


def test_sources_in_separate_islands_drift_apart_without_a_collapse() -> None:
    """Two islands, a GFM each; island a's load doubles at 0.1 s, so its droop frequency falls below b's and the
    angle between the two GFMs grows past 360° within 10 s, which is no pole slip: they are not connected."""
    net = (NetworkBuilder().add_bus("a", V_LN).add_bus("b", V_LN).add_switch("sw", "a", "b", closed=False)
           .add_load("la", "a", 150e3, 10e3, model=1).add_load("lb", "b", 20e3, 5e3, model=1).build())
    sim = GridSim(net, [GfmSource("ga", "a", GfmParams(rated_power_va=200e3)),
                        GfmSource("gb", "b", GfmParams(rated_power_va=200e3))],
                  solver=NetworkSolver(net), dt_ns=5 * MS, events=[LoadStep(100 * MS, "la", 2.0, 1.0)])
    rep = sim.advance(10 * NS)
    (fa, *_), (fb, *_) = sim.source_rows()
    assert not rep.collapsed and (fb - fa) * 10.0 > 1.0  # > one turn apart
