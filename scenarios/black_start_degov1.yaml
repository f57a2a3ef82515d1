# REFERENCE-DEFAULTS VARIANT of scenarios/black_start.yaml (which stays the baseline): the same network,
# resources, events and DAC, with every diesel's governor on DEGOV1 at GridLAB-D 6.0's `diesel_dg` defaults
# (R 0.05 on the throttle, T1 0.2 s, T2 0.3 s, T3 0.5 s, K 0.8, T4 1.0 s, T5 0.1 s, T6 0.2 s, TD 0.01 s,
# TMIN 0 / TMAX 1 pu torque; overload_limit 1.25 pu; docs/physics.md §2). Nothing is calibrated. The paper ran
# GridLAB-D and does not publish its diesel data, so this asks: does the simulator's own diesel, untouched,
# give the paper's IV-C sequence (GFL trips and collapse without DAC, none with)?
#
# DEGOV1's governor is integral-dominated and slow (about 25 s droop time constant at these values), so the
# islanding and the pick-up both move the frequency far more than the baseline's GGOV1 units do. What happens,
# with and without DAC and with the ideal set-point policy, and against the GFM's rating (the axis of Fig. 9):
# docs/results.md "The black start at GridLAB-D's DEGOV1 defaults".
#
# Nothing else differs (tests/integration/test_scenarios.py::test_degov1_variant_differs_in_the_governor_only).
#
# --- the baseline's own notes follow ---
# Paper Section IV-C, "black start assist": Microgrids 2 and 3 (networked) re-energise Region 4 at t = 12 s.
# Resource mix of the paper's Table I for this case: 3 diesel generators, 1 grid-forming inverter (GFM#2, a
# 75 kVA reserve in Microgrid 3) and 3 grid-following PV inverters complying with IEEE 1547-2018.
#
# Network: the shipped IEEE 123-node feeder, partition "grouping A" of ieee123-microgrids.md (a GUESS; the
# paper does not publish its buses): MG2 = the 67-100 block behind Sw4 (60-160), MG3 = the 101-114 block
# behind Sw5 (97-197), Region 4 = the 35-51 block behind Sw3 (18-135), picked up from MG3 through the normally
# open tie Sw7 (151-300). Region 4 carries 755 kW / 470 kvar = 889 kVA nominal (the paper: 920 kVA).
#
# Islanding at t = 2 s, APPROXIMATED: GridSim has no stiff substation source yet, so the grid-connected state
# cannot be simulated. Before 2 s the networked MG2+MG3 also supply the 52-66 block of MG1 (550 kW / 300 kvar,
# reached through Sw4 with Sw2 13-152 and Sw1 open), standing in for the power the microgrids exported to the
# feeder before islanding. At 2 s Sw4 opens: the microgrids lose that load (the generation-load imbalance of
# the paper) and the frequency rises by droop. The 52-66 block is then de-energised (no source of its own).
# Everything else of MG1 (substation side) is de-energised throughout.
#
# At 8 s every diesel is re-dispatched to 60 Hz (speed reference to 60 Hz, the droop line moved through the
# present output: `grid.devices.diesel.DieselBank.redispatch`), the paper's "DGs re-dispatched to bring the
# frequency of microgrids 2 and 3 to the nominal 60 Hz". At 12 s Sw7 closes and Region 4 is picked up in one
# step (no cold-load inrush model: static ZIP loads).
#
# Without DAC the frequency dips after the pick-up; with DAC the GFM's set-point is raised as soon as the
# frequency leaves the safe band. Run: `cosim run scenarios/black_start.yaml` (with DAC) and
# `... --no-dac`, or `--compare` for both in one figure.
name: black_start_degov1
description: black_start with every diesel on DEGOV1 at GridLAB-D's defaults (the paper's simulator), nothing else changed.
stop_time: 20s
seed: 1
timeout: 120s             # join and step timeout: start-up on a loaded 2-core machine took > 60 s
recorder_nice: 19         # CPU priority: the DAC agent (nice 10, below) yields to the grid federate, which every
                          # step waits for, and the recorder (never waited for) yields to both. A niced recorder
                          # runs on the grid's CPU (own_core, below), so it works while the grid waits instead of
                          # beside it: bench/RESULTS_recording.md, "The recorder's CPU". 0 = normal priority.
                          # (recorder_idle: true, opt-in: see docs/design.md "Recording".)
meta:
  analysis:
    band_hz: [59.5, 60.5]     # same as the DAC's safe band below
    first_event_s: 2.0        # band_violation_s counts from here (the islanding)
    uf2_hz: 56.5              # IEEE 1547-2018 UF2 threshold (0.16 s clearing)
    freq_sources: [gfm, diesel]   # "system frequency" = the sources' own frequencies (bus FM_SIMPLE spikes on
                                  # the phasor jump at switching, e.g. 77 Hz at Region 4's first energised step)
