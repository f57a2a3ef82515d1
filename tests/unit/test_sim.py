"""GridSim on small networks built with the real NetworkBuilder/NetworkSolver: analytic droop answers,
islanding, collapse reporting, diesel governor modes and the time/step API."""

from __future__ import annotations

import math

import numpy as np
import pytest

from grid.devices import DieselParams, GflParams, GfmParams
from grid.devices.diesel import GovernorMode
from grid.network import NetworkBuilder
from grid.sim import (
    DieselSource,
    GflSource,
    GfmSource,
    GridInputs,
    GridSim,
    LoadStep,
    PowerFlowError,
    PsetStep,
    Redispatch,
    SwitchEvent,
)
from grid.solver import NetworkSolver

V_LN = 277.1363
NS = 1_000_000_000
MS = 1_000_000
Z_LINE = np.eye(3) * (0.05 + 0.05j) * 1000.0 / 5280.0  # 1000 ft of 0.05+j0.05 Ω/mile


def _sim(net, sources, **kw) -> GridSim:
    return GridSim(net, sources, solver=NetworkSolver(net), **kw)


def _run(sim: GridSim, until_s: float):
    return sim.step(round(until_s * NS))


# ---- analytic droop answers ---------------------------------------------------------------------------
def test_single_gfm_frequency_after_load_step_equals_droop() -> None:
    """The GFM sits on the load bus, so its output is exactly the constant-PQ load: ΔP is known a priori."""
    net = NetworkBuilder().add_bus("b", V_LN).add_load("ld", "b", 60e3, 10e3, model=1).build()
    par = GfmParams(rated_power_va=200e3)
    sim = _sim(net, [GfmSource("g", "b", par)], events=[LoadStep(100 * MS, "ld", 1.5, 1.0)])
    out = _run(sim, 1.0)
    dp = 30e3 / 200e3  # +30 kW on 200 kVA
    # settled (Tp = 10 ms, 0.9 s after the step); 1e-6 Hz covers the solver tolerance (1e-9 pu)
    assert out.f_hz[0] == pytest.approx(60.0 - 3.77 / (2 * math.pi) * dp, abs=1e-6)
    assert out.p_w[0] == pytest.approx(90e3, rel=1e-6)  # constant PQ on the GFM's bus; solver tol 1e-9 pu
    assert out.bus_freq_hz["b"] == pytest.approx(out.f_hz[0], abs=1e-5)  # FM_SIMPLE agrees when settled


def test_unequal_droops_share_a_load_change_as_one_over_mp() -> None:
    net = (NetworkBuilder().add_bus("b1", V_LN).add_bus("b2", V_LN).add_bus("b3", V_LN)
           .add_line("l13", "b1", "b3", Z_LINE).add_line("l23", "b2", "b3", 2 * Z_LINE)
           .add_load("ld", "b3", 100e3, 20e3, model=1).build())
    g1 = GfmParams(rated_power_va=200e3, mp=3.77)
    g2 = GfmParams(rated_power_va=200e3, mp=2 * 3.77)
    sim = _sim(net, [GfmSource("g1", "b1", g1), GfmSource("g2", "b2", g2, p0_w=40e3)],
               events=[LoadStep(100 * MS, "ld", 1.6, 1.0)])
    p0 = sim.outputs.p_pu.copy()
    out = _run(sim, 1.5)
    dp = out.p_pu - p0
    # equal steady frequencies ⇒ mp1·ΔP1 = mp2·ΔP2 exactly (Pset fixed), whatever the line losses;
    # 0.1 %: the slow voltage loops (kiv = 5.86 /s) still move the losses a little after 1.4 s
    assert dp[0] / dp[1] == pytest.approx(2.0, rel=1e-3)
    assert out.f_hz[0] == pytest.approx(out.f_hz[1], abs=2e-5)  # synchronised (same slow settling)


