# scenarios/two_area.yaml with area1 as a co-simulation FMU of the same equations (toy.area's, in C):
#   python -m tests.fmu_helpers examples/fmu      # builds examples/fmu/area.fmu (FMI 2.0; needs gcc)
#   cosim run examples/fmu/two_area_fmu.yaml       # records the same values as scenarios/two_area.yaml
name: two_area_fmu
description: Two-area load-frequency control toy, area1 an FMU (FMI 2.0 co-simulation), 10 ms steps.
stop_time: 5s
seed: 1
federates:
  area1:
    kind: fmu
    period: 10ms
    params:
      fmu: area.fmu                                   # beside this file
      parameters: {load_step_pu: 0.1, load_step_at: 1.0, ki_agc: 0.3}
      publish:                                        # publication -> FMU output
        f_hz: {variable: f_hz, unit: Hz}
        delta_rad: {variable: delta, unit: rad}
        p_tie_pu: p_tie
      subscribe:                                      # FMU input -> cosim key
        delta_other: {key: area2/delta_rad, unit: rad}
      initial: [delta_rad]                            # published at initialisation, as toy.area does
  area2:
    kind: toy.area
    period: 10ms
    params: {neighbour: area1, ki_agc: 0.3}
