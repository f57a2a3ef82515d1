"""``kind: helics``: a cosim federate that is also a HELICS value federate, bridging values both ways.

- ``to_helics``: HELICS publication key → cosim key ``<federate>/<publication>`` (or ``{key, field, unit}``: one
  number field of any message, ``value`` by default): the latest value visible to the bridge is published in
  HELICS (as a double, with its unit) at every step;
- ``from_helics``: cosim publication name → HELICS publication key: the bridge subscribes to it in HELICS and
  publishes the latest value as ``<bridge>/<name>`` (a `Scalar`, or with ``type`` a `Setpoint`, `LoadScale` or
  `SwitchState`, so that HELICS can drive a GFM's set-point, a load block or a switch) at every step. HELICS
  converts units between a publication and an input that declare compatible ones.

Time: the bridge steps HELICS and cosim together. At its cosim grant at t it requests HELICS time t
(uninterruptible, so it is granted exactly t), reads its HELICS inputs, publishes them in cosim at t, and
publishes the cosim values visible at t in HELICS at t. Both sides see a value published at t at their first
grant after t, so each way costs the bridge's step and the receiver's: a cosim value published at t reaches a
HELICS federate at its first grant after t_b, the bridge's first grant after t (2 periods when everyone steps at
the same period h: published at t, seen at t + 2h), and the same the other way (docs/interop.md). HELICS times
are seconds (doubles) converted from the integer nanoseconds; the bridge checks each grant against the time it
requested, to the nanosecond.

Broker: ``broker: start`` runs ``helics_broker`` (TCP core) on ``broker_address`` for ``broker_federates``
federates (the bridge and the others) and ends it with the bridge; ``broker: external`` joins one already there.
Every HELICS wait is bounded by 0.8 of the scenario's ``timeout`` (so the bridge's error comes before those of
the cosim federates waiting on it); a HELICS federate the bridge depends on whose process dies is seen within
~0.2 s of a wait by probing its core's TCP port (`federates.apps.helics_watch`), sooner than HELICS's own
heartbeat (2-3 s), and the bridge fails naming it.

helics is imported only when the bridge starts (``pip install "cosim[helics]"``).
"""

from __future__ import annotations

import atexit
import contextlib
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field

from federates.apps.base import App
from federates.apps.helics_watch import PROBE_AFTER_S, PROBE_EVERY_S, CoreWatch
from federates.engine.federate import Federate, Grant, Input, Publication
from federates.engine.messages import ONE_NUMBER, AnyMessage, OneNumber, one_number
from federates.engine.timing import SECOND, parse_duration
from federates.errors import ScenarioError, SimulationError

__all__ = ["HelicsBridge", "HelicsParams"]

WAIT_SHARE = 0.8  # the share of the scenario's timeout a HELICS wait may take
POLL_S = 0.001  # (how often an asynchronous HELICS call is checked while waiting for it, with a deadline)


class ToHelics(BaseModel):
    model_config = ConfigDict(extra="forbid")

    key: str = Field(description="cosim key '<federate>/<publication>' sent to HELICS")
    field: str = Field("value", description="the message's field sent (value: a Scalar's; f_hz of a "
                                            "GfmMeasurement, v_pu of a BusMeasurement, ...)")
    unit: str = Field("", description="unit of the HELICS publication")


class FromHelics(BaseModel):
    model_config = ConfigDict(extra="forbid")

    key: str = Field(description="HELICS publication key to subscribe to")
    type: OneNumber = Field(
        "Scalar", description="message published in cosim (Setpoint: a GFM's pset_key, LoadScale: a load block)")
    unit: str = Field("", description="unit the value is wanted in (HELICS converts compatible units)")
    default: float = Field(0.0, description="value until the HELICS publication has published")


class HelicsParams(BaseModel):
    model_config = ConfigDict(extra="forbid")

    broker: Literal["start", "external"] = Field("start", description="start a helics_broker, or join one")
    broker_address: str = Field("127.0.0.1:23500", description="host:port of the broker (TCP core)")
    broker_federates: int = Field(2, ge=1, description="with broker: start, the number of HELICS federates "
                                                       "(the bridge included) the broker waits for")
    helics_name: str | None = Field(None, description="the bridge's HELICS federate name (default: its cosim name)")
    tick: str = Field("100ms", description="HELICS heartbeat: a federate silent for a few ticks is lost")
    to_helics: dict[str, str | ToHelics] = Field(default_factory=dict,
                                                 description="HELICS publication key -> cosim key")
    from_helics: dict[str, str | FromHelics] = Field(default_factory=dict,
                                                     description="cosim publication name -> HELICS key")


