"""A small HELICS federate outside cosim (it imports only helics), for the bridge tests.

At each grant t (every ``--period`` s, from 0 to ``--stop``) it publishes ``peer/x`` = t in ms and records what it
sees on ``cosim/count`` (the bridge's publication of a cosim counter); ``--die-at`` SIGKILLs it at that time.
Writes ``{"seen": [[t_ns, value], ...]}`` to ``--out`` when it ends normally.

    python tests/helics_peer.py --broker 127.0.0.1:23500 --period 0.01 --stop 1 --out seen.json
"""

from __future__ import annotations

import argparse
import json
import os
import signal

import helics as h


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--broker", required=True)
    ap.add_argument("--period", type=float, default=0.01)
    ap.add_argument("--stop", type=float, default=1.0)
    ap.add_argument("--out", required=True)
    ap.add_argument("--die-at", type=float, default=None)
    a = ap.parse_args()
    fi = h.helicsCreateFederateInfo()
    h.helicsFederateInfoSetCoreTypeFromString(fi, "tcp")
    # (the broker may listen only seconds later on a loaded machine: a refused connection is retried, two
    # attempts per 100 ms, so 1200 retries wait ~60 s)
    h.helicsFederateInfoSetCoreInitString(fi, f"--federates=1 --broker_address={a.broker} --timeout=60s "
                                          "--networkretries=1200")
    h.helicsFederateInfoSetTimeProperty(fi, h.HELICS_PROPERTY_TIME_PERIOD, a.period)
    h.helicsFederateInfoSetFlagOption(fi, h.HELICS_FLAG_UNINTERRUPTIBLE, True)
    fed = h.helicsCreateValueFederate("peer", fi)
    pub = h.helicsFederateRegisterGlobalPublication(fed, "peer/x", h.HELICS_DATA_TYPE_DOUBLE, "ms")
    inp = h.helicsFederateRegisterSubscription(fed, "cosim/count", "")
    h.helicsInputSetDefaultDouble(inp, -99.0)
    h.helicsFederateEnterExecutingMode(fed)
    step_ns = round(a.period * 1e9)
    seen = []
    k = 0
    while True:
        t_ns = k * step_ns
        seen.append([t_ns, h.helicsInputGetDouble(inp)])
        if a.die_at is not None and t_ns >= round(a.die_at * 1e9):
            os.kill(os.getpid(), signal.SIGKILL)
        h.helicsPublicationPublishDouble(pub, t_ns / 1e6)
        if t_ns >= round(a.stop * 1e9):
            break
        k += 1
        granted = h.helicsFederateRequestTime(fed, k * step_ns / 1e9)
        assert round(granted * 1e9) == k * step_ns, (granted, k)
    h.helicsFederateDisconnect(fed)
    with open(a.out, "w") as f:
        json.dump({"seen": seen}, f)


if __name__ == "__main__":
    main()
