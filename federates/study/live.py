"""``cosim run --live [PORT]``: every recorded channel served over the Foxglove WebSocket protocol while the run
goes (foxglove-sdk's server; in Foxglove: Open connection → Foxglove WebSocket → ``ws://127.0.0.1:PORT``).

The view follows ``run.mcap`` as the recorder writes it (`federates.recording.follow`), so the recorder and the
federates do no extra work: what the view costs is the CPU of one thread of the launching process (and the
server's own threads), which runs at the lowest priority (nice 19) so that it yields to the federates. It lags
the run by what the recorder holds back (a chunk closes every 0.25 s; bench/RESULTS_recording.md has the
cost). Messages keep the log's ``log_time`` (simulated time, ns since t = 0; docs/design.md, "Foxglove").
A client that cannot keep up loses the oldest messages (the server's backlog), never slows the run.

Every channel with messages is served (advertised on its first message, so channels that stay empty, such as
``@security`` in most runs, do not clutter the view), each at most one message per ``every_ns`` of simulated
time (`LIVE_EVERY_NS`, 10 ms: a plot on a screen needs no more, and a 1 ms grid publishes ten times that);
event channels (trips, collapse, scheduled events, attacks, security, targeted messages) in full. The log
has every message.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from pathlib import Path
from types import TracebackType
from typing import Any

from federates.errors import ScenarioError
from federates.recording.follow import FollowedChannel, Thinning, follow_log
from federates.study.layouts import EVENT_SCHEMAS

__all__ = ["DEFAULT_PORT", "LIVE_EVERY_NS", "LiveView"]

#: Foxglove's default WebSocket port
DEFAULT_PORT = 8765
#: least simulated time between two messages of a value channel served live, ns
LIVE_EVERY_NS = 10_000_000
_IN_FULL = (*EVENT_SCHEMAS, "MessageRecord")
_STOP_TIMEOUT_S = 10.0


class LiveView:
    """Serve the log at ``path`` while it is written; a context manager around the run.

    Entering removes a previous ``path`` (the run replaces it anyway; following it would serve the old run)
    and starts the server; leaving waits until everything the file holds has been sent, then stops it.
    """

    def __init__(
        self, path: Path, *, port: int = DEFAULT_PORT, host: str = "127.0.0.1", name: str = "cosim",
        every_ns: int = LIVE_EVERY_NS,
    ) -> None:
        self.path, self.host, self.name, self.every_ns = path, host, name, every_ns
        self._port = port
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._server: Any = None
        self.port = port
        self.channels = 0
        self.messages = 0
        self.cpu_s = 0.0  # CPU time of the view's thread (following, thinning, handing to the server), s

    def __enter__(self) -> LiveView:
        try:
            import foxglove
        except ImportError:
            raise ScenarioError("--live needs foxglove-sdk: pip install foxglove-sdk") from None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.path.unlink(missing_ok=True)
        self._context = foxglove.Context()
        self._thread = threading.Thread(target=self._serve, name="cosim-live", daemon=True)
        self._thread.start()
        if not self._ready.wait(30.0):
            raise ScenarioError(f"--live: the Foxglove server did not start on {self.host}:{self._port} in 30 s")
        if self._error is not None:
            raise ScenarioError(f"--live: cannot serve on {self.host}:{self._port} ({self._error}); "
                                "pick another port (--live 8766) or stop what uses it") from self._error
        return self

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def _serve(self) -> None:
        import foxglove

        with contextlib.suppress(OSError, AttributeError):  # the server's threads, started below, inherit it
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 19)
        try:
            self._server = foxglove.start_server(name=self.name, host=self.host, port=self._port,
                                                 context=self._context)
            self.port = self._server.port
        except BaseException as exc:  # (a port in use: reported by __enter__)
            self._error = exc
            self._ready.set()
            return
        self._ready.set()
        declared: dict[int, FollowedChannel] = {}  # in the log, not yet advertised (no message yet)
        channels: dict[int, Any] = {}
        # the follower thins value channels out itself (a header read per message it drops, no Python object)
        thin = Thinning()
        try:
            for item in follow_log(self.path, self._stop, thin=thin):
                if isinstance(item, FollowedChannel):
                    declared[item.id] = item
                    thin.set_every(item.id, 0 if item.schema_name in _IN_FULL else self.every_ns)
                    continue
                ch = channels.get(item.channel_id)
                if ch is None:  # advertised on its first message: channels that stay empty are not shown
                    info = declared.pop(item.channel_id, None)
                    if info is None:
                        continue
                    schema = foxglove.Schema(name=info.schema_name or "Value", encoding="jsonschema",
                                             data=info.schema)
                    ch = channels[info.id] = foxglove.Channel(info.topic, schema=schema, message_encoding="json",
                                                              context=self._context)
                    self.channels += 1
                ch.log(item.data, log_time=item.log_time_ns)
                self.messages += 1
        except BaseException as exc:
            self._error = exc
        finally:
            self.cpu_s = time.thread_time()

    def stats(self) -> dict[str, Any]:
        """For summary.json: where it served, what, and the CPU time of the view's own thread (s; the server's
        threads, a few % of it, are not counted)."""
        out: dict[str, Any] = {"url": self.url, "channels": self.channels, "messages": self.messages,
                               "cpu_s": round(self.cpu_s, 3)}
        if self._error is not None:  # (the run goes on without its view; the log is complete)
            out["error"] = repr(self._error)
        return out

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(_STOP_TIMEOUT_S)
        if self._server is not None:
            self._server.stop()
