# Paper Section IV-B, "performance of DAC during system transients" (Table I row 1): 2 diesel generators
# (2 MVA), 3 grid-forming inverters (1.3 MVA) and 2 grid-following PV inverters (220 kVA) in Microgrids 2 and 3.
# Islanding at t = 1 s leaves MG2+MG3 networked with Region 4 disconnected (frequency rises); Region 4 is
# energised from MG3 at t = 12 s (frequency dips). Safe band 59.9-60.1 Hz. No secondary control in this case:
# the GFM set-points stay at their pre-disturbance dispatch unless the DAC moves them.
#
# Network: shipped IEEE 123-node feeder, partition "grouping A" of ieee123-microgrids.md (a GUESS): MG2 = the
# 67-100 block behind Sw4 (60-160), MG3 = 101-114 behind Sw5 (97-197), Region 4 = 35-51 behind Sw3 (18-135),
# tie Sw7 (151-300) from MG3 to Region 4. DER placement P2 of that document ("DERs only in MG2 and MG3, as the
# paper's case studies use them"), which is exactly the paper's IV-B mix.
#
# Islanding, APPROXIMATED (GridSim has no stiff substation source yet): before 1 s the networked MG2+MG3 also
# supply the 52-66 block of MG1 (550 kW / 300 kvar, through Sw4; Sw1 and Sw2 open), standing in for the power
# they exported to the feeder while grid-connected. At 1 s Sw4 opens: that load is lost (the paper's
# "generation-load imbalance ... reduced load for the generation resources") and the block goes dark.
#
# Run: `cosim run scenarios/transients.yaml` (with DAC), `--no-dac`, or `--compare`.
name: transients
description: IEEE 123 networked MG2+MG3 (2 DGs, 3 GFMs, 2 GFLs), islanding 1 s, Region 4 pick-up 12 s.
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
  dac-gfm1:
    kind: dac
    period: 1ms               # every grid step
    params: &dac
      gfm: gfm1
      p_star0: 0.5            # no secondary in IV-B: P* is the dispatch throughout
      f_min: 59.9             # the paper's IV-B band
      f_max: 60.1
      q: 3
      alpha: 10.0             # Hz^-2, physics.md §7(c): monotone for alpha*e^2 <= 1, i.e. e <= 0.32 Hz beyond
                              # the band (the no-DAC run goes 0.22 Hz beyond it); docs/scenarios.md
      m_p: 0.6                # = dac.mp_hz_from_rad(3.77), the GFMs' droop
  dac-gfm2:
    kind: dac
    params: {<<: *dac, gfm: gfm2}
  dac-gfm3:
    kind: dac
    params: {<<: *dac, gfm: gfm3}