def test_pset_input_shifts_sharing() -> None:
    net = (NetworkBuilder().add_bus("b1", V_LN).add_bus("b2", V_LN)
           .add_line("l", "b1", "b2", Z_LINE).add_load("ld", "b2", 100e3, 0.0, model=1).build())
    par = GfmParams(rated_power_va=200e3)
    sim = _sim(net, [GfmSource("g1", "b1", par), GfmSource("g2", "b2", par, p0_w=50e3)])
    before = _run(sim, 0.2)
    sim.step(201 * MS, GridInputs(pset_pu={"g2": 0.45}))  # +0.2 pu on g2
    out = _run(sim, 1.0)
    d = out.p_pu - before.p_pu
    # equal mp and equal steady frequencies ⇒ ΔP2 − ΔP1 = ΔPset exactly, whatever the losses (1e-4 pu:
    # settling of the voltage loops)
    assert d[1] - d[0] == pytest.approx(0.2, abs=1e-4)
    # and the frequency moves by mp/2π·(ΔPset − ΔP_total)/2, ΔP_total being the change of the losses
    df = 3.77 / (2 * math.pi) * (0.2 - d.sum()) / 2
    assert out.f_hz[0] - before.f_hz[0] == pytest.approx(df, abs=1e-5)
    assert out.pset_pu[1] == pytest.approx(0.45)


# ---- islands -------------------------------------------------------------------------------------------
def _two_region_net():
    return (NetworkBuilder().add_bus("a", V_LN).add_bus("b", V_LN)
            .add_switch("sw", "a", "b", closed=True)
            .add_load("la", "a", 50e3, 10e3, model=1).add_load("lb", "b", 40e3, 5e3, model=1).build())


def test_island_without_sources_carries_no_power() -> None:
    net = _two_region_net()
    gfm = GfmParams(rated_power_va=200e3)
    sim = _sim(net, [GfmSource("g", "a", gfm), GflSource("pv", "b", GflParams(rated_power_va=50e3), 0.4)],
               events=[SwitchEvent(100 * MS, "sw", closed=False)])
    before = _run(sim, 0.09)
    assert before.p_w[1] == pytest.approx(20e3, rel=1e-3)  # the PV delivers its reference
    out = _run(sim, 0.5)
    vb = sim.voltages()[net.bus_nodes("b")]
    np.testing.assert_array_equal(vb, 0.0)  # de-energised
    assert out.p_w[1] == 0.0 and out.q_var[1] == 0.0  # the GFL in the dead island injects nothing
    # the GFM now carries only its own bus's load: 50 kW (it sits on the load bus, no losses)
    assert out.p_w[0] == pytest.approx(50e3, rel=1e-6)
    trips = [t for t in out.trips]
    assert [t.device for t in trips] == ["pv"]  # UV2 (0.45 pu, 0.16 s) after the island went dead
    assert trips[0].reason.startswith("UV2")
    # clearing time 0.16 s after the opening, to within two 1 ms steps (the timer starts in the opening step)
    assert trips[0].t_s == pytest.approx(0.1 + 0.16, abs=2e-3)


def test_advance_and_its_row_accessors_give_the_numbers_of_step() -> None:
    """`advance` (the federate's path: Python floats, no GridOutputs arrays) against `step` on a twin
    simulation, every 1 ms step through an islanding that trips the GFL: bit-identical numbers."""

    def make() -> GridSim:
        sources = [GfmSource("g", "a", GfmParams(rated_power_va=200e3)),
                   DieselSource("dg", "a", DieselParams(rated_power_va=300e3), p0_w=20e3),
                   GflSource("pv", "b", GflParams(rated_power_va=50e3), 0.4)]
        return _sim(_two_region_net(), sources, events=[SwitchEvent(100 * MS, "sw", closed=False)],
                    monitor_buses=["a", "b"])

    ref, sim = make(), make()
    tripped = []
    for k in range(1, 400):
        psets = GridInputs(pset_pu={"g": 0.3}) if k == 50 else None
        out = ref.step(k * MS, psets)
        rep = sim.advance(k * MS, psets)
        assert rep.trips == out.trips and rep.collapsed == out.collapsed
        tripped += rep.trips
        rows = sim.source_rows()
        for col, arr in enumerate((out.f_hz, out.p_pu, out.q_pu, out.v_pu, out.pset_pu)):
            assert [r[col] for r in rows] == arr.tolist()
        assert all(type(x) is float for r in rows for x in r)  # what publish_row's exact-type check wants
        assert sim.online_flags() == tuple(out.online.tolist())
        assert sim.gfm_filtered() == [list(c) for c in zip(*ref.gfm.filt.tolist(), strict=True)]
        assert sim.bus_frequencies() == out.bus_freq_hz
        assert sim.monitored_voltages_pu() == ref.monitored_voltages_pu()
    assert [t.device for t in tripped] == ["pv"]  # the non-trivial online path was exercised
    assert sim.online_flags() == (True, True, False)
    # `outputs` is still available after `advance`, built on demand, and equal to step's
    lazy, full = sim.outputs, ref.outputs
    np.testing.assert_array_equal(lazy.p_w, full.p_w)
    np.testing.assert_array_equal(lazy.online, full.online)


