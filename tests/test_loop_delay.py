"""The loop delay measured from the autopilot's echo of the commands, and late and
repeated telemetry in the own-state history."""

from __future__ import annotations

import struct

import pytest

from companion.loop_delay import MIN_SAMPLES, LoopDelay
from companion.own_state import OwnStateTracker
from mavlink_dialect.telemetry import attitude_message, local_position_ned_message
from tests.test_own_state import feed, wire

PERIOD = 0.01


def f32(values: tuple[float, float, float]) -> tuple[float, float, float]:
    a, b, c = struct.unpack("<3f", struct.pack("<3f", *values))
    return (a, b, c)


def test_the_echo_of_a_command_gives_how_late_it_acted() -> None:
    delay = LoopDelay(PERIOD)
    for k in range(100):
        delay.sent(k * PERIOD, (0.1 * k, -0.2, 0.003 * k))
    assert delay.delay_s() == 0.0
    # command k (answering the telemetry of k * 10 ms) was flown over the step before
    # (k + 9) * 10 ms: it acted 80 ms after its telemetry
    for k in range(10, 10 + MIN_SAMPLES):
        delay.echoed((k + 9) * PERIOD, f32((0.1 * k, -0.2, 0.003 * k)))
    assert delay.delay_s() == pytest.approx(0.08)
    assert delay.matched == MIN_SAMPLES


def test_an_echo_of_nothing_sent_changes_nothing_and_is_counted() -> None:
    delay = LoopDelay(PERIOD)
    delay.sent(0.0, (1.0, 2.0, 3.0))
    for k in range(5):
        delay.echoed(0.5 + k * PERIOD, (9.0, 9.0, 9.0))  # another sender's setpoint
    assert delay.delay_s() == 0.0
    assert delay.unmatched == 5


def test_the_next_step_echo_of_an_ideal_link_is_no_delay() -> None:
    delay = LoopDelay(PERIOD)
    for k in range(20):
        delay.sent(k * PERIOD, (float(k), 0.0, 0.0))
        delay.echoed((k + 1) * PERIOD, (float(k), 0.0, 0.0))
    assert delay.delay_s() == pytest.approx(0.0, abs=1e-12)


def test_late_telemetry_goes_into_the_history_and_duplicates_are_recognised() -> None:
    tracker = OwnStateTracker()
    feed(tracker, 0.00, 0.0, 1.0, 0.0, 0.0)
    feed(tracker, 0.02, 0.02, 1.0, 0.0, 0.0)
    # the step of 10 ms arrives after that of 20 ms, with a position off the straight line
    tracker.on_local_position(wire(local_position_ned_message(10, (0.5, 0.0, -5.0), 1.0, 0, 0)))
    tracker.on_attitude(wire(attitude_message(10, 0.0, 0.0, 0.0, 0.0)))
    assert tracker.late_used == 1 and tracker.out_of_order == 0
    assert tracker.latest is not None and tracker.latest.time_boot_ms == 20
    pose = tracker.pose_at(0.01)
    assert pose is not None and pose.pos_ned_m[0] == pytest.approx(0.5)  # the late sample
    feed(tracker, 0.02, 0.02, 1.0, 0.0, 0.0)  # the newest again
    tracker.on_local_position(wire(local_position_ned_message(10, (0.5, 0.0, -5.0), 1.0, 0, 0)))
    assert tracker.duplicates == 3
    assert tracker.latest.time_boot_ms == 20
