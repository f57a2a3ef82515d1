"""What thinning in the follower (`federates.recording.follow.Thinning`) saves the live view's thread: CPU time to
follow a finished run.mcap and keep what ``cosim run --live`` serves, thinned by the consumer (every message
yielded as an object, then dropped or kept) against thinned by the follower (a dropped message costs one header
read); alternating, paired, medians.

    python bench/live_follow.py RUN.MCAP [--pairs 10]

Both keep the same messages (checked). CPU time of this thread (``time.thread_time``), which a loaded machine
distorts far less than wall time; neither hands the messages to the WebSocket server (the same cost for both).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from federates.recording.follow import FollowedChannel, Thinning, follow_log  # noqa: E402
from federates.study.live import _IN_FULL, LIVE_EVERY_NS  # noqa: E402


def consumer_side(path: Path) -> int:
    """The messages kept when the consumer thins: every message comes out of the follower as an object."""
    every: dict[int, int] = {}
    due: dict[int, int] = {}
    kept = 0
    for item in follow_log(path, threading.Event()):
        if isinstance(item, FollowedChannel):
            every[item.id] = 0 if item.schema_name in _IN_FULL else LIVE_EVERY_NS
            due[item.id] = 0
            continue
        if item.log_time_ns >= due[item.channel_id]:
            due[item.channel_id] = item.log_time_ns + every[item.channel_id]
            kept += 1
    return kept


def follower_side(path: Path) -> int:
    """The messages kept when the follower thins (as `federates.study.live` does)."""
    thin = Thinning()
    kept = 0
    for item in follow_log(path, threading.Event(), thin=thin):
        if isinstance(item, FollowedChannel):
            thin.set_every(item.id, 0 if item.schema_name in _IN_FULL else LIVE_EVERY_NS)
            continue
        kept += 1
    return kept


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("log", type=Path)
    ap.add_argument("--pairs", type=int, default=10)
    args = ap.parse_args()
    cpu: dict[str, list[float]] = {"consumer": [], "follower": []}
    kept: set[int] = set()
    for k in range(args.pairs):
        order = [("consumer", consumer_side), ("follower", follower_side)]
        for name, fn in order if k % 2 == 0 else order[::-1]:
            t0 = time.thread_time()
            kept.add(fn(args.log))
            cpu[name].append(time.thread_time() - t0)
    if len(kept) != 1:
        raise SystemExit(f"the two keep different numbers of messages: {sorted(kept)}")
    ratio = statistics.median(f / c for f, c in zip(cpu["follower"], cpu["consumer"], strict=True))
    load = os.getloadavg()
    print(f"`python bench/live_follow.py {args.log.name} --pairs {args.pairs}`\n")
    print("| thinned by | median CPU (s) |\n|---|---|")
    print(f"| the consumer (each message an object) | {statistics.median(cpu['consumer']):.3f} |")
    print(f"| the follower (`Thinning`) | {statistics.median(cpu['follower']):.3f} |")
    print(f"\nFollower / consumer, median of pairs: {ratio:.2f}; messages kept: {kept.pop()}; "
          f"load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}.")


if __name__ == "__main__":
    main()