def test_closing_onto_a_dead_region_picks_up_its_load_in_one_step() -> None:
    net = _two_region_net()
    net.set_switch("sw", False)
    sim = _sim(net, [GfmSource("g", "a", GfmParams(rated_power_va=200e3))],
               events=[SwitchEvent(200 * MS, "sw", closed=True)])
    _run(sim, 0.199)
    assert np.all(sim.voltages()[net.bus_nodes("b")] == 0)
    out = _run(sim, 0.200)
    vb = np.abs(sim.voltages()[net.bus_nodes("b")]) / V_LN
    assert np.all(vb > 0.9)  # energised in the step of the closing
    assert out.p_w[0] == pytest.approx(90e3, rel=0.02)  # the GFM picks up both loads at once


# ---- collapse -------------------------------------------------------------------------------------------
def test_frequency_collapse_is_reported_not_raised() -> None:
    net = NetworkBuilder().add_bus("b", V_LN).add_load("ld", "b", 20e3, 0.0, model=1).build()
    par = GfmParams(rated_power_va=200e3, mp=100.0, pmin=-1.0)  # absurd droop: 15.9 Hz per pu
    sim = _sim(net, [GfmSource("g", "b", par)], events=[LoadStep(50 * MS, "ld", 11.0, 1.0)])  # +1 pu
    out = _run(sim, 1.0)
    assert out.collapsed
    assert "frequency" in out.collapse_reason and "45" in out.collapse_reason
    assert 50 * MS < out.collapse_t_ns <= 1 * NS
    again = _run(sim, 1.5)  # stepping a collapsed grid is harmless and keeps the verdict
    assert again.collapsed and again.collapse_t_ns == out.collapse_t_ns


def test_voltage_collapse_is_reported() -> None:
    """A bolted fault (constant-Z load ×10⁴): the GFM current-limits at 2 pu and its voltage collapses."""
    net = NetworkBuilder().add_bus("b", V_LN).add_load("ld", "b", 60e3, 0.0, model=2).build()
    sim = _sim(net, [GfmSource("g", "b", GfmParams(rated_power_va=200e3))],
               events=[LoadStep(20 * MS, "ld", 1e4, 1e4)])
    out = _run(sim, 0.2)
    assert out.collapsed and "voltage" in out.collapse_reason
    assert out.collapse_t_ns == 20 * MS  # in the step of the fault


def test_initial_power_flow_failure_raises() -> None:
    """Only a solver failure can stop the power flow (OpenDSS loads turn into impedances below 0.95 pu)."""

    class Failing(NetworkSolver):
        def solve(self, injections, *, energized, v0=None):
            res = super().solve(injections, energized=energized, v0=v0)
            return type(res)(res.v, res.iterations, res.residual, False)

    net = NetworkBuilder().add_bus("b", V_LN).add_load("ld", "b", 60e3, 10e3).build()
    with pytest.raises(PowerFlowError, match="power flow"):
        GridSim(net, [GfmSource("g", "b", GfmParams(rated_power_va=200e3))], solver=Failing(net))


