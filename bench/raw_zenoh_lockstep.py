"""Bare zenoh-python lockstep (no cosim code): the ceiling the lockstep benchmark is compared against.

    python bench/raw_zenoh_lockstep.py hub 0 4 5000 17600 &
    for i in 1 2 3; do python bench/raw_zenoh_lockstep.py agent $i 4 5000 17600 & done; wait

Same topology as bench/lockstep.py: the hub puts one message per agent per step, each agent replies; one FIFO
subscriber per process read with recv() in the main thread.
"""

import json
import sys
import time

import zenoh

role, idx, n, steps, port = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), sys.argv[5]
conf = zenoh.Config()
conf.insert_json5("scouting/multicast/enabled", "false")
if role == "hub":
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
else:
    conf.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
s = zenoh.open(conf)
me = "hub" if role == "hub" else f"a{idx}"
sub = s.declare_subscriber(f"raw/*/{me}", zenoh.handlers.FifoChannel(1024))
if role == "hub":
    pubs = [s.declare_publisher(f"raw/hub/a{i}", congestion_control=zenoh.CongestionControl.BLOCK) for i in range(1, n)]
else:
    pubs = [s.declare_publisher(f"raw/a{idx}/hub", congestion_control=zenoh.CongestionControl.BLOCK)]
for p in pubs:
    while not p.matching_status.matching:
        time.sleep(0.01)
time.sleep(1.0)
t0 = time.perf_counter()
if role == "hub":
    for k in range(steps):
        for p in pubs:
            p.put(b'{"k":"f","t":%d}' % k)
        for _ in range(n - 1):
            sub.recv()
else:
    for k in range(steps):
        sub.recv()
        pubs[0].put(b'{"k":"f","t":%d}' % k)
wall = time.perf_counter() - t0
if role == "hub":
    print(f"raw N={n}: {steps / wall:.0f} steps/s")
time.sleep(0.3)
s.close()
