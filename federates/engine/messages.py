"""Message models exchanged between cosim federates.

Every value on the bus is one of these pydantic models, serialised as JSON. Field descriptions carry units, so
the JSON Schema written into the MCAP log (and shown in Foxglove) documents itself. Powers are per unit of the
device's own rating unless a field name says otherwise.

Key naming (relative to ``cosim/<run-id>/``): a publication is ``<federate>/<name>``, for example
``grid/gfm/gfm1`` (a GFM's local measurements) or ``dac-gfm1/pset`` (the set-point the inverter sees).
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from federates.errors import SimulationError

__all__ = [
    "ONE_NUMBER",
    "AnyMessage",
    "AttackRecord",
    "BusMeasurement",
    "CollapseEvent",
    "DieselMeasurement",
    "GflMeasurement",
    "GfmMeasurement",
    "GridEvent",
    "GridEvents",
    "LoadPower",
    "LoadScale",
    "OneNumber",
    "Scalar",
    "Setpoint",
    "SwitchState",
    "TripEvent",
    "TripEvents",
    "one_number",
]


class _Msg(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class AnyMessage(BaseModel):
    """Any message, its fields as they arrived: for a subscriber that reads one field of whatever type the
    publisher sends (a bridge or an FMU input taking ``f_hz`` of a `GfmMeasurement`); `number_field` reads it."""

    model_config = ConfigDict(frozen=True, extra="allow")

    def number_field(self, name: str, key: str) -> float:
        """Field ``name`` as a float; `SimulationError` naming ``key`` and the fields it has when it has none."""
        fields = self.model_extra or {}
        value = fields.get(name)
        if isinstance(value, bool) or not isinstance(value, int | float):
            has = ", ".join(f"{k} ({type(v).__name__})" for k, v in fields.items()) or "none"
            raise SimulationError(f"{key} has no number field {name!r} (its fields: {has}); name one with "
                                  "field: in the mapping")
        return float(value)


class Scalar(_Msg):
    """A single number, for toy federates and benchmarks."""

    value: float = Field(description="value (unit given by the publication)")


class Setpoint(_Msg):
    """Active-power set-point for one inverter or generator."""

    p_pu: float = Field(description="active-power set-point, pu of the device rating")


class LoadScale(_Msg):
    """A load block's demand relative to its base value (the grid's ``inputs.loads``, signal ``scale``)."""

    p_scale: float = Field(ge=0, allow_inf_nan=False, description="active power, multiple of the base P")
    q_scale: float | None = Field(None, ge=0, allow_inf_nan=False,
                                  description="reactive power, multiple of the base Q (None: p_scale)")


class LoadPower(_Msg):
    """A load block's demand in kW and kvar (the grid's ``inputs.loads``, signal ``power``), shared among its
    loads in proportion to their base powers."""

    p_kw: float = Field(ge=0, allow_inf_nan=False, description="active power of the whole block, kW")
    q_kvar: float | None = Field(None, ge=0, allow_inf_nan=False,
                                 description="reactive power of the whole block, kvar (None: the base power "
                                 "factor, Q scaled as P)")


class SwitchState(_Msg):
    """A network switch's state (the grid's ``inputs.switches``): a protection relay's or an operator's."""

    closed: bool = Field(description="true: closed (conducting)")


class GfmMeasurement(_Msg):
    """The local measurements a DAC agent may see of its own grid-forming inverter (paper: x = (w, P, Q))."""

    f_hz: float = Field(description="inverter droop frequency, Hz")
    p_pu: float = Field(description="filtered active power output, pu of rating")
    q_pu: float = Field(description="filtered reactive power output, pu of rating")
    s_pu: float = Field(description="apparent power output, pu of rating")
    v_pu: float = Field(description="filtered terminal voltage magnitude, pu")
    pset_pu: float = Field(description="set-point the inverter is applying, pu of rating")


class GflMeasurement(_Msg):
    """A grid-following inverter's output and ride-through state."""

    f_hz: float = Field(description="PLL frequency, Hz")
    p_pu: float = Field(description="active power output, pu of rating")
    q_pu: float = Field(description="reactive power output, pu of rating")
    v_pu: float = Field(description="terminal voltage magnitude, pu")
    tripped: bool = Field(description="true while tripped by its IEEE 1547-2018 protection")