# ---- diesel ---------------------------------------------------------------------------------------------
V_DG = 2401.78
FAST_GOV = {"kpgov": 5.0, "kigov": 10.0, "tact": 0.05, "tb": 0.01, "tc": 0.2, "ropen": 50.0, "rclose": -50.0}
"""GGOV1 settings of GridLAB-D's IEEE-123 microgrid autotest (physics.md §2.3)"""


def _dg_sim(mode: GovernorMode, events, **params: float) -> GridSim:
    net = NetworkBuilder().add_bus("g", V_DG).add_load("ld", "g", 500e3, 100e3, model=1).build()
    par = DieselParams(rated_power_va=1e6, governor=mode, **(FAST_GOV | params))
    # 5 ms steps: the stiffest constant here is the exciter's TA = 10 ms (GridLAB-D's diesel autotests run
    # deltamode at 10 ms); keeps these multi-second governor tests fast
    return _sim(net, [DieselSource("dg", "g", par)], events=events, dt_ns=5 * MS)


def test_isochronous_diesel_returns_to_60hz() -> None:
    sim = _dg_sim(GovernorMode.ISOCHRONOUS, [LoadStep(100 * MS, "ld", 1.4, 1.0)])
    nadir = min(_run(sim, t).f_hz[0] for t in np.arange(0.2, 1.5, 0.05).round(2))
    out = _run(sim, 6.0)
    assert nadir < 59.5  # H = 0.7 s: +0.2 pu is a real disturbance
    assert out.f_hz[0] == pytest.approx(60.0, abs=1e-3)  # integral action restores 60 Hz (1 mHz)
    assert out.p_w[0] == pytest.approx(700e3, rel=1e-6)  # on its own bus: P = the constant-PQ load


def test_droop_diesel_settles_on_its_droop_line_then_redispatch_restores_60hz() -> None:
    # Tpelec 0.2 s instead of 1 s so that the droop settles (to 1 mHz) within the test's 5 s
    events = [LoadStep(100 * MS, "ld", 1.4, 1.0), Redispatch(5 * NS, "dg", f_ref_hz=60.0)]
    sim = _dg_sim(GovernorMode.DROOP, events, tpelec=0.2)
    out = _run(sim, 4.995)
    # steady state of GGOV1 with Rselect = 1: ω_pu − 1 = −R·ΔPe, R = 0.04, ΔPe = 0.2 pu → −0.48 Hz (1 mHz)
    assert out.f_hz[0] == pytest.approx(60.0 * (1 - 0.04 * 0.2), abs=1e-3)
    out = _run(sim, 10.0)
    assert out.f_hz[0] == pytest.approx(60.0, abs=1e-3)
    assert out.pset_pu[0] == pytest.approx(0.7, abs=1e-3)  # the droop line now passes through 0.7 pu @ 60 Hz


def test_gfm_and_diesel_together() -> None:
    net = (NetworkBuilder().add_bus("g", V_LN).add_bus("d", V_LN).add_line("l", "g", "d", Z_LINE)
           .add_load("ld", "d", 150e3, 30e3, model=1).build())
    sim = _sim(net, [GfmSource("inv", "g", GfmParams(rated_power_va=200e3), p0_w=50e3),
                     DieselSource("dg", "d", DieselParams(rated_power_va=300e3, **FAST_GOV))],
               events=[LoadStep(100 * MS, "ld", 1.3, 1.0)], dt_ns=2 * MS)  # 2 ms as GridLAB-D's GFM autotest
    p0 = sim.outputs.p_pu.copy()
    out = _run(sim, 5.0)
    assert not out.collapsed
    assert out.f_hz[0] == pytest.approx(out.f_hz[1], abs=1e-3)  # synchronised (electromechanical swing left)
    dp = out.p_pu - p0
    # each unit sits on its own droop line: GFM Δf = −mp/2π·ΔP, diesel Δf = −60·R·ΔP (3 mHz: the diesel's
    # Pelec filter, 1 s, is still settling)
    assert out.f_hz[0] - 60 == pytest.approx(-3.77 / (2 * math.pi) * dp[0], abs=3e-3)
    assert out.f_hz[1] - 60 == pytest.approx(-60 * 0.04 * dp[1], abs=3e-3)


