"""Arming and flight-mode state machine of one simulated autopilot, as a table.

Modes (PX4 numbering, see mavlink_dialect/modes.py):

* ``POSCTL`` -- the autopilot flies level at its cruise speed on its current
  course (what PX4's fixed-wing position mode does with centred sticks). It
  is the boot mode and the failsafe mode.
* ``OFFBOARD`` -- the vehicle follows the companion's acceleration setpoints.

Disarmed, the vehicle applies no input. ``TRANSITIONS`` below is the whole
state machine: each row is (event, guard, result, next armed, next mode,
STATUSTEXT). The first row whose event matches and whose guard holds wins.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass, replace

from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.modes import MainMode, PlaneMode

SUPPORTED_MODES = (MainMode.POSCTL, MainMode.OFFBOARD)


@dataclass(frozen=True, slots=True)
class FlightState:
    armed: bool
    mode: MainMode | PlaneMode
    """A PX4 main mode (generic and px4 vehicles), or an ArduPlane mode (ardupilot ones,
    whose mode changes are ``sitl_plant.ardupilot``'s; only the arming rows apply)."""


@dataclass(frozen=True, slots=True)
class Conditions:
    """What the guards look at when an event happens."""

    in_air: bool
    """The vehicle is flying (armed and moving): disarming needs force."""
    setpoint_fresh: bool
    """A valid setpoint arrived within the setpoint-loss timeout."""


class Event(enum.Enum):
    ARM = "arm"
    DISARM = "disarm"
    FORCE_DISARM = "force_disarm"
    SET_POSCTL = "set_posctl"
    SET_OFFBOARD = "set_offboard"
    SETPOINT_LOST = "setpoint_lost"


Guard = Callable[[FlightState, Conditions], bool]
KEEP = None


def always(_: FlightState, __: Conditions) -> bool:
    return True


def _armed(s: FlightState, _: Conditions) -> bool:
    return s.armed


def _disarmed(s: FlightState, _: Conditions) -> bool:
    return not s.armed


def _in_air(_: FlightState, c: Conditions) -> bool:
    return c.in_air


def _on_ground(s: FlightState, c: Conditions) -> bool:
    return s.armed and not c.in_air


def _in_offboard(s: FlightState, _: Conditions) -> bool:
    return s.mode == MainMode.OFFBOARD


def _setpoints_fresh(_: FlightState, c: Conditions) -> bool:
    return c.setpoint_fresh


@dataclass(frozen=True, slots=True)
class Transition:
    event: Event
    guard: Guard
    result: int
    """MAV_RESULT of the command that caused the event."""
    armed: bool | None
    mode: MainMode | None
    text: str | None
    """STATUSTEXT announcing the change, if any."""


ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED

TRANSITIONS: tuple[Transition, ...] = (
    Transition(Event.ARM, _armed, ACCEPTED, KEEP, KEEP, None),
    Transition(Event.ARM, always, ACCEPTED, True, KEEP, "Armed"),
    Transition(Event.DISARM, _disarmed, ACCEPTED, KEEP, KEEP, None),
    Transition(Event.DISARM, _in_air, DENIED, KEEP, KEEP, "Disarming denied: vehicle in air"),
    Transition(Event.DISARM, _on_ground, ACCEPTED, False, KEEP, "Disarmed"),
    Transition(Event.FORCE_DISARM, _armed, ACCEPTED, False, KEEP, "Disarmed by force"),
    Transition(Event.FORCE_DISARM, always, ACCEPTED, KEEP, KEEP, None),
    Transition(Event.SET_POSCTL, always, ACCEPTED, KEEP, MainMode.POSCTL, "Mode: POSCTL"),
    Transition(Event.SET_OFFBOARD, _in_offboard, ACCEPTED, KEEP, KEEP, None),
    Transition(
        Event.SET_OFFBOARD, _setpoints_fresh, ACCEPTED, KEEP, MainMode.OFFBOARD, "Mode: OFFBOARD"
    ),
    Transition(
        Event.SET_OFFBOARD, always, REJECTED, KEEP, KEEP, "Offboard rejected: no setpoint stream"
    ),
    Transition(
        Event.SETPOINT_LOST,
        _in_offboard,
        ACCEPTED,
        KEEP,
        MainMode.POSCTL,
        "Failsafe: offboard setpoints lost, POSCTL",
    ),
    Transition(Event.SETPOINT_LOST, always, ACCEPTED, KEEP, KEEP, None),
)


def apply(
    state: FlightState, event: Event, conditions: Conditions
) -> tuple[FlightState, int, str | None]:
    """The state after ``event``, the command result, and the text to announce."""
    for row in TRANSITIONS:
        if row.event is event and row.guard(state, conditions):
            new = state
            if row.armed is not None:
                new = replace(new, armed=row.armed)
            if row.mode is not None:
                new = replace(new, mode=row.mode)
            return new, int(row.result), row.text
    raise AssertionError(f"no transition for {event}")  # every event ends with an `always` row


def event_for_mode(main_mode: int) -> Event | None:
    """The event of a DO_SET_MODE request, or None for a mode this vehicle lacks."""
    if main_mode == MainMode.POSCTL:
        return Event.SET_POSCTL
    if main_mode == MainMode.OFFBOARD:
        return Event.SET_OFFBOARD
    return None