def _to(m: str | ToHelics) -> ToHelics:
    return ToHelics(key=m) if isinstance(m, str) else m


def _from(m: str | FromHelics) -> FromHelics:
    return FromHelics(key=m) if isinstance(m, str) else m


def broker_command() -> list[str] | None:
    """The helics_broker binary (helics's own, not the pip wrapper script, which would run it as a child that a
    kill of the wrapper leaves behind), under ``setpriv --pdeathsig TERM`` where Linux has it, so that the broker
    ends with the bridge's process even when that is killed; None without helics."""
    try:
        from helics._build import PYHELICS_INSTALL
        exe: str | None = str(Path(PYHELICS_INSTALL) / "bin" / "helics_broker")
        if not Path(str(exe)).is_file():
            exe = shutil.which("helics_broker")
    except ImportError:
        exe = shutil.which("helics_broker")
    if exe is None:
        return None
    setpriv = shutil.which("setpriv") if sys.platform.startswith("linux") else None
    return [setpriv, "--pdeathsig", "TERM", exe] if setpriv else [exe]


class HelicsBridge(App):
    """A HELICS value federate: cosim topics to HELICS publications and HELICS publications to cosim topics."""

    Params = HelicsParams
    example_params: ClassVar[dict[str, Any]] = {"to_helics": {"v_pu": {"key": "grid/bus/76", "field": "v_pu"}},
                                                "from_helics": {"p_kw": "feeder/p_kw"}}

    @classmethod
    def check(cls, name: str, params: Any, scenario: Any) -> list[str]:
        p: HelicsParams = params
        problems = []
        host, _, port = p.broker_address.rpartition(":")
        if not host or not port.isdigit():
            problems.append(f"params.broker_address: {p.broker_address!r}; write host:port, e.g. 127.0.0.1:23500")
        try:
            if parse_duration(p.tick) <= 0:
                problems.append("params.tick: must be > 0, e.g. 100ms")
        except ValueError as exc:
            problems.append(f"params.tick: {exc}")
        if p.broker == "start" and broker_command() is None:
            problems.append('params.broker: start needs the helics_broker command: pip install "cosim[helics]"')
        return problems

    def setup(self, fed: Federate) -> None:
        p: HelicsParams = self.params
        self.ins: list[tuple[str, Input[AnyMessage], ToHelics]] = [
            (hkey, fed.subscribe(_to(m).key, AnyMessage), _to(m)) for hkey, m in p.to_helics.items()]
        self.outs: list[tuple[Publication[Any], FromHelics]] = [
            (fed.publish(name, ONE_NUMBER[_from(m).type][0], description=f"HELICS {_from(m).key}"
                         + (f", {_from(m).unit}" if _from(m).unit else "")), _from(m))
            for name, m in p.from_helics.items()]
        self.broker_proc: subprocess.Popen[bytes] | None = None
        self.hfed: Any = None
        self.hpubs: list[tuple[Any, Input[AnyMessage], ToHelics]] = []
        self.hins: list[tuple[Any, Publication[Any], FromHelics]] = []
        self.t_helics = -1
        self.pending: str | None = None  # the asynchronous HELICS call not completed, if any
        self.watch: CoreWatch | None = None  # the cores of the HELICS federates the bridge depends on
        self.fed = fed

    # ------------------------------------------------------------------ HELICS
    def _fail(self, what: str, exc: BaseException | None = None) -> SimulationError:
        p: HelicsParams = self.params
        waits = ", ".join(_from(m).key for m in p.from_helics.values()) or "none"
        detail = f" ({exc})" if exc is not None else ""
        return SimulationError(f"{self.name}: the HELICS side {what}{detail}; broker {p.broker_address}, the bridge "
                               f"subscribes to HELICS {waits}")

    def _wait(self, what: str, done: Any, complete: Any, deadline: float | None = None) -> Any:
        """Wait for an asynchronous HELICS call (``done()`` true), bounded by `WAIT_SHARE` of the scenario's
        timeout: the cosim federates waiting on the bridge give up at the whole timeout, so the bridge's own
        error, which says what HELICS did not do, comes first."""
        limit = WAIT_SHARE * self.scenario.timeout / SECOND
        if deadline is None:
            deadline = time.monotonic() + limit
        self.pending = what
        probe_at = time.monotonic() + PROBE_AFTER_S
        while not done():
            now = time.monotonic()
            if now > deadline:
                raise self._fail(f"did not answer {what} within {limit:g} s")
            if self.watch is not None and now >= probe_at:
                self._probe(what)
                probe_at = time.monotonic() + PROBE_EVERY_S
            if self.broker_proc is not None and self.broker_proc.poll() is not None:
                raise self._fail(f"lost its broker (helics_broker exited with {self.broker_proc.returncode}) during "
                                 f"{what}")
            self.fed.poll()  # (an abort of the cosim run ends the wait)
            time.sleep(POLL_S)  # (polling HELICS's completion flag under a deadline, not synchronising a test)
        self.pending = None
        try:
            return complete()
        except Exception as exc:  # helics.HelicsException: lost comms, a federate in error, ...
            raise self._fail(f"failed during {what}", exc) from exc

    def _probe(self, what: str) -> None:
        """Fail, naming it, if a HELICS federate the bridge depends on has lost its process."""
        import helics as h

        assert self.watch is not None
        found = self.watch.dead(h, self.hfed)
        if found is not None:
            core, names = found
            who = ", ".join(repr(n) for n in names)
            raise self._fail(f"lost federate {who} during {what}: its process is gone (its core "
                             f"{core.name} at {core.host}:{core.port} refuses connections)")

    def _start_broker(self) -> None:
        p: HelicsParams = self.params
        cmd = broker_command()
        if cmd is None:
            raise ScenarioError('kind helics with broker: start needs helics_broker: pip install "cosim[helics]"')
        port = p.broker_address.rpartition(":")[2]
        log = broker_log(self.out_dir, self.name).open("wb")
        self.broker_proc = subprocess.Popen(
            [*cmd, "--core_type=tcp", f"--federates={p.broker_federates}", f"--port={port}",
             f"--tick={parse_duration(p.tick) // 1_000_000}ms", f"--timeout={self.scenario.timeout // 1_000_000}ms",
             "--loglevel=warning"], stdout=log, stderr=subprocess.STDOUT)
        log.close()

    def initialize(self, fed: Federate) -> None:
        """Join the HELICS federation and enter its executing mode (granted 0). Here, not in ``setup``: the
        bridge has registered with the coordinator, so a HELICS side that does not come is reported as the
        bridge's failure."""
        import helics as h

        p: HelicsParams = self.params
        deadline = time.monotonic() + WAIT_SHARE * self.scenario.timeout / SECOND  # (joining included)
        if p.broker == "start":
            self._start_broker()
        fi = h.helicsCreateFederateInfo()
        h.helicsFederateInfoSetCoreTypeFromString(fi, "tcp")
        connect_ms = self.scenario.timeout // 2_000_000  # (connecting: half the timeout)
        h.helicsFederateInfoSetCoreInitString(  # (a refused connection is retried twice per 100 ms: a broker
            # just started, or started late by hand, listens within the connecting time)
            fi, f"--federates=1 --broker_address={p.broker_address} --tick={parse_duration(p.tick) // 1_000_000}ms "
                f"--timeout={connect_ms}ms --networkretries={max(5, connect_ms // 50)}")
        h.helicsFederateInfoSetTimeProperty(fi, h.HELICS_PROPERTY_TIME_PERIOD, fed.grid.period / SECOND)
        if fed.grid.offset:
            h.helicsFederateInfoSetTimeProperty(fi, h.HELICS_PROPERTY_TIME_OFFSET, fed.grid.offset / SECOND)
        h.helicsFederateInfoSetFlagOption(fi, h.HELICS_FLAG_UNINTERRUPTIBLE, True)
        h.helicsFederateInfoSetFlagOption(fi, h.HELICS_FLAG_TERMINATE_ON_ERROR, True)
        try:
            self.hfed = h.helicsCreateValueFederate(p.helics_name or self.name, fi)
        except Exception as exc:  # helics.HelicsException: no broker within the timeout, a duplicate name, ...
            raise self._fail("could not be joined", exc) from exc
        for hkey, inp, to in self.ins:
            pub = h.helicsFederateRegisterGlobalPublication(self.hfed, hkey, h.HELICS_DATA_TYPE_DOUBLE, to.unit)
            self.hpubs.append((pub, inp, to))
        for out, m in self.outs:
            hin = h.helicsFederateRegisterSubscription(self.hfed, m.key, m.unit)
            h.helicsInputSetDefaultDouble(hin, m.default)
            self.hins.append((hin, out, m))
        h.helicsFederateEnterExecutingModeAsync(self.hfed)
        self._wait("entering executing mode (is every HELICS federate started?)",
                   lambda: h.helicsFederateIsAsyncOperationCompleted(self.hfed),
                   lambda: h.helicsFederateEnterExecutingModeComplete(self.hfed), deadline)
        self.t_helics = 0
        try:
            self.watch = CoreWatch.discover(h, self.hfed)
        except Exception:  # helics.HelicsException: a query unanswered; HELICS's own heartbeat remains
            self.watch = None

    def step(self, fed: Federate, grant: Grant) -> None:
        import helics as h

        if fed.time > self.t_helics:
            h.helicsFederateRequestTimeAsync(self.hfed, fed.time / SECOND)
            granted = self._wait(f"the time request for t={fed.time / SECOND:g} s",
                                 lambda: h.helicsFederateIsAsyncOperationCompleted(self.hfed),
                                 lambda: h.helicsFederateRequestTimeComplete(self.hfed))
            if round(granted * SECOND) != fed.time:
                raise self._fail(f"granted t={granted!r} s where the bridge requested {fed.time} ns (set the HELICS "
                                 "federates' periods to multiples of the bridge's)")
            self.t_helics = fed.time
        for hin, out, m in self.hins:
            out.publish(one_number(m.type, h.helicsInputGetDouble(hin), out.key))
        for pub, inp, to in self.hpubs:
            if inp.value is not None:
                h.helicsPublicationPublishDouble(pub, inp.value.number_field(to.field, to.key))

    def finish(self, fed: Federate, ok: bool) -> None:
        try:
            if self.hfed is not None and self.pending is not None:
                # left waiting (a timeout, or the cosim run aborted): with an asynchronous call pending, every
                # HELICS call (free, local error, the library's own exit handler, pyhelics's finaliser of the
                # federate object) blocks until the federation moves, which a missing HELICS federate never
                # does; the process exits without them
                import helics as h

                atexit.unregister(h.helicsCloseLibrary)
                finalizer = getattr(self.hfed, "_finalizer", None)
                if finalizer is not None:
                    finalizer.detach()
            elif self.hfed is not None:
                import helics as h

                if ok:
                    h.helicsFederateDisconnectAsync(self.hfed)
                    self._wait("disconnecting", lambda: h.helicsFederateIsAsyncOperationCompleted(self.hfed),
                               lambda: h.helicsFederateDisconnectComplete(self.hfed))
                else:  # (tells the HELICS side, with TERMINATE_ON_ERROR, that the federation is over)
                    with contextlib.suppress(Exception):  # (a HELICS side already gone cannot be told)
                        h.helicsFederateLocalError(self.hfed, -1, f"cosim federate {self.name} failed")
                h.helicsFederateFree(self.hfed)
        finally:
            if self.broker_proc is not None:
                if not ok:  # (a failed federation: the broker would wait for HELICS's heartbeat to end)
                    self.broker_proc.terminate()
                try:
                    self.broker_proc.wait(timeout=2.0)
                except subprocess.TimeoutExpired:
                    self.broker_proc.kill()
                    self.broker_proc.wait(timeout=5.0)


def broker_log(out_dir: Path, name: str) -> Path:
    """Where a bridge that started its broker writes the broker's output."""
    return out_dir / f"{name}.helics_broker.log"
