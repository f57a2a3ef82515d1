"""GridSim against GridLAB-D 6.0 deltamode: a small GFM at its limits (Imax, Pmax, Qmax) beside a large one.

The islands of ``tests/data/gridlabd/ref_gfm_limits_p.glm`` and ``ref_gfm_limits_q.glm`` (a 500 kVA GFM at
``inverter_dyn`` defaults on bus1, the SWING bus; a 50 kVA GFM on bus2; one constant-PQ load) are rebuilt with
the real ``NetworkBuilder`` and ``NetworkSolver`` and simulated at 1 ms from t = 1 s (where GridLAB-D enters
deltamode) to 8 s; every stored sample (all 1 ms samples of 1-4 s, every 100 ms after) is compared.

- ``p``: the 50 kVA GFM at 0.9 pu with Pmax 1.0 pu and Imax 1.2 pu; the load steps by 6 pu of its rating.  The
  current limit binds at once (2.000-2.40 s, |I| = 1.2 pu), then the Pmax loop pulls P back to 1.0 pu.
- ``q``: the load (mostly reactive, +2.7 pu of Q) sits at the small GFM's bus at the end of a weaker feeder;
  Qmax 0.6 pu and Imax 0.9 pu.  The current limit binds from the step on and for good: the Qmax loop holds
  q at 0.6 pu while the voltage loop winds E up to E_max (1.25 pu, at ~2.9 s), then P returns to its droop value
  and Q takes the rest of the current (P priority, physics.md §11).
- ``dg`` and ``dg_slip`` (``ref_gfm_limits_dg*.glm``): the large GFM replaced by a 300 kVA diesel (DEGOV1 and SEXS
  at GridLAB-D's defaults, the SWING bus), the small GFM at 0.5 pu with Pmax 1.0 pu, load 90 + j15 → 150 + j36
  kVA.  The slow governor lets the frequency fall for ~3 s and the Pmax loop lags that fall by
  2π·ḟ/kipmax (physics.md §11.3).  With Imax 1.42 pu the GFM is current-limited 2.22-2.85 s and holds on
  (nadir 56.45 Hz); with Imax 1.40 pu it cannot deliver what the loop asks, its angle slips from ~3 s and the
  island's frequency falls to 46.24 Hz.  Both simulators land on the same side of that edge, and trace each
  other through the slip: the strict comparisons below cover t ≤ 2.9 s of ``dg_slip`` (until the slip), the
  outcome test the rest.

Tolerances.  Both simulators integrate the same equations with the same predictor-corrector; what differs is
their network solvers (NR to GridLAB-D's voltage tolerance against our fixed point to 1e-8 pu) and where each
stops re-applying the current limit (GridLAB-D's stored |I| lies within +6.4e-6/−1.24e-4 pu of Imax while
limited, ours at most Imax·(1 + 1e-7) at each solution).  Such differences move a sample by ≤ 1e-4 pu of power,
but where a limit engages or releases a step earlier or later the trajectories part by one step's change
(~1 mHz, ~1e-3 pu at the fastest).  The bounds below leave about 3x the measured worst case, and each lies far
below what applying the limit only at the previous solve's voltage, before the solve, gives on case ``p``
(96 mHz, 0.106 pu of P, 0.098 pu of |I|; physics.md §11.5).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

from grid.devices import DieselParams, GfmParams
from grid.devices.governor import GovernorType
from grid.network import Network, NetworkBuilder
from grid.sim import DieselSource, GfmSource, GridSim, LoadStep
from grid.solver import NetworkSolver

DATA = Path(__file__).parents[1] / "data" / "gridlabd"
V_LN = 277.1363  # GLM nominal_voltage
S1, S2, S_DG = 500e3, 50e3, 300e3
NS = 1_000_000_000
MS = 1_000_000

@dataclass(frozen=True)
class Case:
    name: str
    second: str  # the other source: "inv1" (the 500 kVA GFM) or "dg1" (the 300 kVA diesel), on bus1
    z_ohm_per_mile: complex  # lc1, every phase, no mutuals
    load_bus: str
    load_to: tuple[float, float]  # W, var after the step at 2 s (from 90 kW + j15 kvar)
    p0_w: float  # inv2's Pref
    inv2: GfmParams
    t_end_s: float
    t_strict_s: float  # end of the window of the sample-by-sample comparisons
    s1_va: float  # rating of the other source


CASES = {
    "p": Case("ref_gfm_limits_p", "inv1", 0.05 + 0.05j, "bus3", (390e3, 60e3), 45e3,
              GfmParams(rated_power_va=S2, pmax=1.0, imax=1.2), 8.0, 8.0, S1),
    "q": Case("ref_gfm_limits_q", "inv1", 0.15 + 0.3j, "bus2", (120e3, 150e3), 25e3,
              GfmParams(rated_power_va=S2, qmax=0.6, imax=0.9), 8.0, 8.0, S1),
    "dg": Case("ref_gfm_limits_dg", "dg1", 0.05 + 0.05j, "bus3", (150e3, 36e3), 25e3,
               GfmParams(rated_power_va=S2, pmax=1.0, imax=1.42), 10.0, 10.0, S_DG),
    # strict window until 2.9 s, where the slip sets in: from 2.93 s our limited current falls up to 1.2e-3 pu
    # below Imax where GridLAB-D's stays at Imax (`test_slip_current_stays_at_imax`)
    "dg_slip": Case("ref_gfm_limits_dg_slip", "dg1", 0.05 + 0.05j, "bus3", (150e3, 36e3), 25e3,
                    GfmParams(rated_power_va=S2, pmax=1.0, imax=1.40), 8.0, 2.9, S_DG),
}


def _sim(case: Case, max_pole_slip_deg: float | None = None) -> GridSim:
    """The case's island; the loss-of-synchronism collapse is off unless asked for (GridLAB-D steps on through
    a slip, and the comparisons follow it there)."""
    z = np.eye(3) * case.z_ohm_per_mile * 1000.0 / 5280.0  # 1000 ft lines
    built = (
        NetworkBuilder()
        .add_bus("bus1", V_LN).add_bus("bus2", V_LN).add_bus("bus3", V_LN)
        .add_line("l13", "bus1", "bus3", z).add_line("l23", "bus2", "bus3", z)
        .add_load("load", case.load_bus, 90e3, 15e3, model=1)  # 3 × (30 kW + j5 kvar) constant PQ
        .build()
    )
    # GridLAB-D's constant_power load stays constant power at any voltage; ours follows OpenDSS and turns
    # towards constant impedance below vminpu (0.95 by default), which case q (0.87 pu at the load) and the
    # slip of case dg_slip pass
    net = Network([(b, V_LN, (1, 2, 3)) for b in ("bus1", "bus2", "bus3")], built.branches,
                  [replace(ld, vminpu=0.3, vlowpu=0.2) for ld in built.loads])
    # bus1 is the GLM's SWING bus: the other source's output comes from the power flow
    other = (GfmSource("inv1", "bus1", GfmParams(rated_power_va=S1)) if case.second == "inv1" else
             DieselSource("dg1", "bus1", DieselParams(rated_power_va=S_DG, governor_type=GovernorType.DEGOV1)))
    return GridSim(
        net,
        [other, GfmSource("inv2", "bus2", case.inv2, p0_w=case.p0_w, q0_var=0.0)],
        solver=NetworkSolver(net),
        t0_ns=1 * NS,
        events=[LoadStep(2 * NS, "load", case.load_to[0] / 90e3, case.load_to[1] / 15e3)],
        max_pole_slip_deg=max_pole_slip_deg,
    )


@functools.cache
def _run_case(key: str) -> tuple[Case, np.ndarray, np.ndarray]:
    """Our samples at the reference's times and the reference (t ≥ 1 s): columns t, f1, f2, P1, P2, Q1, Q2, |I2|
    (largest phase, pu), E2 (pu), limited2 (0/1); 1 the other source, 2 the small GFM."""
    case = CASES[key]
    ref = np.genfromtxt(DATA / f"{case.name}.csv", delimiter=",", names=True)
    ref = ref[ref["t_s"] >= 1.0]
    want = set(np.rint(ref["t_s"] * 1000).astype(int).tolist())
    sim = _sim(case)
    g = sim.gfm
    i1, i2, k2 = sim.names.index(case.second), sim.names.index("inv2"), g.names.index("inv2")

    def row(t_s: float) -> tuple[float, ...]:
        o = sim.outputs
        v = sim.voltages()[g.nodes[k2]]
        i_pu = np.abs(g.i_norton[k2] - g.yf[k2] * v).max() / g.i_base[k2]
        return (t_s, o.f_hz[i1], o.f_hz[i2], o.p_w[i1], o.p_w[i2], o.q_var[i1], o.q_var[i2], i_pu, g.e_mag[k2],
                float(g.limited[k2]))

    mine = [row(1.0)]
    for k in range(1001, round(case.t_end_s * 1000) + 1):
        out = sim.step(k * MS)
        assert not out.collapsed, out.collapse_reason
        if k in want:
            mine.append(row(out.t_ns / NS))
    return case, np.array(mine), ref


@pytest.fixture(scope="module", params=list(CASES))
def run(request) -> tuple[Case, np.ndarray, np.ndarray]:
    return _run_case(request.param)


def _col(case: Case, quantity: str) -> str:
    """The reference column of the other source: f, P or Q."""
    return {"f": f"f_{case.second}_Hz", "P": f"P_{case.second}_W", "Q": f"Q_{case.second}_VAr"}[quantity]


def _win(case: Case, ref: np.ndarray) -> np.ndarray:
    """The samples of the strict comparison window."""
    return ref["t_s"] <= case.t_strict_s + 1e-9


def _ref_i(ref: np.ndarray) -> np.ndarray:
    return np.max([ref["Ia_inv2_pu"], ref["Ib_inv2_pu"], ref["Ic_inv2_pu"]], axis=0)


def test_same_time_grid(run) -> None:
    _, mine, ref = run
    np.testing.assert_allclose(mine[:, 0], ref["t_s"], atol=1e-9)


def test_initial_power_flow_matches(run) -> None:
    case, mine, ref = run
    # the other source is the swing: its output of the initial power flow, NR vs fixed point, < 0.01 %
    np.testing.assert_allclose(mine[0, 3], ref[_col(case, "P")][0], rtol=1e-4)


def _at_limit(case: Case, i_pu: np.ndarray) -> np.ndarray:
    # "at the limit": within 3e-4 pu of Imax.  GridLAB-D re-limits at every NR iterate, converged or not, and never
    # scales a current back up, so an iterate that undershoots the final voltage leaves |I| a little under Imax
    # (down to Imax − 1.2e-4 pu in case q, 2.005-2.03 s); ours re-limits at converged solutions only
    return i_pu > case.inv2.imax - 3e-4


def test_limits_act_in_both(run) -> None:
    """The case does what it is for: the current limit binds in GridLAB-D and in ours over the same samples, and
    Pmax (case p), Qmax and E_max (case q) or the recovery (case dg) ends up holding the output."""
    case, mine, ref = run
    w = _win(case, ref)
    theirs, ours = _at_limit(case, _ref_i(ref))[w], _at_limit(case, mine[:, 7])[w]
    assert theirs.sum() >= 300  # ≥ 0.3 s of 1 ms samples
    # the same samples, up to one step at each engagement or release
    assert (theirs != ours).sum() <= 2, np.flatnonzero(theirs != ours)
    # our limiter's flag is up wherever the current sits at Imax
    assert (mine[w][ours, 9] > 0.5).all()
    late = ref["t_s"] >= 6.0
    if case.name == "ref_gfm_limits_p":
        np.testing.assert_allclose(ref["P_inv2_W"][late], case.inv2.pmax * S2, rtol=1e-4)
        np.testing.assert_allclose(mine[late, 4], case.inv2.pmax * S2, rtol=1e-4)
    elif case.name == "ref_gfm_limits_q":
        # still current-limited at the end, E at E_max (the voltage loop wound up)
        assert theirs[late[w]].all() and ours[late[w]].all()
        np.testing.assert_allclose(ref["E_inv2_pu"][late], case.inv2.e_max, rtol=1e-9)
        np.testing.assert_allclose(mine[late, 8], case.inv2.e_max, rtol=1e-9)
        i_qmax = np.flatnonzero((ref["t_s"] >= 2.3) & (ref["t_s"] <= 2.6))
        np.testing.assert_allclose(ref["Q_inv2_VAr"][i_qmax], case.inv2.qmax * S2, rtol=0.01)
    elif case.name == "ref_gfm_limits_dg":
        # released (2.85 s) long before the nadir (4.93 s), the GFM in synchronism with the diesel throughout
        assert not theirs[ref["t_s"][w] >= 3.0].any() and not ours[ref["t_s"][w] >= 3.0].any()
        assert (ref["P_inv2_W"][ref["t_s"] >= 2.0] > 0.5 * S2).all() and (mine[ref["t_s"] >= 2.0, 4] > 0.5 * S2).all()


def test_current_magnitude(run) -> None:
    """|I| of the small GFM: never above Imax at the solved voltage (ours within 1e-6 of it, GridLAB-D 1e-5); the
    trace within 3e-4 pu (measured ≤ 1.2e-4 pu, GridLAB-D's NR path under the limit, see `_at_limit`), 1e-3 pu
    in case p (measured 3.8e-4 pu, in the step where its limit releases), 5e-3 pu beside the diesel (measured
    1.8e-3 pu, in the electromechanical swing just before the limit engages)."""
    case, mine, ref = run
    w = _win(case, ref)
    assert mine[:, 7].max() <= case.inv2.imax * (1 + 1e-6)
    assert _ref_i(ref).max() <= case.inv2.imax * (1 + 1e-5)
    tol = {"inv1": 1e-3 if case.name == "ref_gfm_limits_p" else 3e-4, "dg1": 5e-3}[case.second]
    dev = np.abs(mine[w, 7] - _ref_i(ref)[w])
    assert dev.max() < tol, f"max |ΔI| {dev.max():.2e} pu at t = {mine[w][dev.argmax(), 0]} s"


def test_nadir(run) -> None:
    """Nadir of both sources' frequencies after the load step (in the window): within 1 mHz (5 mHz beside the
    diesel, the tolerance of its own reference, test_degov1_gridlabd; measured 0.06 mHz), and where it is a dip
    below the final value at the same sample (± 2 ms)."""
    case, mine, ref = run
    t = ref["t_s"]
    sel = (t >= 2.0) & _win(case, ref)
    tol = 1e-3 if case.second == "inv1" else 5e-3
    for col, name in ((1, _col(case, "f")), (2, "f_inv2_Hz")):
        ours, theirs = mine[sel, col].min(), ref[name][sel].min()
        assert abs(ours - theirs) < tol, f"{name} nadir {ours:.6f} vs GridLAB-D {theirs:.6f} Hz"
        if theirs < ref[name][sel][-1] - 1e-3:
            assert abs(t[sel][np.argmin(mine[sel, col])] - t[sel][np.argmin(ref[name][sel])]) <= 2e-3


def test_steady_state(run) -> None:
    """At the end (8 s; 10 s beside the diesel, still recovering at DEGOV1's pace): frequencies within 0.1 mHz
    (1 mHz beside the diesel, as test_degov1_gridlabd; measured 0.0015 mHz), P and Q of the small GFM within
    1e-4 pu (measured ≤ 1.6 var): the same fixed point, to the two solvers' tolerances.  Not for dg_slip, whose
    end lies after the slip (`test_slip_outcome`)."""
    case, mine, ref = run
    if case.t_strict_s < case.t_end_s:
        pytest.skip("no steady state to compare: the run ends after the slip")
    tol = 1e-4 if case.second == "inv1" else 1e-3
    np.testing.assert_allclose(mine[-1, 1:3], [ref[_col(case, "f")][-1], ref["f_inv2_Hz"][-1]], atol=tol)
    np.testing.assert_allclose(mine[-1, [4, 6]], [ref["P_inv2_W"][-1], ref["Q_inv2_VAr"][-1]], atol=1e-4 * S2)


def test_frequency_trace(run) -> None:
    """Every stored sample of both frequencies in the window within 1 mHz (measured ≤ 0.29 mHz, where case p's
    limit releases), 5 mHz beside the diesel (measured 1.3 mHz in the 3.5 Hz dip of case dg)."""
    case, mine, ref = run
    w = _win(case, ref)
    tol = 1e-3 if case.second == "inv1" else 5e-3
    dev = np.abs(mine[w, 1:3] - np.column_stack([ref[_col(case, "f")][w], ref["f_inv2_Hz"][w]]))
    assert dev.max() < tol, f"max deviation {dev.max() * 1e3:.3f} mHz at t = {mine[w][dev.argmax() // 2, 0]} s"


def test_power_traces(run) -> None:
    """P and Q in the window: of the small GFM within 0.2 % of its rating (measured ≤ 0.04 %, 20 W), 0.5 % beside
    the diesel (measured 0.18 %); of the large GFM within 0.02 % of its rating (the same watts), of the diesel
    0.5 % (as test_degov1_gridlabd; measured 0.22 %, in its electromechanical swing)."""
    case, mine, ref = run
    w = _win(case, ref)
    tol2, tol1 = (2e-3, 2e-4) if case.second == "inv1" else (5e-3, 5e-3)
    np.testing.assert_allclose(mine[w][:, [4, 6]], np.column_stack([ref["P_inv2_W"][w], ref["Q_inv2_VAr"][w]]),
                               rtol=0, atol=tol2 * S2)
    np.testing.assert_allclose(mine[w][:, [3, 5]],
                               np.column_stack([ref[_col(case, "P")][w], ref[_col(case, "Q")][w]]),
                               rtol=0, atol=tol1 * case.s1_va)


def test_emf_trace(run) -> None:
    """The droop's EMF magnitude E of the small GFM (its voltage loop winding up against the limit in case q)
    within 1e-3 pu in the window (measured ≤ 1.5e-4 pu)."""
    case, mine, ref = run
    sel = (ref["t_s"] >= 1.001) & _win(case, ref)  # (GridLAB-D reports E = 0 before its first deltamode pass)
    np.testing.assert_allclose(mine[sel, 8], ref["E_inv2_pu"][sel], rtol=0, atol=1e-3)


def test_slip_outcome() -> None:
    """Imax 1.40 pu beside the diesel: the GFM loses synchronism in both simulators, and they trace each other
    through the slip.  Its P reverses at the same sample (3.104 s) and reaches its minimum (−1.23 pu, 3.181 s)
    within 2 ms; the diesel's frequency falls to 46.24 Hz, nadir within 5 mHz (measured 1.7 mHz) and 2 ms, and
    stays within 20 mHz of GridLAB-D's to 8 s (measured 11 mHz; the GFM's own droop frequency, which moves by
    Hz per 100 ms in the slip, within 0.1 Hz, measured 77 mHz).  A slip amplifies the small differences left
    before it (`test_slip_current_stays_at_imax`)."""
    _, mine, ref = _run_case("dg_slip")
    t = ref["t_s"]
    p_ours, p_theirs = mine[:, 4] / S2, ref["P_inv2_W"] / S2
    assert p_ours.min() < -1.0 and p_theirs.min() < -1.0
    assert abs(t[np.argmax(p_ours < 0)] - t[np.argmax(p_theirs < 0)]) <= 2e-3
    assert abs(t[p_ours.argmin()] - t[p_theirs.argmin()]) <= 2e-3 and abs(p_ours.min() - p_theirs.min()) < 0.01
    f_ours, f_theirs = mine[:, 1], ref["f_dg1_Hz"]
    assert f_theirs.min() < 47.0 and abs(f_ours.min() - f_theirs.min()) < 5e-3
    assert abs(t[f_ours.argmin()] - t[f_theirs.argmin()]) <= 2e-3
    assert np.abs(f_ours - f_theirs).max() < 0.02
    assert np.abs(mine[:, 2] - ref["f_inv2_Hz"]).max() < 0.1


def test_the_edge_lies_between_imax_1_40_and_1_42() -> None:
    """The same island with Imax 1.42 pu holds on in both simulators (its diesel nadir 56.45 Hz) and with 1.40 pu
    slips in both (46.24 Hz)."""
    for key, slips in (("dg", False), ("dg_slip", True)):
        _, mine, ref = _run_case(key)
        for f in (mine[:, 1], ref["f_dg1_Hz"]):
            assert (f.min() < 50.0) == slips, (key, f.min())


def test_the_slip_collapses_the_run_where_gridlabds_own_angle_passes_one_turn() -> None:
    """With the loss-of-synchronism check on (its default, 360°) dg_slip collapses, and dg runs to its end.  The
    collapse comes within 2 ms of the sample at which GridLAB-D's trace, integrated the same way (∫ 2π (f_dg1 −
    f_inv2) dt over its 1 ms samples), passes one turn (measured: the same sample, 3.201 s); in dg GridLAB-D's
    angle stays within 14°."""
    ref = np.genfromtxt(DATA / f"{CASES['dg_slip'].name}.csv", delimiter=",", names=True)
    ref = ref[ref["t_s"] >= 1.0]
    dt = np.diff(ref["t_s"], prepend=1.0)
    angle = np.cumsum(2.0 * np.pi * (ref["f_dg1_Hz"] - ref["f_inv2_Hz"]) * dt)
    t_theirs = ref["t_s"][np.argmax(np.abs(angle) > 2.0 * np.pi)]
    assert (np.abs(angle) > 2.0 * np.pi).any() and 3.0 < t_theirs < 4.0
    sim = _sim(CASES["dg_slip"], max_pole_slip_deg=360.0)
    rep = sim.advance(8 * NS)
    assert rep.collapse_cause == "loss_of_synchronism", rep.collapse_reason
    assert abs(rep.collapse_t_ns / NS - t_theirs) <= 2e-3, (rep.collapse_t_ns / NS, t_theirs)
    held = _sim(CASES["dg"], max_pole_slip_deg=360.0)
    assert not held.advance(10 * NS).collapsed


@pytest.mark.xfail(strict=True, reason=(
    "in the slip (from 2.93 s) our limited current falls up to 1.2e-3 pu below Imax (1.3988 pu at 3.0 s) where "
    "GridLAB-D's stays within Imax + 6e-6 pu. Mechanism not identified: within the step the solve moves the "
    "terminal voltage so that the current limited at the previous voltage drops, and our limit (like GridLAB-D's "
    "code) never raises it again; a variant that also raised a limited current back to Imax after each solve "
    "keeps |I| at Imax here but moves the slip 1.7 Hz away from GridLAB-D's (against 11 mHz), so that is not "
    "GridLAB-D's behaviour either. GridLAB-D's NR iterates, which decide its final current, are not recorded."))
def test_slip_current_stays_at_imax() -> None:
    """Where GridLAB-D's current is at Imax in 2.9-3.0 s of dg_slip, ours is within 3e-4 pu of it."""
    case, mine, ref = _run_case("dg_slip")
    t = ref["t_s"]
    sel = (t > 2.9) & (t <= 3.0) & _at_limit(case, _ref_i(ref))
    assert sel.sum() > 50
    assert (np.abs(mine[sel, 7] - _ref_i(ref)[sel]) < 3e-4).all()
