"""``cosim run --live``: a WebSocket client speaking Foxglove's protocol subscribes to the run's channels while it
goes and receives their messages (real processes over zenoh, the foxglove-sdk server)."""

from __future__ import annotations

import asyncio
import json
import signal
import struct
import subprocess
import threading
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

websockets = pytest.importorskip("websockets")
# foxglove-sdk >= 0.20 speaks "foxglove.sdk.v1" (the renamed foxglove.websocket.v1, same messages)
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
ROOT = Path(__file__).resolve().parents[2]


def _live_url(proc: subprocess.Popen[str], timeout: float) -> str:
    """The 'live: ws://...' line the run prints on stderr (bounded by ``timeout``)."""
    found = threading.Event()
    lines: list[str] = []

    def reader() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            lines.append(line)
            if line.startswith("live: ws://"):
                found.set()
                return

    threading.Thread(target=reader, daemon=True).start()
    if not found.wait(timeout):
        raise AssertionError(f"no 'live:' line within {timeout} s; stderr: {''.join(lines)!r}")
    return lines[-1].split()[1]


async def _receive(url: str, topic: str, want: int, timeout: float) -> tuple[set[str], list[tuple[int, dict]]]:
    """Subscribe to every advertised channel; collect ``want`` messages of ``topic`` (log time, JSON)."""
    async with asyncio.timeout(timeout):
        async with websockets.connect(url, subprotocols=SUBPROTOCOLS) as ws:
            topics: dict[int, str] = {}
            got: list[tuple[int, dict]] = []
            while len(got) < want:
                frame = await ws.recv()
                if isinstance(frame, str):
                    op = json.loads(frame)
                    if op["op"] == "advertise":
                        subs = []
                        for ch in op["channels"]:
                            assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema", ch
                            topics[ch["id"]] = ch["topic"]
                            subs.append({"id": ch["id"], "channelId": ch["id"]})
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    continue
                opcode, sub, log_time = struct.unpack_from("<BIQ", frame)
                assert opcode == 1  # Message Data: subscription id (= channel id here), log time, payload
                if topics[sub] == topic:
                    got.append((log_time, json.loads(frame[13:])))
            return set(topics.values()), got


def test_a_client_subscribes_and_receives_the_run_while_it_goes(tmp_path: Path, cosim_cmd: list[str]) -> None:
    # long enough that it is still running when the client has what it wants; ended with SIGINT below
    with subprocess.Popen(
        [*cosim_cmd, "run", str(ROOT / "scenarios" / "two_area.yaml"), "--set", "stop_time=3000s",
         "--out", str(tmp_path / "out"), "-q", "--live", "0"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    ) as proc:
        try:
            url = _live_url(proc, 60.0)
            topics, got = asyncio.run(_receive(url, "area1/f_hz", 200, 60.0))
            assert proc.poll() is None, "the run ended before the client had its messages"
        finally:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(30)
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait(10)
    assert {"area1/f_hz", "area2/f_hz", "area1/@time"} <= topics
    assert not [t for t in topics if t.endswith(("/@msg", "/@security"))]  # empty channels are not advertised
    times = [t for t, _ in got]
    assert times == sorted(times) and len(set(times)) >= 150  # log time = simulated time, ns
    assert all(t % 10_000_000 == 0 for t in times)  # the 10 ms grid of two_area
    assert all(isinstance(v["value"], float) for _, v in got)


def test_live_rejects_a_bad_port_with_exit_2(cosim_cmd: list[str], tmp_path: Path) -> None:
    res = subprocess.run([*cosim_cmd, "run", str(ROOT / "scenarios" / "two_area.yaml"), "--out",
                          str(tmp_path), "--live", "70000"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "--live 70000" in res.stderr, res.stderr
