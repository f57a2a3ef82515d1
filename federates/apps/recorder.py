"""The recorder federate: every publication, targeted message and time grant of the run into one MCAP file.

It joins like any federate, and the coordinator makes every other federate send it all of its frames
(batched, so recording costs few bus messages: `federates.recording.batch`, whose `assemble` turns them into the
log's MCAP Message records with numpy). It releases a frame only once every federate has promised not to
send anything earlier and writes them in a deterministic order: by window of 100 ms of simulated time
(`federates.recording.batch.WINDOW_NS`), then federate name, then time. Read in log-time order
(`federates.recording.mcaplog.iter_messages` sorts each window, stably) that is (time, federate name) order, so the
same scenario and seed give the same content (``publish_time`` is wall clock and differs).

Topics: ``<federate>/<publication>`` (the bus keys), ``<federate>/@time`` (its granted time and promise,
one per step), ``<federate>/@msg`` (targeted messages it sent), ``<federate>/@security`` (forged or replayed
messages it dropped). A channel is declared in the file with its first message: one that stays empty is not
in it, only in the ``empty_channels`` metadata record (with its schema, for replay). ``log_time`` is
simulated time, ns since t = 0 (the ``time`` metadata record says so, for viewers that show it as a date).
Metadata: the scenario, run id, seed, versions, wall-clock start/stop and the exit status (``end.status``:
``ok``, ``aborted: <reason>``, ``interrupted`` or ``recorder failed: <error>``; ``end.messages``: values and
targeted messages written; ``end.missing_batches``, only in a log that lacks some: which batches of which
federate never arrived, `missing_batches`).

Ending: when the run aborts (a federate died) or the recorder gets SIGINT/SIGTERM, it keeps draining the
survivors' last batches for up to 1 s, writes every frame it holds and finalises the file (summary, index).
Signals do not raise into the write loop (that could drop frames held in memory); they ask the record stream
(`federates.engine.record_stream`, by `Federate.interrupt`) to stop at a clean point, and are ignored while the
file is being finalised.

A federate killed with SIGKILL takes its unsent batch of frames to the recorder with it (at most
``RECORDER_BATCH_SECONDS`` = 0.25 s of wall time, ~384 KiB, or 4 096 frames); the survivors' frames are all
written.

Loss bound on SIGKILL of the recorder: the file stays readable (complete chunks, see `federates.recording.mcaplog`).
A chunk is closed and handed to the kernel as soon as it holds `CHUNK_BYTES` of message records or, on the
next write, once it is older than `FLUSH_INTERVAL_S`. So at most the messages written during the last
`FLUSH_INTERVAL_S` (0.25 s) of wall time before the kill, and at most `CHUNK_BYTES` (256 KiB) of them plus one
message, are lost — plus frames held for the next write (≤ `WRITE_SECONDS` = 0.1 s or 2 048 frames; frames of
the window of simulated time still open, ≤ `HOLD_SECONDS` = 1 s, in runs that take longer than that for 100 ms
of simulated time) and what
had not reached the recorder yet: frames held until every federate promised past them and the senders' unsent
batches (≤ 0.25 s, ~384 KiB or 4 096 frames each,
`federates.engine.recorder_link.RECORDER_BATCH_SECONDS`).
"""

from __future__ import annotations

import contextlib
import json
import platform
import resource
import signal
import threading
import time
from collections.abc import Callable
from importlib import metadata as md
from typing import TYPE_CHECKING, Any, ClassVar, Final

from pydantic import BaseModel, Field

from federates.apps.base import App
from federates.engine.federate import Federate
from federates.errors import FederateFailed, SimulationError
from federates.recording.batch import WINDOW_NS, assemble

if TYPE_CHECKING:
    from federates.recording.batch import Segment
    from federates.recording.mcaplog import McapLog

__all__ = ["CHUNK_BYTES", "COMPRESSION", "FLUSH_INTERVAL_S", "Recorder", "TimeRecord", "write_burst"]

