# DAC vs a set-point masking attack (paper §IV-D, on the toy plant instead of the IEEE 123-bus grid).
#
# Signal chain per GFM: secondary/pset/<gfm> -> attacker/pset/<gfm> -> dac-<gfm>/pset -> grid (the plant).
# The attacker masks gfm2's and gfm3's set-points from 2 s to 8 s (forwards the pre-attack 0.5 pu). At 3 s the
# load steps from 650 kW to 1200 kW. The secondary can only move gfm1, and its power-sharing term holds gfm1 near
# 0.71 pu against the leader's pull, so the island settles at 59.79 Hz, below the 59.9 Hz safe limit (the
# paper's IV-D band, 59.9-60.1 Hz). With the DACs the inverters raise their own set-points from local
# measurements and hold the frequency just below the band edge (59.89 Hz at 3.5 s, 59.898 Hz at 8 s: the q = 3
# barrier approaches f_min algebraically). After 8 s the secondary restores 60 Hz (60.002 Hz at 10 s). Run without DAC: `cosim run scenarios/dac_demo.yaml --no-dac` (sets enabled: false on
# every DAC agent, which then forwards P* unchanged).
#
# Assumptions (toy plant, not the paper's grid; see federates/apps/plant.py):
# - one islanded bus, no diesels and no GFLs (the paper's case has 2 MVA of DGs and 220 kVA of GFLs);
# - GFM ratings 500/400/400 kVA (the paper's 1.3 MVA total), 1 % droop (mp = 3.77 rad/s/pu = 0.6 Hz/pu);
# - coupling 10 pu/rad and Tp = 10 ms give a well-damped primary response (~30 ms);
# - alpha = 50 Hz^-2: each 1 ms DAC step moves f by alpha*(f-f_min)^3, stable for |f-f_min| < 0.2 Hz;
# - secondary gains are the documented defaults (docs/secondary-control.md), Ts = 100 ms, ring graph, gfm1
#   pinned (leader);
# - the grid step and the DAC period are 1 ms (GridLAB-D's deltamode step in the paper's study).
name: dac_demo
description: Three GFMs on a toy island; set-point mask on gfm2 and gfm3 from 2 s to 8 s; 550 kW load step at 3 s.
stop_time: 10s
seed: 1
federates:
  grid:                      # named 'grid' so every default key (grid/gfm/<gfm>) works as with the real solver
    kind: toy.plant
    period: 1ms
    params:
      load_kw: 650           # 0.5 pu on every GFM at 60 Hz: the pre-disturbance dispatch
      load_steps: [{at: 3s, load_kw: 1200}]   # +550 kW: primary-only deviation -0.25 Hz
      gfms:
        - {name: gfm1, rating_kva: 500, mp_hz_per_pu: 0.6, pset0_pu: 0.5}
        - {name: gfm2, rating_kva: 400, mp_hz_per_pu: 0.6, pset0_pu: 0.5}
        - {name: gfm3, rating_kva: 400, mp_hz_per_pu: 0.6, pset0_pu: 0.5}
  secondary:
    kind: secondary
    period: 100ms            # the consensus Ts
    params:
      agents:
        - {name: gfm1, rating_kva: 500, kind: gfm, p_star0: 0.5}
        - {name: gfm2, rating_kva: 400, kind: gfm, p_star0: 0.5}
        - {name: gfm3, rating_kva: 400, kind: gfm, p_star0: 0.5}
      edges: [[gfm1, gfm2], [gfm2, gfm3], [gfm3, gfm1]]
      leaders: {gfm1: 1.0}
  attacker:
    kind: attacker
    period: 1ms              # event-driven: wakes 1 ms after each secondary message
    params:
      agents: [gfm1, gfm2, gfm3]
      targets: [gfm2, gfm3]  # the paper attacks GFM#2 and GFM#3, not GFM#1
      mode: mask
      start: 2s
      end: 8s
  dac-gfm1:
    kind: dac
    params: &dac {gfm: gfm1, pstar_key: attacker/pset/gfm1, p_star0: 0.5, f_min: 59.9, f_max: 60.1,
                  alpha: 50.0, m_p: 0.6}
  dac-gfm2:
    kind: dac
    params: {<<: *dac, gfm: gfm2, pstar_key: attacker/pset/gfm2}
  dac-gfm3:
    kind: dac
    params: {<<: *dac, gfm: gfm3, pstar_key: attacker/pset/gfm3}