federates:
  grid:
    kind: grid
    period: 1ms               # GridLAB-D deltamode step used in the paper's co-simulation
    own_core: true            # the grid's main thread gets a CPU to itself (and the niced recorder), all other threads share the rest:
                              # faster on a 2-core machine (bench/RESULTS.md, "Runtime choices"; ignored on 1 CPU)
    params:
      feeder: ieee123
      switches:
        Sw1: false            # substation breaker open: no stiff source in GridSim (see header)
        Sw2: false            # 13-152: keeps the 1-34 block (rest of MG1) off; the 52-66 block hangs on MG2
        Sw3: false            # 18-135: Region 4 separated from MG1 (the paper: "Region 4 disconnected")
        Sw4: true             # 60-160: MG2 feeds the 52-66 block until the islanding event
        Sw5: true             # 97-197: MG2 and MG3 networked throughout
        Sw7: false            # 151-300 tie (MG3 - Region 4), open until the pick-up
      diesel:
        # THIS VARIANT: DEGOV1 at GridLAB-D's defaults on every DG (see the header); the baseline's GGOV1 notes:
        # 3 DGs, 2.1 MVA in all. Dispatched so that after islanding they hold about 1.0 MVA of headroom (the
        # paper's "DGs providing an additional 997 kVA of backup"). dg1 is the swing unit of the initial power
        # flow (takes up the balance). Governor: GGOV1 core with the gains of PNNL's IEEE-123 microgrid autotest
        # (physics.md §2.3: Kpgov 5, Kigov 10, Tact 0.05, Tb 0.01, Tc 0.2, ropen/rclose ±50); the GridLAB-D
        # create() defaults (ropen 0.1 pu/s) are a slow gas-turbine valve, not a diesel. Droop mode on Pelec
        # (R = 4 %, GridLAB-D default) so that "re-dispatch to 60 Hz" is meaningful (isochronous units would
        # return to 60 Hz by themselves). H = 0.7 s (GridLAB-D default, also used by the PNNL example).
        dg1: {bus: "76", rating_kva: 1000, p0_kw: null,
              # REFERENCE DEFAULTS: DEGOV1 at GridLAB-D's diesel_dg defaults (baseline: GGOV1, PNNL gains)
              params: &gov {governor_type: degov1,    # every value below is GridLAB-D's default (Degov1Params)
                            degov1: {r: 0.05, t1: 0.2, t2: 0.3, t3: 0.5, k: 0.8, t4: 1.0, t5: 0.1, t6: 0.2,
                                     td: 0.01, tmin: 0.0, tmax: 1.0}}}
        dg2: {bus: "86", rating_kva: 600, p0_kw: 450, params: *gov}     # MG2, mid-feeder 3-phase bus
        dg3: {bus: "108", rating_kva: 500, p0_kw: 350, params: *gov}    # MG3, near the 151-300 tie
      gfm:
        # GFM#2 of the paper: a 75 kVA reserve in MG3 ("Region 3"), CERTS droop with GridLAB-D defaults
        # (mp 3.77 rad/s/pu = 1 %, i.e. 0.6 Hz/pu), Pmax = 1 pu (a reserve inverter may not overload; the
        # GridLAB-D default 1.5 pu overload threshold is for generic units), initial output 0.5 pu.
        gfm2: {bus: "105", rating_kva: 75, p0_kw: 37.5, params: {pmax: 1.0}}
      gfl:
        # 3 PV inverters at "nearly maximum solar power output" (0.95 pu), 1547-2018 Category II ride-through
        # (the grid's default: UF2 56.5 Hz / 0.16 s). Ratings and buses follow placement P2 of
        # ieee123-microgrids.md plus a third unit in MG2.
        gfl1: {bus: "89", rating_kva: 120, p_ref_pu: 0.95}
        gfl2: {bus: "101", rating_kva: 100, p_ref_pu: 0.95}
        gfl3: {bus: "93", rating_kva: 100, p_ref_pu: 0.95}
      events:
        - {at: 2s, switch: Sw4, closed: false, note: islanding - the networked MG2+MG3 lose the 52-66 block}
        - {at: 8s, redispatch: dg1, f_ref_hz: 60.0, note: DG re-dispatch to 60 Hz}
        - {at: 8s, redispatch: dg2, f_ref_hz: 60.0}
        - {at: 8s, redispatch: dg3, f_ref_hz: 60.0}
        - {at: 12s, switch: Sw7, closed: true, note: Region 4 energised from MG3}
      monitor_buses: ["76", "105"]   # MG2 and MG3. Not Region 4: its FM_SIMPLE bus frequency spikes to ~77 Hz on
                                     # the phasor jump of its first energised step (an artefact, see docs)
      f_limits_hz: [45.0, 75.0]
  dac-gfm2:
    kind: dac
    period: 1ms               # every grid step (the paper's DAC runs with the inverter)
    nice: 10                  # off the critical path (its reply is needed one step later): see recorder_nice
    params:
      gfm: gfm2
      p_star0: 0.5            # no secondary in IV-C: P* is the initial dispatch throughout
      f_min: 59.5             # IV-C does not state its band; the paper's own alpha example uses 59.5-60.5 Hz
      f_max: 60.5
      q: 3
      alpha: 0.1              # Hz^-2, physics.md §7(c): monotone for alpha*e^2 <= 1, i.e. excursions e <= 3.2 Hz
                              # beyond the band: sized for dips down to the UF2 threshold (56.5 Hz, e = 3 Hz), the
                              # region this case is about; docs/scenarios.md
      m_p: 0.6                # = mp_hz_from_rad(3.77), the GFM's own droop
      # bounds: violated      # only the violated side's bound; the default, eq. 12 as printed, moves the
      #                         set-point the wrong way while the GFM is at a power limit (docs/results.md)
