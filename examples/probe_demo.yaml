# examples/probe_demo.yaml: cosim run examples/probe_demo.yaml
name: probe_demo
stop_time: 2s
federates:
  area1: {kind: toy.area, period: 10ms, params: {neighbour: area2, load_step_pu: 0.1, load_step_at: 1s}}
  area2: {kind: toy.area, period: 10ms, params: {neighbour: area1}}
  probe:          # examples/wire_federate.py: zenoh-python and docs/protocol.md, nothing of cosim
    kind: exec
    period: 10ms
    params: {command: ["{python}", wire_federate.py], config: {listen: [area1/f_hz], gain: 2.0}}