class DieselMeasurement(_Msg):
    """A diesel generator's speed and output."""

    f_hz: float = Field(description="rotor electrical frequency, Hz")
    p_pu: float = Field(description="electrical active power output, pu of rating")
    q_pu: float = Field(description="reactive power output, pu of rating")
    pref_pu: float = Field(description="governor load reference, pu of rating")


class BusMeasurement(_Msg):
    """Frequency and voltage at a monitored bus."""

    f_hz: float = Field(description="bus frequency from the filtered angle derivative, Hz")
    v_pu: float = Field(description="mean phase voltage magnitude, pu")


class TripEvent(_Msg):
    """A protection trip: a GFL's IEEE 1547-2018 must-trip zone, or a diesel's or GFM's relay stage."""

    device: str = Field(description="device name")
    kind: str = Field(description="what tripped: gfl, gfm or diesel")
    t_s: float = Field(description="simulated time of the trip, s")
    reason: str = Field(description="which zone or stage, e.g. 'UF2 f<56.5 Hz for 0.16 s'")


class TripEvents(_Msg):
    """Every trip of one step (several devices can trip in the same step; a publication keeps one value a step)."""

    trips: list[TripEvent] = Field(min_length=1, description="the trips, in the simulator's device order")


class CollapseEvent(_Msg):
    """The grid solver declared the system collapsed (no convergence or out of physical range)."""

    t_s: float = Field(description="simulated time, s")
    cause: str = Field(description="all_sources_tripped, frequency_out_of_range, voltage_out_of_range, "
                       "solver_diverged, device_model_failed or loss_of_synchronism (grid.sim.CollapseCause)")
    reason: str = Field(description="what went out of range")


class GridEvent(_Msg):
    """A scheduled change the grid solver applied: switching, a load step, a re-dispatch or a set-point step."""

    kind: str = Field(description="switch, load, redispatch, gfl_ref or pset (the scenario's event kinds)")
    target: str = Field(description="the switch, load (or 'all'), diesel, GFL or GFM it acts on")
    at_s: float = Field(description="scheduled time, s (applied in the first grid step at or after it)")
    detail: str = Field(description="what changed, e.g. 'closed' or 'p_scale=1.3'")


class GridEvents(_Msg):
    """Every scheduled event applied in one grid step (one value a step, as for trips)."""

    events: list[GridEvent] = Field(min_length=1, description="the events, in the scenario's order")


class AttackRecord(_Msg):
    """What the attacker did to one set-point message."""

    target: str = Field(description="attacked set-point key")
    mode: str = Field(description="attack mode: mask, bias, scale, freeze, replay, delay or drop")
    original_pu: float | None = Field(description="value the secondary controller sent, pu (None: none yet)")
    forged_pu: float | None = Field(description="value forwarded instead, pu (None: dropped)")


#: the messages of one number, by the name a mapping's ``type`` gives, with the field the number fills (a bridge
#: or an FMU output that sets a GFM's set-point, a load block's scale or a switch publishes one of these)
OneNumber = Literal["Scalar", "Setpoint", "LoadScale", "SwitchState"]
ONE_NUMBER: dict[str, tuple[type[BaseModel], str]] = {
    "Scalar": (Scalar, "value"), "Setpoint": (Setpoint, "p_pu"), "LoadScale": (LoadScale, "p_scale"),
    "SwitchState": (SwitchState, "closed"),
}


def one_number(type_name: str, value: float, key: str) -> BaseModel:
    """The `ONE_NUMBER` message ``type_name`` holding ``value``; `SimulationError` naming publication ``key`` when
    the message refuses it (a negative load scale, a switch state other than 0 or 1)."""
    model, field = ONE_NUMBER[type_name]
    try:
        return model.model_validate({field: value})
    except ValidationError as exc:
        err = exc.errors()[0]
        raise SimulationError(f"{key}: {value!r} does not make a {type_name} ({field}: {err['msg']})") from None