# ---- API -----------------------------------------------------------------------------------------------
def test_step_api_validation() -> None:
    net = NetworkBuilder().add_bus("b", V_LN).add_load("ld", "b", 60e3, 10e3).build()
    sim = _sim(net, [GfmSource("g", "b", GfmParams(rated_power_va=200e3))])
    with pytest.raises(TypeError, match="int"):
        sim.step(0.001)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="multiple of dt"):
        sim.step(1_500_000)
    sim.step(2 * MS)
    with pytest.raises(ValueError, match="past"):
        sim.step(3 * MS, GridInputs(events=[LoadStep(1 * MS, "ld", 2.0)]))
    with pytest.raises(ValueError, match="not a GFM"):
        sim.step(3 * MS, GridInputs(pset_pu={"nope": 0.1}))
    with pytest.raises(ValueError, match="PsetStep target"):
        sim.step(3 * MS, GridInputs(events=[PsetStep(5 * MS, "nope", 0.1)]))
    for bad, match in [(SwitchEvent(5 * MS, "nosuch", closed=False), "unknown switch"),
                       (LoadStep(5 * MS, "nosuch", 2.0), "unknown load"),
                       (LoadStep(5 * MS, "ld", -1.0), "finite and ≥ 0"),
                       (PsetStep(5 * MS, "g", float("nan")), "pset_pu")]:
        with pytest.raises(ValueError, match=match):  # rejected when scheduled, not when due
            sim.step(3 * MS, GridInputs(events=[bad]))
    assert sim.step(2 * MS).t_ns == 2 * MS  # zero-length step: outputs at the present time


def test_each_island_needs_a_swing_source() -> None:
    net = _two_region_net()
    net.set_switch("sw", False)
    gfm = GfmParams(rated_power_va=200e3)
    with pytest.raises(ValueError, match=r"\['g2'\] are in an island without a swing source"):
        _sim(net, [GfmSource("g1", "a", gfm), GfmSource("g2", "b", gfm, p0_w=10e3)])


def test_grid_needs_a_voltage_source() -> None:
    net = NetworkBuilder().add_bus("b", V_LN).build()
    with pytest.raises(ValueError, match="voltage source"):
        _sim(net, [GflSource("pv", "b", GflParams(rated_power_va=1e4), 0.5)])


def test_inputs_redispatch_gfl_and_diesel() -> None:
    net = (NetworkBuilder().add_bus("g", V_LN).add_bus("p", V_LN).add_line("l", "g", "p", Z_LINE)
           .add_load("ld", "p", 100e3, 20e3, model=1).build())
    sim = _sim(net, [DieselSource("dg", "g", DieselParams(rated_power_va=300e3, **FAST_GOV)),
                     GflSource("pv", "p", GflParams(rated_power_va=50e3), 0.8)])
    sim.step(10 * MS, GridInputs(gfl_p_ref_pu={"pv": 0.2}, diesel_f_ref_hz={"dg": 60.5}))
    out = _run(sim, 0.3)
    i = out.index("pv")
    assert out.p_pu[i] == pytest.approx(0.2, abs=2e-3)  # current loop Tif = 5 ms, PLL settled
    assert out.pset_pu[i] == 0.2
    assert sim.diesel.measurement(0).f_ref_hz == pytest.approx(60.5)
    with pytest.raises(ValueError, match="not a diesel"):
        sim.step(310 * MS, GridInputs(diesel_f_ref_hz={"pv": 60.0}))
    with pytest.raises(ValueError, match="not a GFL"):
        sim.step(310 * MS, GridInputs(gfl_p_ref_pu={"dg": 0.1}))


