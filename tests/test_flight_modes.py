"""The arming and mode table: every (state, event, conditions) combination."""

from __future__ import annotations

import itertools

import pytest

from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.modes import MainMode
from sitl_plant.flight_modes import (
    SUPPORTED_MODES,
    TRANSITIONS,
    Conditions,
    Event,
    FlightState,
    apply,
)

STATES = [FlightState(armed, mode) for armed in (False, True) for mode in SUPPORTED_MODES]
CONDITIONS = [Conditions(in_air, fresh) for in_air in (False, True) for fresh in (False, True)]
ALL = list(itertools.product(STATES, list(Event), CONDITIONS))


def expected(state: FlightState, event: Event, c: Conditions) -> tuple[FlightState, int]:
    """The specification, written independently of the table."""
    ok, denied, rejected = (
        mavlink.MAV_RESULT_ACCEPTED,
        mavlink.MAV_RESULT_DENIED,
        mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
    )
    if event is Event.ARM:
        return FlightState(True, state.mode), ok
    if event is Event.FORCE_DISARM:
        return FlightState(False, state.mode), ok
    if event is Event.DISARM:
        if state.armed and c.in_air:
            return state, denied
        return FlightState(False, state.mode), ok
    if event is Event.SET_POSCTL:
        return FlightState(state.armed, MainMode.POSCTL), ok
    if event is Event.SET_OFFBOARD:
        if state.mode == MainMode.OFFBOARD or c.setpoint_fresh:
            return FlightState(state.armed, MainMode.OFFBOARD), ok
        return state, rejected
    assert event is Event.SETPOINT_LOST
    if state.mode == MainMode.OFFBOARD:
        return FlightState(state.armed, MainMode.POSCTL), ok
    return state, ok


@pytest.mark.parametrize(("state", "event", "conditions"), ALL)
def test_every_transition_follows_the_specification(
    state: FlightState, event: Event, conditions: Conditions
) -> None:
    new, result, text = apply(state, event, conditions)
    assert (new, result) == expected(state, event, conditions)
    if new != state:
        assert text, "every change is announced"


def test_failsafe_is_announced_as_such() -> None:
    _, _, text = apply(FlightState(True, MainMode.OFFBOARD), Event.SETPOINT_LOST, CONDITIONS[0])
    assert text is not None
    assert text.startswith("Failsafe")


def test_every_announcement_fits_one_statustext() -> None:
    assert all(len(row.text) <= 50 for row in TRANSITIONS if row.text)
