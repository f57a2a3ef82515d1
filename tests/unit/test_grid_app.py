"""The grid federate app's set-point handling: what `GridApp.step` hands to `GridSim.advance` each grant."""

from __future__ import annotations

from pathlib import Path

from federates.apps.grid_app import GridApp
from federates.engine.federate import Federate
from federates.engine.messages import Setpoint
from federates.engine.timing import MS
from federates.engine.transport import MemoryHub
from federates.scenario import load_scenario
from grid.sim import GridInputs, PsetStep

ROOT = Path(__file__).resolve().parents[2]


def test_a_set_point_applies_when_it_arrives_and_holds_until_the_next_one() -> None:
    """An input's value is applied at the grant it arrives at and stays in force while none arrives; a `pset`
    event overrides it until the input next delivers a value (the event's "overrides its input")."""
    sc = load_scenario(ROOT / "scenarios" / "black_start.yaml")[0]
    spec = sc.federates["grid"]
    app = GridApp("grid", GridApp.Params.model_validate(spec.params), sc, spec, Path("."))
    fed = Federate("grid", run_id="t", transport=MemoryHub().transport())
    app.setup(fed)
    fed.state = "executing"  # (no coordinator: the app's step is driven by hand)
    app.initialize(fed)
    gfm, k = app.sim.gfm, 0
    inp = app.inputs["gfm2"]

    def grant(t_ms: int, value: float | None) -> float:
        inp.value, inp.updated = (Setpoint(p_pu=value), True) if value is not None else (inp.value, False)
        fed.time = t_ms * MS
        app.step(fed, None)  # type: ignore[arg-type]  (GridApp.step does not read the grant)
        return float(gfm._pset[k])

    assert grant(1, 0.3) == 0.3
    assert grant(2, None) == 0.3  # nothing new arrived: the last set-point holds
    app.sim.advance(3 * MS, GridInputs(events=[PsetStep(4 * MS, "gfm2", 0.6)]))
    assert grant(4, None) == 0.6  # the event acted, and an input that delivered nothing does not undo it
    assert grant(5, None) == 0.6
    assert grant(6, 0.35) == 0.35  # the input's next value takes over again
    fed.close()


def test_every_trip_of_a_step_is_published() -> None:
    """Several devices tripping in one step are one `TripEvents` value: a publication keeps one value a step,
    so publishing them one by one recorded only the last."""
    import json

    from grid.devices.ride_through import TripEvent as GridTrip
    from grid.sim import StepReport

    sc = load_scenario(ROOT / "scenarios" / "black_start.yaml")[0]
    spec = sc.federates["grid"]
    app = GridApp("grid", GridApp.Params.model_validate(spec.params), sc, spec, Path("."))
    fed = Federate("grid", run_id="t", transport=MemoryHub().transport())
    app.setup(fed)
    fed.state = "executing"
    app.initialize(fed)
    trips = tuple(GridTrip(n, 13.369, "UF2: 56.49 Hz < 56.5 Hz for 0.160 s") for n in ("gfl1", "gfl2", "gfl3"))
    app.sim.advance = lambda t, inputs=None: StepReport(trips, False, None, None)  # type: ignore[method-assign]
    fed.time = MS
    app.step(fed, None)  # type: ignore[arg-type]
    staged = json.loads(fed._staged["events/trip"])
    assert [(t["device"], t["kind"]) for t in staged["trips"]] == [("gfl1", "gfl"), ("gfl2", "gfl"), ("gfl3", "gfl")]
    fed.close()


def test_scheduled_events_are_published_in_the_step_that_applies_them() -> None:
    """Switching and re-dispatch (the scenario's ``events``) are recorded on ``grid/events/scheduled``: one
    `GridEvents` value in the step to t for the events due in (t - dt, t], the ones the simulator reports it
    applied (`grid.sim.StepReport.events`)."""
    import json

    from grid.sim import StepReport

    sc = load_scenario(ROOT / "scenarios" / "black_start.yaml")[0]
    spec = sc.federates["grid"]
    app = GridApp("grid", GridApp.Params.model_validate(spec.params), sc, spec, Path("."))
    fed = Federate("grid", run_id="t", transport=MemoryHub().transport())
    app.setup(fed)
    fed.state = "executing"
    app.initialize(fed)
    # the simulator's report without its physics: the events it holds, due by t (grid.sim's own test checks
    # that it reports them so); the app publishes what is reported
    pending = list(app.sim._events)

    def advance_to(t: int, inputs: object = None) -> StepReport:
        due = tuple(ev for ev in pending if ev.t_ns <= t)
        del pending[: len(due)]
        return StepReport((), False, None, None, events=due)

    app.sim.advance = advance_to  # type: ignore[method-assign]
    published: dict[int, dict] = {}
    for t in (1999 * MS, 2000 * MS, 2001 * MS, 8000 * MS, 12000 * MS, 12001 * MS):
        fed._staged.clear()
        fed.time = t
        app.step(fed, None)  # type: ignore[arg-type]
        if "events/scheduled" in fed._staged:
            published[t] = json.loads(fed._staged["events/scheduled"])
    assert sorted(published) == [2000 * MS, 8000 * MS, 12000 * MS]
    assert published[2000 * MS]["events"] == [{"kind": "switch", "target": "Sw4", "at_s": 2.0, "detail": "opened"}]
    assert [(e["kind"], e["target"], e["detail"]) for e in published[8000 * MS]["events"]] == [
        ("redispatch", f"dg{k}", "f_ref_hz=60.0") for k in (1, 2, 3)]
    assert published[12000 * MS]["events"][0]["detail"] == "closed"
    fed.close()