# 256 KiB: a chunk's fixed costs (index records, the writer's Python, the write) spread over ~1 900 messages; a
# SIGKILL of the recorder loses at most one chunk (bench/RESULTS_recording.md, "Chunks and compression").
CHUNK_BYTES = 256 * 1024
# lz4: less of the recorder's CPU per message than zstd for somewhat larger files; the recorder's CPU is what a
# run pays for (bench/RESULTS_recording.md, "Chunks and compression").
COMPRESSION: Final = "lz4"
FLUSH_INTERVAL_S = 0.25
# Frames that became safe are written in runs of at least WRITE_FRAMES, or once WRITE_SECONDS have passed since
# the last write (checked when more arrive): each write has fixed numpy and chunking costs of ~0.3 ms, and in a
# lockstep run of small frames the safe time moves on with every batch (~100 frames). A write takes whole
# windows of simulated time (`federates.recording.batch.WINDOW_NS`), so the file's order does not depend on when
# batches arrived; frames of a window still open are held, but for at most HOLD_SECONDS (then a write takes
# them too, and a reader finds that window in two parts, which it sorts as one).
WRITE_FRAMES = 2048
WRITE_SECONDS = 0.1
HOLD_SECONDS = 1.0
_SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: how to read the log's times (a viewer such as Foxglove shows log_time as a date: 1970-01-01 + t)
TIME_METADATA: Final = ("time", {
    "log_time": "simulated time, integer ns since t = 0 (not a date)",
    "publish_time": "wall clock at publication, ns since the Unix epoch",
    "foxglove": "shows log_time as 1970-01-01T00:00:00Z + t; Settings > Timestamp format > Seconds shows t in s",
})


class TimeRecord(BaseModel):
    """One step of one federate: the time it was at and the promise it made when it finished."""

    t_ns: int = Field(description="time of the step, ns (-1: initialisation)")
    next_ns: int = Field(description="promise: none of its later values is stamped before this, ns")


class MessageRecord(BaseModel):
    """A targeted message between endpoints."""

    source: str = Field(description="sending endpoint <federate>/<endpoint>")
    destination: str = Field(description="receiving endpoint")
    value: dict[str, Any] = Field(description="the message")


class SecurityEvent(BaseModel):
    """A message a federate dropped because it did not come from a legitimate stream (forged, replayed)."""

    t_ns: int = Field(description="the federate's time when it dropped the message, ns")
    key: str = Field(description="zenoh key the message arrived on")
    sender: str = Field(description="sender chunk of the key")
    issue: str = Field(description="what was wrong")