def test_pmax_overload_mitigation_holds_the_limit() -> None:
    """CERTS Pmax loop (kppmax 3, kipmax 30 defaults): its integral pushes the overloaded GFM's frequency down
    until it delivers exactly Pmax; the other GFM picks up the rest."""
    net = (NetworkBuilder().add_bus("b1", V_LN).add_bus("b2", V_LN).add_line("l", "b1", "b2", Z_LINE)
           .add_load("ld", "b2", 140e3, 20e3, model=1).build())
    g1 = GfmParams(rated_power_va=100e3, pmax=0.8)  # without the loop droop would load it to ~1.17 pu
    g2 = GfmParams(rated_power_va=200e3)
    sim = _sim(net, [GfmSource("g1", "b1", g1, p0_w=70e3), GfmSource("g2", "b2", g2)],
               events=[LoadStep(100 * MS, "ld", 2.0, 1.0)])
    out = _run(sim, 3.0)
    assert not out.collapsed
    assert out.p_pu[0] == pytest.approx(0.8, abs=1e-3)  # held at Pmax by the integral (1e-3 pu: settling)
    assert out.f_hz[0] == pytest.approx(out.f_hz[1], abs=1e-4)  # synchronised (0.1 mHz: settling)
    assert out.p_w.sum() == pytest.approx(280e3, rel=5e-3)  # the load is served (plus line losses)


@pytest.mark.parametrize("failure", ["not_converged", "exception"])
def test_solver_failure_during_the_run_is_a_collapse(failure: str) -> None:
    class FailsLater(NetworkSolver):
        calls = 0

        def solve(self, injections, *, energized, v0=None):
            FailsLater.calls += 1
            res = super().solve(injections, energized=energized, v0=v0)
            if FailsLater.calls < 50:
                return res
            if failure == "exception":
                raise RuntimeError("Factor is exactly singular")
            return type(res)(res.v, res.iterations, 1.0, False)

    net = NetworkBuilder().add_bus("b", V_LN).add_load("ld", "b", 60e3, 10e3).build()
    sim = GridSim(net, [GfmSource("g", "b", GfmParams(rated_power_va=200e3))], solver=FailsLater(net))
    out = _run(sim, 0.1)
    assert out.collapsed
    assert ("did not converge" if failure == "not_converged" else "singular") in out.collapse_reason
    assert 0 < out.collapse_t_ns < 100 * MS


def test_step_quiets_fp_errors_inside_and_restores_the_callers_state() -> None:
    """GridSim.step sets numpy's error state through numpy internals (cheaper than np.errstate): the caller's
    state, whatever it is, must be exactly as before afterwards."""
    net = NetworkBuilder().add_bus("b", V_LN).add_load("ld", "b", 20e3, 0.0, model=1).build()
    sim = _sim(net, [GfmSource("g", "b", GfmParams(rated_power_va=200e3))])
    for state in ("raise", "warn"):
        with np.errstate(all=state):
            before = np.geterr()
            sim.step(sim.outputs.t_ns + MS)
            assert np.geterr() == before


def test_the_step_report_names_the_events_applied_in_the_call() -> None:
    """`StepReport.events`: the scheduled events the call applied (those due in (t - dt, t] of each of its
    steps), in order, the very objects scheduled; none in a call that applies none."""
    first, second, third = LoadStep(100 * MS, "ld", 1.4, 1.0), Redispatch(100 * MS, "dg", f_ref_hz=60.0), \
        LoadStep(203 * MS, "ld", 1.0, 1.0)  # fmt: skip
    sim = _dg_sim(GovernorMode.ISOCHRONOUS, [third, first, second])
    assert sim.advance(95 * MS).events == ()
    rep = sim.advance(100 * MS)
    assert rep.events == (first, second) and rep.events[0] is first
    assert sim.advance(200 * MS).events == ()
    assert sim.advance(210 * MS).events == (third,)  # (due at 203 ms: applied in the step to 205 ms)
    late = LoadStep(300 * MS, "ld", 1.2, 1.0)
    assert sim.advance(300 * MS, GridInputs(events=[late])).events == (late,)
