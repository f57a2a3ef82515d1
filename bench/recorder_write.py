"""CPU per recorded message of the recorder's own work: frames of a real run through its write loop.

    python bench/recorder_write.py RUN.mcap [--repeats 5] [--compression zstd|lz4|none]

Rebuilds the recorder's input frames (``{"t", "next", "w", "v": {pub: json text}, "m": [...]}`` per federate
and step) from a recorded run, then times `federates.apps.recorder.frame_writer` + `federates.mcaplog.McapLog`
writing them to a new file (chunking, compression, index, summary included; the bus and the frame decoding in
`federates.federate` are not). Also times decoding those frames as recorder batches of 256 (``orjson.loads``
+ the batch check), the part of the recorder's CPU that lives in the federate core. Prints µs per message
(best and median of the repeats: the machine is shared).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def frames_of(path: Path) -> tuple[list[tuple[str, dict[str, Any]]], dict[str, tuple[str, dict[str, Any]]], int]:
    """(src, frame) in recording order, the channel schemas per topic, and the number of messages."""
    from federates.mcaplog import channel_schemas, iter_raw_messages

    schemas = channel_schemas(path)
    frames: list[tuple[str, dict[str, Any]]] = []
    pending: dict[str, dict[str, Any]] = defaultdict(dict)
    n = 0
    for m in iter_raw_messages(path):
        n += 1
        src, _, pub = m.topic.partition("/")
        fr = pending[src]
        if pub == "@time":  # the last record of a frame
            rec = json.loads(m.data)
            fr.update(t=rec["t_ns"], next=rec["next_ns"], w=m.publish_time_ns)
            frames.append((src, fr))
            pending[src] = {}
        elif pub == "@msg":
            rec = json.loads(m.data)
            fr.setdefault("m", []).append([rec["source"].partition("/")[2], rec["destination"], rec["value"]])
        elif pub == "@security":
            fr.setdefault("s", []).append(json.loads(m.data))
        else:
            fr.setdefault("v", {})[pub] = m.data.decode()
    return frames, schemas, n


Schemas = dict[str, tuple[str, dict[str, Any]]]  # topic -> (schema name, JSON Schema)


def write_all(frames: list[tuple[str, dict[str, Any]]], schemas: Schemas, out: Path, compression: str) -> int:
    from federates.apps.recorder import CHUNK_BYTES, FLUSH_INTERVAL_S, frame_writer
    from federates.mcaplog import McapLog

    with McapLog(out, overwrite=True, chunk_size=CHUNK_BYTES, flush_interval_s=FLUSH_INTERVAL_S,
                 compression=compression) as log:  # type: ignore[arg-type]
        chans = {t: log.register_channel(t, name, s) for t, (name, s) in sorted(schemas.items())}
        write = frame_writer(log, chans)
        return sum(write(src, fr) for src, fr in frames)


def decode_all(batches: list[bytes]) -> None:
    from federates.federate import _batch_problem
    from federates.protocol import decode

    for b in batches:
        assert not _batch_problem(decode(b, "k"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path, help="a recorded run.mcap (e.g. of scenarios/black_start.yaml)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--compression", nargs="+", default=["zstd", "lz4", "none"])
    args = ap.parse_args()
    frames, schemas, n = frames_of(args.run)
    by_src: dict[str, list[str]] = defaultdict(list)
    for src, fr in frames:
        v = ",".join(f'"{k}":{json.dumps(raw)}' for k, raw in fr.get("v", {}).items())
        body = json.dumps({k: x for k, x in fr.items() if k != "v"})[:-1] + (f',"v":{{{v}}}}}' if v else "}")
        by_src[src].append(body)
    batches = [f'{{"k":"fb","src":"{s}","seq":0,"frames":[{",".join(fs[i:i + 256])}]}}'.encode()
               for s, fs in by_src.items() for i in range(0, len(fs), 256)]
    print(f"{args.run}: {len(frames)} frames, {n} messages, {len(schemas)} channels", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        results: dict[str, list[float]] = defaultdict(list)
        sizes: dict[str, int] = {}
        for _ in range(args.repeats):  # variants alternate within each repeat
            for comp in args.compression:
                out = Path(tmp) / f"{comp}.mcap"
                t0 = time.process_time()
                write_all(frames, schemas, out, comp)
                results[f"write ({comp})"].append((time.process_time() - t0) / n * 1e6)
                sizes[comp] = out.stat().st_size
            t0 = time.process_time()
            decode_all(batches)
            results["decode batches (federate core)"].append((time.process_time() - t0) / n * 1e6)
    for name, xs in results.items():
        comp = name[7:-1] if name.startswith("write") else ""
        size = f", {sizes[comp] / n:.1f} B/msg in the file" if comp in sizes else ""
        print(f"  {name:32s} best {min(xs):.2f} µs/msg, median {statistics.median(xs):.2f} µs/msg{size}")


if __name__ == "__main__":
    main()