def _versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for pkg in ("cosim", "eclipse-zenoh", "mcap", "numpy", "scipy", "pydantic"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


class Recorder(App):
    """Records every message of the run to <out>/run.mcap (added automatically when `record: true`)."""

    role: ClassVar[str] = "recorder"
    custom_loop: ClassVar[bool] = True
    io_note: ClassVar[str] = ("inputs: every other federate's values, messages and time records (the coordinator "
                              "has them sent to it); outputs: none on the bus, <out>/run.mcap")

    def run(self, fed: Federate, on_started: Callable[[], None] | None = None) -> None:
        """Join, then write what the record stream releases (`RecordStream.bursts`); ``on_started`` runs once
        the plan is in."""
        from federates.recording.batch import complete_windows, recorder_topics
        from federates.recording.mcaplog import LogWriteError, McapLog, schema_for, time_windows

        # everything that does not need the plan is done before the run starts, not on its clock
        versions = _versions()
        resolved = json.dumps(self.scenario.model_dump(mode="json"), sort_keys=True)
        time_schema, msg_schema = schema_for(TimeRecord), schema_for(MessageRecord)
        sec_schema = schema_for(SecurityEvent)
        fed.enter_initializing_mode()
        if on_started is not None:
            on_started()
        cpu_start = _cpu_s()
        path = self.out_dir / "run.mcap"
        # (before the file exists: an interrupt from then on drains and finalises it, never leaves it unfinished)
        previous = _route_signals(lambda signum, frame: fed.interrupt())
        try:
            log = McapLog(
                path, overwrite=True, chunk_size=CHUNK_BYTES, flush_interval_s=FLUSH_INTERVAL_S,
                compression=COMPRESSION,
            )
        except BaseException:
            _restore_signals(previous)
            raise
        status = "ok"
        count = 0
        held: list[Segment] = []  # runs of frames not yet written (successive runs are disjoint in time)
        arrived: list[float] = []  # when each of them reached the recorder (monotonic s)
        frames, last_write = 0, 0.0
        if hasattr(signal, "SIGXFSZ") and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # over the file size limit a write fails, not the process
        try:
            schemas = {"TimeRecord": time_schema, "MessageRecord": msg_schema, "SecurityEvent": sec_schema}
            # channel ids as the senders stamp them into their records (federates.recording.batch.recorder_topics);
            # each channel goes into the file with its first message, so channels that stay empty are not in it
            for cid, (topic, name, schema) in enumerate(recorder_topics(fed.plan["federates"], fed.name), 1):
                got = log.register_channel(topic, name, schema or schemas[name], deferred=True)
                if got != cid:
                    raise RuntimeError(f"recorder: channel {topic} got id {got}, its senders use {cid}")
            log.add_metadata(
                "run",
                {
                    "run_id": fed.run_id,
                    "scenario": self.scenario.name,
                    "seed": str(self.scenario.seed),
                    "stop_time_ns": str(self.scenario.stop_time),
                    "start_wall_ns": str(time.time_ns()),
                },
            )
            log.add_metadata("versions", versions)
            log.add_metadata(*TIME_METADATA)
            log.add_metadata(*time_windows(WINDOW_NS))  # write_burst's order (federates.recording.batch.assemble)
            log.add_metadata("scenario", {"resolved_json": resolved})
            log.add_attachment("scenario.json", resolved.encode(), "application/json")
            for burst in fed.record_stream.bursts():
                now = time.monotonic()
                if not held:
                    last_write = now
                held += burst
                arrived += [now] * len(burst)
                frames += sum(j - i for _, _, i, j in burst)
                if frames >= WRITE_FRAMES or now - last_write >= WRITE_SECONDS:
                    rest: list[tuple[int, Segment]]
                    if now - arrived[0] >= HOLD_SECONDS:  # (arrived[0]: the oldest held frame's arrival)
                        ready, rest = held, []
                    else:
                        ready, rest = complete_windows(held)
                    if ready:
                        count += write_burst(log, ready)
                        last_write = now
                    held = [seg for _, seg in rest]
                    arrived = [arrived[n] for n, _ in rest]
                    frames = sum(j - i for _, _, i, j in held)
            count += write_burst(log, held) if held else 0
            held = []
        except FederateFailed as exc:
            status = f"aborted: {exc}"
            raise
        except KeyboardInterrupt:
            status = "interrupted"
            raise
        except BaseException as exc:
            status = f"recorder failed: {exc!r}"
            raise
        finally:
            _route_signals(lambda signum, frame: None)  # finalising must not be cut short by a second Ctrl-C
            try:
                if held:  # (an abort raised out of the stream after its last run)
                    segments, held = held, []
                    try:
                        count += write_burst(log, segments)
                    except Exception as exc:  # the file must still be finalised with what it holds
                        status += f"; writing the last frames failed: {exc!r}"
                cpu = _cpu_s()
                end = {
                    "status": status,
                    "stop_wall_ns": str(time.time_ns()),
                    "messages": str(count),
                    # CPU of the recorder process (all threads, zenoh's included) since the run started
                    "cpu_s": f"{cpu - cpu_start:.3f}",
                }
                missing = missing_batches(fed)
                if missing:  # (only in a log that lacks frames: a complete log's metadata stays as it was)
                    end["missing_batches"] = json.dumps(missing)
                with contextlib.suppress(LogWriteError):  # (a full disk: the error raised first is the report)
                    log.add_metadata("end", end)
                log.close()
            finally:
                _restore_signals(previous)


def missing_batches(fed: Federate) -> list[dict[str, Any]]:
    """The recorder batches that never reached ``fed`` (the recorder), for the log's ``end`` metadata
    (``missing_batches``, JSON): ``{"federate", "first", "last"}`` each, batch numbers inclusive (a federate's
    batches are numbered from 0 in its step order).

    A batch goes missing when a peer that relayed it dies before forwarding it (zenoh's reliability is per
    link: the sender's ``put`` returned once the first hop had it, and nothing keeps a copy after), or when
    forged batches took its numbers (a bus without access control). The log cannot get it back; it says
    which frames it lacks."""
    try:
        gaps = fed.record_stream.gaps
    except (SimulationError, AttributeError):  # (no plan yet, or a stand-in federate: nothing was recorded)
        return []
    return [{"federate": g.src, "first": g.expected, "last": g.got - 1} for g in gaps]


def write_burst(log: McapLog, segments: list[Segment]) -> int:
    """The recorder's hot loop body: write a run of frames (`RecordStream.bursts`) with one
    `McapLog.append_records`, in the log's order (windows of `WINDOW_NS` of simulated time, by sender within one).

    The frames' records are copied as the senders built them: no Python work per message, little per frame
    (`federates.recording.batch.assemble`). Returns the number of values and targeted messages written
    (``end.messages``). Separate so that bench/recorder_write.py times exactly this code.
    """
    data, where, count = assemble(segments, WINDOW_NS)
    log.append_records(data, where)
    return count


def _cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def _route_signals(handler: Any) -> dict[int, Any]:
    """Install ``handler`` for SIGINT/SIGTERM (main thread only; elsewhere signals cannot be handled)."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    return {sig: signal.signal(sig, handler) for sig in _SIGNALS}


def _restore_signals(previous: dict[int, Any]) -> None:
    for sig, handler in previous.items():
        signal.signal(sig, handler)
