"""The companion's own pose from LOCAL_POSITION_NED and ATTITUDE, between and past samples."""

from __future__ import annotations

import math

import pytest

from companion.own_state import OwnStateTracker
from mavlink_dialect.codec import MavCodec
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.geodesy import ned_to_geodetic
from mavlink_dialect.telemetry import attitude_message, local_position_ned_message


def wire(msg: object) -> object:
    return MavCodec(9, 191).decode(MavCodec(9, 1).encode(msg)).messages[0]


def feed(
    tracker: OwnStateTracker, t: float, x: float, v: float, chi: float, chi_rate: float
) -> None:
    ms = round(t * 1000)
    tracker.on_local_position(wire(local_position_ned_message(ms, (x, 0.0, -5.0), v, 0.0, 0.0)))
    tracker.on_attitude(wire(attitude_message(ms, chi, 0.0, chi_rate, 0.0)))


def test_a_state_needs_both_messages_and_the_step_needs_equal_stamps() -> None:
    tracker = OwnStateTracker()
    assert (
        tracker.on_local_position(wire(local_position_ned_message(10, (1, 2, 3), 1.0, 0, 0)))
        is None
    )
    assert tracker.complete_stamp_ms() is None
    tracker.on_attitude(wire(attitude_message(0, 0.5, 0.0, 0.0, 0.0)))
    assert tracker.complete_stamp_ms() is None  # stamps differ
    state = tracker.on_attitude(wire(attitude_message(10, 0.5, 0.1, 0.0, 0.0)))
    assert state is not None
    assert tracker.complete_stamp_ms() == 10
    assert (state.pos_ned_m, state.speed_m_s) == ((1.0, 2.0, 3.0), pytest.approx(1.0))
    # Course and flight-path angle are the velocity's (north, level); the body's are ATTITUDE's.
    assert (state.chi_rad, state.gamma_rad) == pytest.approx((0.0, 0.0))
    assert (state.body_yaw_rad, state.body_pitch_rad) == pytest.approx((0.5, 0.1))


def test_nearly_still_the_course_is_the_attitudes() -> None:
    tracker = OwnStateTracker()
    tracker.on_local_position(wire(local_position_ned_message(0, (0, 0, 0), 0.0, 0, 0)))
    state = tracker.on_attitude(wire(attitude_message(0, 1.0, 0.2, 0.0, 0.0)))
    assert state is not None
    assert (state.chi_rad, state.gamma_rad) == pytest.approx((1.0, 0.2))


def test_non_finite_telemetry_is_refused_and_counted() -> None:
    tracker = OwnStateTracker()
    tracker.on_local_position(wire(local_position_ned_message(0, (0, 0, 0), 1.0, 0, 0)))
    tracker.on_attitude(wire(attitude_message(0, 0.0, 0.0, 0.0, 0.0)))
    good = tracker.latest
    bad = wire(local_position_ned_message(10, (float("nan"), 0, 0), 1.0, 0, 0))
    assert tracker.on_local_position(bad) is None
    assert tracker.refused == 1
    assert tracker.latest is good


def test_positions_between_samples_are_exact_for_constant_acceleration() -> None:
    tracker = OwnStateTracker()
    a = 2.0
    for k in range(3):  # x = t^2 (v = 2t) sampled at 0, 10, 20 ms
        t = k * 0.01
        feed(tracker, t, t * t, a * t, 0.0, 0.0)
    pose = tracker.pose_at(0.016)
    assert pose is not None
    assert pose.pos_ned_m[0] == pytest.approx(0.016**2, abs=1e-7)  # float32 telemetry


def test_angles_interpolate_across_the_wrap_and_extrapolate_with_the_rates() -> None:
    tracker = OwnStateTracker()
    feed(tracker, 0.0, 0.0, 1.0, 3.1, 0.0)
    feed(tracker, 0.01, 0.01, 1.0, -3.1, 0.0)  # through +-pi
    between = tracker.pose_at(0.005)
    assert between is not None
    assert abs(between.chi_rad) == pytest.approx(3.14159, abs=1e-3)
    feed(tracker, 0.02, 0.02, 1.0, 1.0, 2.0)  # turning at 2 rad/s
    ahead = tracker.pose_at(0.026)
    assert ahead is not None
    assert ahead.chi_rad == pytest.approx(1.0 + 2.0 * 0.006, abs=1e-6)
    assert ahead.pos_ned_m[0] == pytest.approx(0.02 + 0.006, abs=1e-6)
    before = tracker.pose_at(-1.0)
    assert before is not None
    assert before.pos_ned_m[0] == 0.0


HOME = (47.397742, 8.545594, 488.0)


def global_position(
    ms: int, pos_ned_m: tuple[float, float, float], vel: tuple[float, float, float]
) -> object:
    """GLOBAL_POSITION_INT as an autopilot sends it: 1e-7 deg, mm AMSL, cm/s."""
    lat, lon, alt = ned_to_geodetic(pos_ned_m, *HOME)
    vx, vy, vz = (round(v * 100) for v in vel)
    return wire(
        mavlink.MAVLink_global_position_int_message(
            ms, round(lat * 1e7), round(lon * 1e7), round(alt * 1000), 0, vx, vy, vz, 0
        )
    )


def test_global_position_round_trips_around_home_within_its_resolution() -> None:
    tracker = OwnStateTracker(home=HOME)
    pos, vel = (1234.567, -2345.678, -87.654), (12.344, -6.789, 1.236)
    tracker.on_global_position(global_position(40, pos, vel))
    state = tracker.on_attitude(wire(attitude_message(40, 0.5, 0.0, 0.0, 0.0)))
    assert state is not None
    assert tracker.complete_stamp_ms() == 40
    # 1e-7 deg is 1.1 cm of latitude, 0.75 cm of longitude here; altitude in mm
    assert state.pos_ned_m == pytest.approx(pos, abs=0.01)
    assert state.vel_ned_m_s == pytest.approx(vel, abs=0.005)  # cm/s
    assert state.speed_m_s == pytest.approx(math.hypot(*vel), abs=0.01)


def test_a_global_position_of_lat_lon_zero_is_no_position_yet() -> None:
    tracker = OwnStateTracker(home=HOME)
    empty = mavlink.MAVLink_global_position_int_message(10, 0, 0, 0, 0, 0, 0, 0, 0)
    assert tracker.on_global_position(wire(empty)) is None
    tracker.on_attitude(wire(attitude_message(10, 0.0, 0.0, 0.0, 0.0)))
    assert tracker.refused == 1
    assert tracker.latest is None and tracker.complete_stamp_ms() is None
    tracker.on_global_position(global_position(20, (5.0, 0.0, -1.0), (1.0, 0.0, 0.0)))
    tracker.on_global_position(global_position(10, (4.0, 0.0, -1.0), (1.0, 0.0, 0.0)))
    assert tracker.out_of_order == 1
