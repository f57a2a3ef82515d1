# A cosim counter and a HELICS federate, joined by kind: helics (the bridge starts helics_broker):
#   python tests/helics_peer.py --broker 127.0.0.1:23500 --out peer.json &   # any HELICS federate
#   cosim run examples/helics/helics_bridge.yaml
name: helics_bridge
description: toy.counter <-> a HELICS value federate through the bridge, 10 ms steps.
stop_time: 1s
seed: 1
timeout: 20s
federates:
  counter:
    kind: toy.counter
    period: 10ms
    params: {listen: [bridge/x]}
  bridge:
    kind: helics
    period: 10ms
    params:
      broker: start                                   # or external: join the broker at broker_address
      broker_address: 127.0.0.1:23500
      broker_federates: 2                             # the bridge and the peer
      to_helics: {cosim/count: counter/count}         # HELICS publication <- cosim key
      from_helics: {x: {key: peer/x, unit: ms}}       # cosim publication bridge/x <- HELICS publication
