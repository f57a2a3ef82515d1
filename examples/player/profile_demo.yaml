# examples/player/profile_demo.yaml: cosim run examples/player/profile_demo.yaml
# MG2+MG3 of the IEEE 123 feeder, islanded, no DAC. A player (kind: player) steps the demand of the 76 block
# (loads s76a-c) from mg2_profile.csv and opens Sw4 at 3 s, through the grid's inputs.
name: profile_demo
stop_time: 4s
timeout: 120s
federates:
  profile:
    kind: player
    period: 10ms
    params:
      file: mg2_profile.csv
      publish:
        block: {type: LoadScale, columns: {p_scale: p}}
        sw4: {type: SwitchState, columns: {closed: closed}}
  grid:
    kind: grid
    period: 1ms
    params:
      feeder: ieee123
      switches: {Sw1: false, Sw2: false, Sw3: false, Sw4: true, Sw5: true, Sw7: false}
      diesel:
        dg1: {bus: "76", rating_kva: 1000, p0_kw: null}
        dg2: {bus: "108", rating_kva: 1000, p0_kw: 550}
      gfm:
        gfm1: {bus: "93", rating_kva: 500, p0_kw: 250, pset_key: null}
        gfm2: {bus: "105", rating_kva: 400, p0_kw: 200, pset_key: null}
      monitor_buses: ["76"]
      inputs:
        loads: [{key: profile/block, loads: [s76a, s76b, s76c]}]
        switches: [{key: profile/sw4, switch: Sw4}]
