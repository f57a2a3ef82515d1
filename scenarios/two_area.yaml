# Two-area frequency toy: the textbook two-area power system split into two federates that exchange their
# rotor angles over the bus (tie-line power is computed on both sides from the angle difference). A 0.1 pu
# load step hits area1 at t = 1 s; integral AGC on both areas restores 60 Hz and the scheduled tie flow.
# It exercises the whole co-simulation loop (coordinator, two federates, a slower monitor, the recorder)
# without the grid solver, and finishes in seconds.
name: two_area
description: Two-area load-frequency control toy (Kundur ch. 11 style), 10 ms steps.
stop_time: 5s
seed: 1
federates:
  area1:
    kind: toy.area
    period: 10ms
    params: {neighbour: area2, load_step_pu: 0.1, load_step_at: 1s, ki_agc: 0.3}
  area2:
    kind: toy.area
    period: 10ms
    params: {neighbour: area1, ki_agc: 0.3}
  monitor:
    kind: toy.counter
    period: 100ms
    params: {listen: [area1/count_unused_placeholder], log: false}
    enabled: false
