# Paper Section IV-D, "cyber-attack resilience with DAC" (Table I row 3): the IV-B system and disturbances
# (islanding at 1 s, Region 4 pick-up at 12 s; see scenarios/transients.yaml for the network, DER placement and
# the islanding approximation) with the consensus secondary control of the paper's ref. (Singhal et al. 2022;
# our implementation: docs/secondary-control.md) dispatching the three GFMs, and an attacker between the
# secondary and the inverters masking the set-points of GFM#2 and GFM#3 from t = 2 s to 16 s.
#
# Signal chain per GFM: grid/gfm/<g> -> secondary -> secondary/pset/<g> -> attacker -> attacker/pset/<g> ->
# dac-<g> -> dac-<g>/pset -> grid. Without DAC (`--no-dac`) the DAC agents forward P* unchanged.
#
# Attack model: `mask` forwards the value last seen before t = 2 s for the targets, whatever the secondary
# sends. The paper's attacker sends "the pre-disturbance (nominal) set-points"; with the islanding at 1 s our
# mask holds the set-points the secondary had reached 1 s after it (the attacker's `mask` semantics), which is
# the nearest mode available. Secondary agents: the 3 GFMs only (the GFLs run at available PV power and cannot
# be dispatched up); ring graph, GFM#1 pinned to 60 Hz, Ts = 100 ms, gains c_f = 4 pu/(Hz s), c_p = 2 /s (the
# controller's documented defaults).
name: cyber_attack
description: IV-B system with consensus secondary; GFM#2/#3 set-points masked 2-16 s; islanding 1 s, Region 4 pick-up 12 s.
stop_time: 20s
seed: 1
timeout: 120s             # join and step timeout: start-up on a loaded 2-core machine took > 60 s
meta:
  analysis:
    band_hz: [59.9, 60.1]     # the paper's IV-B safe limits
    first_event_s: 1.0        # band_violation_s counts from the islanding
    uf2_hz: 56.5
    freq_sources: [gfm, diesel]   # sources' own frequencies; bus FM_SIMPLE spikes on switching phasor jumps
federates:
  grid:
    kind: grid
    period: 1ms               # GridLAB-D deltamode step used in the paper's co-simulation
    params:
      feeder: ieee123
      switches: {Sw1: false, Sw2: false, Sw3: false, Sw4: true, Sw5: true, Sw7: false}   # see header
      diesel:
        # 2 x 1000 kVA (the paper's 2 MVA), one per microgrid (placement P2: bus 76 = largest load of the
        # feeder, bus 108 = near the 151-300 tie). GGOV1 core with PNNL's IEEE-123 microgrid autotest gains
        # (physics.md §2.3), droop on Pelec with R = 4 % (GridLAB-D default), H = 0.7 s. dg1 is the swing unit
        # of the initial power flow.
        dg1: {bus: "76", rating_kva: 1000, p0_kw: null,
              params: &gov {kpgov: 5.0, kigov: 10.0, tact: 0.05, tb: 0.01, tc: 0.2, ropen: 50.0, rclose: -50.0}}
        dg2: {bus: "108", rating_kva: 1000, p0_kw: 550, params: *gov}
      gfm:
        # 500 + 400 + 400 kVA = 1.3 MVA (placement P2), CERTS droop with GridLAB-D defaults (mp 3.77 rad/s/pu
        # = 1 % = 0.6 Hz/pu, Pmax/Pmin overload mitigation at 1.5/0 pu), dispatched at 0.5 pu so the DAC has
        # room both ways (the paper does not give the dispatch).
        gfm1: {bus: "93", rating_kva: 500, p0_kw: 250}
        gfm2: {bus: "100", rating_kva: 400, p0_kw: 200}
        gfm3: {bus: "105", rating_kva: 400, p0_kw: 200}
      gfl:
        # 120 + 100 kVA = 220 kVA of PV at available power (1 pu), IEEE 1547-2018 Category II ride-through.
        gfl1: {bus: "89", rating_kva: 120, p_ref_pu: 1.0}
        gfl2: {bus: "101", rating_kva: 100, p_ref_pu: 1.0}
      events:
        - {at: 1s, switch: Sw4, closed: false, note: islanding - the networked MG2+MG3 lose the 52-66 block}
        - {at: 12s, switch: Sw7, closed: true, note: Region 4 energised from MG3}
      monitor_buses: ["76", "105"]   # MG2 and MG3 (Region 4's bus frequency spikes on its energisation step)
  secondary:
    kind: secondary
    period: 100ms             # consensus Ts (slower than primary and DAC, as in the paper)
    params:
      agents:
        - {name: gfm1, rating_kva: 500, kind: gfm, p_star0: 0.5}
        - {name: gfm2, rating_kva: 400, kind: gfm, p_star0: 0.5}
        - {name: gfm3, rating_kva: 400, kind: gfm, p_star0: 0.5}
      edges: [[gfm1, gfm2], [gfm2, gfm3], [gfm3, gfm1]]
      leaders: {gfm1: 1.0}
  attacker:
    kind: attacker
    period: 1ms               # wakes 1 ms after each secondary message
    params:
      agents: [gfm1, gfm2, gfm3]
      targets: [gfm2, gfm3]   # the paper attacks GFM#2 and GFM#3, not GFM#1
      mode: mask
      start: 2s
      end: 16s
  dac-gfm1:
    kind: dac
    period: 1ms               # every grid step
    params: &dac
      gfm: gfm1
      pstar_key: attacker/pset/gfm1
      p_star0: 0.5            # until the first P* arrives
      f_min: 59.9             # the paper's IV-B band
      f_max: 60.1
      q: 3
      alpha: 10.0             # Hz^-2, physics.md §7(c): monotone for alpha*e^2 <= 1, i.e. e <= 0.32 Hz beyond
                              # the band (the no-DAC run goes 0.22 Hz beyond it); docs/scenarios.md
      m_p: 0.6                # = dac.mp_hz_from_rad(3.77), the GFMs' droop
  dac-gfm2:
    kind: dac
    params: {<<: *dac, gfm: gfm2, pstar_key: attacker/pset/gfm2}
  dac-gfm3:
    kind: dac
    params: {<<: *dac, gfm: gfm3, pstar_key: attacker/pset/gfm3}
