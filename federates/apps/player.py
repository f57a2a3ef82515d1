"""``kind: player``: time series from a CSV file published as cosim values (GridLAB-D's and HELICS's player).

The file (a path relative to the scenario file's folder, `federates.scenario.kinds.find_file`)
has a header row; its first column is the time, ``t_s`` (seconds) or ``t_ns`` (integer nanoseconds), strictly
increasing and not negative; the other columns hold numbers. A ``.player`` file is GridLAB-D's player format
(``2000-01-01 00:00:00,1.0`` then absolute times or ``+15m,1.2``; t = 0 at its first time), one column
``value``. ``publish`` maps each publication to its message:

- ``load: p_scale`` publishes column ``p_scale`` as a `Scalar` ``value``;
- ``block: {type: LoadScale, columns: {p_scale: p, q_scale: q}}`` fills the fields of a `LoadScale` (or
  `LoadPower`, `Setpoint`, `SwitchState`, `Scalar`) from columns (a `SwitchState`'s ``closed``: 1 or 0);
- without ``publish``, every value column is a `Scalar` publication of its own name.

Time: a row at t is published at t, the player's step at t (its requests go from row to row, rounded up to
its ``period``; rows that fall into one period publish the last of them). A subscriber sees it at its first
step after t, as any value (the delivery rule): a grid at 1 ms that takes ``block`` as a load input applies a
row at 5 s at 5.001 s, exactly as a scripted event at 5.001 s. Rows at t = 0 are the initial values; before the
first row a publication has no value (a subscriber's default holds). Rows after the stop time are not played.

Every problem of the file (missing, a column the mapping names that it lacks, a time that does not increase, a
cell that is not a finite number, a value its message refuses) is found by `Player.check`, so ``cosim
validate`` and ``cosim run`` refuse the scenario with exit 2, one line each, before anything starts.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from federates.apps.base import App
from federates.engine.federate import Federate, Grant, Publication
from federates.engine.messages import LoadPower, LoadScale, Scalar, Setpoint, SwitchState
from federates.engine.timing import SECOND
from federates.errors import ScenarioError
from federates.scenario.kinds import find_file

__all__ = ["MESSAGE_TYPES", "Player", "PlayerParams", "read_table"]

#: the message types a player publishes, by the name a scenario gives
MESSAGE_TYPES: dict[str, type[BaseModel]] = {
    "Scalar": Scalar, "LoadScale": LoadScale, "LoadPower": LoadPower, "Setpoint": Setpoint,
    "SwitchState": SwitchState,
}
_TIME_COLUMNS = {"t_s": SECOND, "t_ns": 1}
_MAX_PROBLEMS = 10  # a broken file of thousands of rows: the first ten, and how many more


class PublishMap(BaseModel):
    model_config = ConfigDict(extra="forbid")

    type: Literal["Scalar", "LoadScale", "LoadPower", "Setpoint", "SwitchState"] = Field(
        "Scalar", description="message type of the publication")
    columns: dict[str, str] = Field(description="message field -> CSV column")


class PlayerParams(BaseModel):
    model_config = ConfigDict(extra="forbid")

    file: str = Field(description="CSV file, relative to the scenario's folder; first column t_s or t_ns")
    publish: dict[str, str | PublishMap] | None = Field(
        None, description="publication -> column (a Scalar) or {type, columns}; default: every column a Scalar")


def _maps(params: PlayerParams, columns: list[str]) -> dict[str, PublishMap]:
    if params.publish is None:
        return {c: PublishMap(columns={"value": c}) for c in columns}
    return {pub: PublishMap(columns={"value": m}) if isinstance(m, str) else m for pub, m in params.publish.items()}


_GLD_UNITS = {"s": SECOND, "m": 60 * SECOND, "h": 3600 * SECOND, "d": 86400 * SECOND}


def _gridlabd_rows(path: Path, rows: list[list[str]]) -> tuple[list[list[str]], list[int], list[str]]:
    """A GridLAB-D player file's lines (``YYYY-MM-DD HH:MM:SS[ TZ],value`` or ``+N[s|m|h|d],value``, ``#``
    comments) as a ``t_ns,value`` table, t = 0 at its first (absolute) time, the line of each of its rows, and
    its problems."""
    import datetime as dt

    out: list[list[str]] = [["t_ns", "value"]]
    lines: list[int] = []
    problems: list[str] = []
    t0: dt.datetime | None = None
    t = 0
    for k, row in enumerate(rows, start=1):
        if not row or not row[0].strip() or row[0].lstrip().startswith("#"):
            continue
        stamp = row[0].strip()
        if stamp.startswith("+"):
            n, unit = stamp[1:-1], _GLD_UNITS.get(stamp[-1])
            try:
                if unit is None or t0 is None:
                    raise ValueError
                t += round(float(n) * unit)
            except ValueError:
                problems.append(f"{path}, line {k}: {stamp!r}: a relative time is +N with s, m, h or d, after an "
                                "absolute one")
                continue
        else:
            try:
                when = dt.datetime.strptime(" ".join(stamp.split()[:2]), "%Y-%m-%d %H:%M:%S")
            except ValueError:
                problems.append(f"{path}, line {k}: {stamp!r} is not a time (YYYY-MM-DD HH:MM:SS, or +N[s|m|h|d])")
                continue
            t0 = t0 or when
            t = round((when - t0).total_seconds() * SECOND)
        out.append([str(t), *row[1:]])
        lines.append(k)
    return out, lines, problems


def read_table(path: Path) -> tuple[int, list[str], list[int], list[list[float]], list[str]]:
    """The file's time unit (ns per unit), value columns, row times (ns), rows of values, and its problems. A
    ``.player`` file is read as GridLAB-D's player format (one column, ``value``; `_gridlabd_rows`)."""
    problems: list[str] = []
    try:
        with path.open(newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        return 1, [], [], [], [f"{path}: cannot be read as CSV ({exc})"]
    lines = list(range(2, len(rows) + 1))  # (the file's line of each data row: "row N" in the problems)
    if path.suffix == ".player":
        rows, lines, problems = _gridlabd_rows(path, rows)
    if not rows or not rows[0]:
        return 1, [], [], [], [f"{path}: empty; the first row names the columns, e.g. t_s,p_scale"]
    header = [h.strip() for h in rows[0]]
    unit = _TIME_COLUMNS.get(header[0])
    if unit is None:
        return 1, [], [], [], [f"{path}: the first column is {header[0]!r}; name it t_s (seconds) or t_ns (ns)"]
    columns = header[1:]
    times: list[int] = []
    values: list[list[float]] = []
    for k, row in zip(lines, rows[1:], strict=True):
        if not any(cell.strip() for cell in row):
            continue  # (a blank line)
        if len(row) != len(header):
            problems.append(f"{path}, row {k}: {len(row)} cells, the header has {len(header)}")
            continue
        try:
            t = int(row[0]) if unit == 1 else round(float(row[0]) * unit)
        except ValueError:
            problems.append(f"{path}, row {k}: time {row[0]!r} is not a number")
            continue
        if t < 0 or (times and t <= times[-1]):
            problems.append(f"{path}, row {k}: time {row[0].strip()} does not come after the row before"
                            if t >= 0 else f"{path}, row {k}: time {row[0].strip()} is negative")
            continue
        vals: list[float] = []
        for c, cell in zip(columns, row[1:], strict=True):
            try:
                v = float(cell)
            except ValueError:
                v = math.nan
            if not math.isfinite(v):
                problems.append(f"{path}, row {k}, column {c}: {cell.strip()!r} is not a finite number")
            vals.append(v)
        times.append(t)
        values.append(vals)
    return unit, columns, times, values, problems


def _messages(params: PlayerParams, path: Path) -> tuple[dict[str, type[BaseModel]], list[int],
                                                          dict[str, list[BaseModel]], list[str]]:
    """Each publication's type and its message per row, and every problem of the file and the mapping."""
    _unit, columns, times, values, problems = read_table(path)
    maps = _maps(params, columns)
    types: dict[str, type[BaseModel]] = {}
    series: dict[str, list[BaseModel]] = {}
    for pub, m in maps.items():
        model = types[pub] = MESSAGE_TYPES[m.type]
        missing = [c for c in m.columns.values() if c not in columns]
        unknown = [fld for fld in m.columns if fld not in model.model_fields]
        if missing:
            problems.append(f"params.publish.{pub}: no column {', '.join(missing)} in {path.name} "
                            f"(it has {', '.join(columns) or 'none'})")
        if unknown:
            problems.append(f"params.publish.{pub}: {m.type} has no field {', '.join(unknown)} "
                            f"(it has {', '.join(model.model_fields)})")
        if missing or unknown:
            continue
        index = {fld: columns.index(c) for fld, c in m.columns.items()}
        msgs: list[BaseModel] = []
        for t, row in zip(times, values, strict=True):
            try:
                msgs.append(model.model_validate({fld: row[i] for fld, i in index.items()}))
            except ValidationError as exc:
                err = exc.errors()[0]
                where = ".".join(str(x) for x in err["loc"])
                problems.append(f"params.publish.{pub}: the row at t = {t / SECOND:g} s gives {m.type}.{where} "
                                f"{err['input']!r}: {err['msg']}")
        series[pub] = msgs
    if len(problems) > _MAX_PROBLEMS:
        problems = [*problems[:_MAX_PROBLEMS], f"... and {len(problems) - _MAX_PROBLEMS} more problems"]
    return types, times, series, problems


class Player(App):
    """Publishes time series from a CSV file (params.file) at their times: load profiles, set-points, switching."""

    Params = PlayerParams
    io_note: ClassVar[str] = "outputs: one publication per params.publish entry (default: per CSV column)"

    @classmethod
    def check(cls, name: str, params: Any, scenario: Any) -> list[str]:
        try:
            path = find_file(params.file, "player file")
        except ScenarioError as exc:
            return [f"params.file: {exc}"]
        return _messages(params, path)[3]

    def setup(self, fed: Federate) -> None:
        p: PlayerParams = self.params
        path = find_file(p.file, "player file")
        types, self.times, self.series, problems = _messages(p, path)
        if problems:
            raise ScenarioError(problems, source=f"federates.{self.name}")
        self.pubs: dict[str, Publication[Any]] = {
            pub: fed.publish(pub, model, description=f"played from {path.name}") for pub, model in types.items()}
        self.next_row = 0

    def _play_to(self, t: int) -> None:
        """Publish, per publication, the last row at or before ``t`` that has not been played."""
        last = self.next_row
        while last < len(self.times) and self.times[last] <= t:
            last += 1
        if last > self.next_row:
            for pub, out in self.pubs.items():
                out.publish(self.series[pub][last - 1])
        self.next_row = last

    def initialize(self, fed: Federate) -> None:
        self._play_to(0)

    def step(self, fed: Federate, grant: Grant) -> None:
        self._play_to(grant.time)

    def next_request(self, fed: Federate) -> tuple[int, bool]:
        if self.next_row < len(self.times):
            return max(self.times[self.next_row], fed.time + 1), False
        return fed.stop_time + 1, False  # (nothing more to play: done)
