"""Conformance of the emulated PX4 fixed-wing in offboard, driven as a real one is.

Setpoints are SET_POSITION_TARGET_LOCAL_NED of the generated dialect with the
px4 profile's type_mask 3072 (position, velocity, acceleration; yaw and yaw
rate ignored), sent on the companion link of a ``PlantCore`` in simulation time.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
import pytest

from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.modes import MainMode, main_mode_of
from mavlink_dialect.setpoint import accel_setpoint_message
from sitl_plant.px4 import TYPE_MASK_PATH
from tests.test_autopilot_ardupilot import CRUISE, DT, HEIGHT, Bench, config

VELOCITY_ONLY = 0b110111000111  # position, acceleration, yaw, yaw rate ignored


def px4(**emulation: Any) -> Bench:
    return Bench(config("px4", "offboard", **emulation))


def path_setpoint(
    time_boot_ms: int,
    pos_ned_m: tuple[float, float, float],
    vel_ned_m_s: tuple[float, float, float],
    accel_ned_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0),
    type_mask: int = TYPE_MASK_PATH,
    frame: int = mavlink.MAV_FRAME_LOCAL_NED,
) -> Any:
    return mavlink.MAVLink_set_position_target_local_ned_message(
        time_boot_ms, 1, 1, frame, type_mask, *pos_ned_m, *vel_ned_m_s, *accel_ned_m_s2, 0.0, 0.0
    )


def test_heartbeat_says_px4_fixed_wing_in_offboard() -> None:
    bench = px4()
    bench.run(1.0)
    beat = bench.take("HEARTBEAT")[-1]
    assert beat.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert beat.type == mavlink.MAV_TYPE_FIXED_WING
    assert main_mode_of(beat.custom_mode) == MainMode.OFFBOARD


def fly_line(bench: Bench, seconds: float, speed_m_s: float) -> None:
    """A straight path north through the origin at the flight's height, its velocity's
    magnitude ``speed_m_s`` (not a speed PX4 flies)."""
    bench.run(
        seconds,
        lambda: bench.send(
            path_setpoint(bench.core.time_boot_ms, (0.0, 0.0, -HEIGHT), (speed_m_s, 0.0, 0.0))
        ),
    )


@pytest.mark.parametrize("setpoint_speed_m_s", [3.0, 40.0])
def test_3072_converges_onto_a_straight_path_at_trim_speed_whatever_the_velocity(
    setpoint_speed_m_s: float,
) -> None:
    bench = px4()
    bench.core.state[0, 1] = 40.0  # 40 m east of the path
    bench.core.state[0, 2] = -HEIGHT - 10.0  # and 10 m above it
    fly_line(bench, 40.0, setpoint_speed_m_s)
    _x, y, z, v, chi, _gamma = bench.state
    assert abs(y) < 0.05
    assert abs(math.degrees(chi)) < 0.2
    assert -z == pytest.approx(HEIGHT, abs=0.05)
    assert v == pytest.approx(CRUISE, abs=0.01)
    counters = bench.vehicle.counters
    assert counters.setpoints_accepted == 4000
    assert counters.ignored == {}


def test_3072_converges_onto_a_circle_of_the_curvature_of_the_acceleration() -> None:
    """Each step the setpoint is the circle's point nearest to the vehicle, the tangent
    velocity (3 m/s: its magnitude is no speed) and the centripetal acceleration that gives
    a radius of 150 m at that velocity."""
    radius_m, tangent_m_s = 150.0, 3.0
    bench = px4()
    bench.core.state[0, 0] = -120.0  # inside the circle (centre at the origin)

    def send() -> None:
        x, y = bench.state[:2]
        bearing = math.atan2(y, x)
        n, e = math.cos(bearing), math.sin(bearing)
        point = (radius_m * n, radius_m * e, -HEIGHT)
        velocity = (-e * tangent_m_s, n * tangent_m_s, 0.0)  # clockwise
        centripetal = tangent_m_s**2 / radius_m
        accel = (-n * centripetal, -e * centripetal, 0.0)
        bench.send(path_setpoint(bench.core.time_boot_ms, point, velocity, accel))

    bench.run(60.0, send)
    radii = []
    for _ in range(round(20.0 / DT)):
        send()
        bench.step()
        radii.append(math.hypot(*bench.state[:2]))
    assert max(abs(r - radius_m) for r in radii) < 0.01
    assert bench.state[3] == pytest.approx(CRUISE, abs=0.01)
    # the curvature feed-forward banks as a steady turn of that radius at trim speed
    assert bench.vehicle.bank[0] == pytest.approx(
        math.atan(CRUISE**2 / radius_m / 9.80665), abs=0.01
    )


def test_without_the_curvature_the_circle_is_followed_with_a_larger_error() -> None:
    radius_m = 150.0
    bench = px4()
    bench.core.state[0, 0] = -radius_m

    def send() -> None:
        x, y = bench.state[:2]
        bearing = math.atan2(y, x)
        n, e = math.cos(bearing), math.sin(bearing)
        point = (radius_m * n, radius_m * e, -HEIGHT)
        bench.send(path_setpoint(bench.core.time_boot_ms, point, (-e, n, 0.0)))

    bench.run(60.0, send)
    assert abs(math.hypot(*bench.state[:2]) - radius_m) > 0.1  # 20 times the error with it


def test_do_change_speed_is_accepted_and_not_applied() -> None:
    bench = px4()
    assert bench.command(mavlink.MAV_CMD_DO_CHANGE_SPEED, 0, 25.0, -1) == 0
    fly_line(bench, 5.0, CRUISE)
    assert bench.state[3] == pytest.approx(CRUISE, abs=0.01)
    counters = bench.vehicle.counters
    assert counters.ignored == {"do_change_speed:not_applied": 1}
    assert counters.commands == {f"{mavlink.MAV_CMD_DO_CHANGE_SPEED}:0": 1}


def set_param(bench: Bench, name: str, value: float) -> Any:
    """PARAM_SET (REAL32) as a ground station or companion sends it; its PARAM_VALUE."""
    bench.take("PARAM_VALUE")
    bench.send(
        mavlink.MAVLink_param_set_message(
            1, 1, name.encode("ascii"), value, mavlink.MAV_PARAM_TYPE_REAL32
        )
    )
    (echo,) = bench.take("PARAM_VALUE")
    assert echo.param_id == name
    return echo


def test_a_runtime_fw_airspd_trim_is_the_speed_offboard_path_following_flies() -> None:
    bench = px4()
    fly_line(bench, 2.0, CRUISE)
    echo = set_param(bench, "FW_AIRSPD_TRIM", CRUISE + 3.0)
    assert echo.param_value == pytest.approx(CRUISE + 3.0)
    assert echo.param_type == mavlink.MAV_PARAM_TYPE_REAL32
    fly_line(bench, 1.0, CRUISE)  # the airspeed setpoint slews at PX4's 1 m/s^2
    px4_state = bench.vehicle.px4
    assert px4_state is not None
    assert px4_state.airspeed_setpoint_m_s == pytest.approx(CRUISE + 1.0, abs=0.011)
    fly_line(bench, 15.0, CRUISE)
    assert bench.state[3] == pytest.approx(CRUISE + 3.0, abs=0.01)
    assert abs(bench.state[1]) < 0.05  # still on the path
    set_param(bench, "FW_AIRSPD_TRIM", CRUISE - 2.0)
    fly_line(bench, 15.0, CRUISE)
    assert bench.state[3] == pytest.approx(CRUISE - 2.0, abs=0.01)
    assert bench.vehicle.counters.setpoints_accepted == 3300


def test_the_trim_flown_is_clamped_to_fw_airspd_min_and_max() -> None:
    bench = px4()
    values = bench.vehicle.params.values
    assert values["FW_AIRSPD_MIN"] == pytest.approx(CRUISE * 10 / 15)  # PX4's 10/15/20
    assert values["FW_AIRSPD_MAX"] == pytest.approx(CRUISE * 20 / 15)
    high = set_param(bench, "FW_AIRSPD_TRIM", 40.0)
    assert high.param_value == pytest.approx(40.0)  # stored as set, flown at the bound
    fly_line(bench, 20.0, CRUISE)
    assert bench.state[3] == pytest.approx(CRUISE * 20 / 15, abs=0.01)
    set_param(bench, "FW_AIRSPD_MAX", 30.0)
    fly_line(bench, 20.0, CRUISE)
    assert bench.state[3] == pytest.approx(30.0, abs=0.01)
    set_param(bench, "FW_AIRSPD_TRIM", 5.0)
    fly_line(bench, 30.0, CRUISE)
    assert bench.state[3] == pytest.approx(CRUISE * 10 / 15, abs=0.01)


def test_only_a_px4_vehicle_has_the_airspeed_bounds() -> None:
    names = {spec.name for spec in Bench(config("generic", "offboard")).vehicle.params.specs}
    assert "FW_AIRSPD_TRIM" in names and "FW_AIRSPD_MIN" not in names
    params = px4().vehicle.params
    assert {"FW_AIRSPD_MIN", "FW_AIRSPD_MAX"} <= {spec.name for spec in params.specs}
    assert params.count == len(params.values)


@pytest.mark.parametrize(
    "frame",
    [
        mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
        mavlink.MAV_FRAME_BODY_OFFSET_NED,
        mavlink.MAV_FRAME_GLOBAL,
    ],
)
def test_an_unsupported_frame_is_refused_and_changes_nothing(frame: int) -> None:
    bench = px4()
    bench.send(path_setpoint(0, (0.0, 100.0, -HEIGHT), (0.0, 20.0, 0.0)))
    before = bench.vehicle.px4.setpoint if bench.vehicle.px4 else None
    bench.send(path_setpoint(0, (0.0, 0.0, -HEIGHT), (20.0, 0.0, 0.0), frame=frame))
    assert bench.vehicle.px4 is not None and bench.vehicle.px4.setpoint == before
    assert bench.vehicle.counters.setpoints_refused == {"unsupported_frame": 1}


@pytest.mark.parametrize(
    ("mask", "cause"), [(VELOCITY_ONLY, "velocity_only"), (3135, "acceleration_only")]
)
def test_a_setpoint_without_position_gives_no_guidance_and_the_vehicle_flies_level(
    mask: int, cause: str
) -> None:
    bench = px4()
    bench.core.state[0, 4] = 0.3  # on a course of 0.3 rad
    bench.run(
        5.0,
        lambda: bench.send(
            path_setpoint(bench.core.time_boot_ms, (0, 0, 0), (0, 20, 0), (0, 5, 0), mask)
        ),
    )
    _x, _y, z, v, chi, _gamma = bench.state
    assert chi == pytest.approx(0.3, abs=1e-9)
    assert -z == pytest.approx(HEIGHT, abs=1e-6)
    assert v == pytest.approx(CRUISE, abs=1e-6)
    assert bench.vehicle.counters.ignored == {f"set_position_target_local_ned:{cause}": 500}
    assert bench.vehicle.flight.mode == MainMode.OFFBOARD  # the stream is alive


def test_offboard_loss_after_com_of_loss_t_falls_back_to_position_mode() -> None:
    bench = px4()
    fly_line(bench, 1.0, CRUISE)
    bench.run(0.9)
    assert bench.vehicle.flight.mode == MainMode.OFFBOARD
    bench.run(0.2)
    after = bench.vehicle.flight
    assert after.mode == MainMode.POSCTL
    assert bench.vehicle.counters.failsafes == 1
    texts = [t.text for t in bench.take("STATUSTEXT")]
    assert "Failsafe: offboard setpoints lost, POSCTL" in texts


def test_fw_r_lim_clamps_the_bank_and_is_a_parameter() -> None:
    bench = px4(roll_limit_deg=20.0)
    assert bench.vehicle.params.values["FW_R_LIM"] == 20.0
    bench.core.state[0, 1] = 200.0
    peak = 0.0

    def send() -> None:
        nonlocal peak
        peak = max(peak, abs(bench.vehicle.bank[0]))
        bench.send(path_setpoint(bench.core.time_boot_ms, (0.0, 0.0, -HEIGHT), (1.0, 0.0, 0.0)))

    bench.run(5.0, send)
    assert math.degrees(peak) == pytest.approx(20.0, abs=0.01)


def test_the_path_law_is_a_second_order_loop_of_the_configured_period_and_damping() -> None:
    """Linearised, the cross-track error obeys e'' + e'/T + V e/(L T) = 0 with the natural
    period ``path_period_s`` and damping ``path_damping`` (sitl_plant/inner_loop.py): with an
    almost instant roll, a small offset oscillates with the damped period P / sqrt(1 - z^2)."""
    period_s, damping = 4.0, 0.2
    bench = px4(path_period_s=period_s, path_damping=damping, roll_time_constant_s=1e-3)
    bench.core.state[0, 1] = 1.0
    crossings: list[float] = []
    last = bench.state[1]

    def send() -> None:
        nonlocal last
        y = bench.state[1]
        if (y > 0) != (last > 0):
            crossings.append(bench.core.time_s)
        last = y
        bench.send(path_setpoint(bench.core.time_boot_ms, (0.0, 0.0, -HEIGHT), (1.0, 0.0, 0.0)))

    bench.run(12.0, send)
    half_periods = [b - a for a, b in itertools.pairwise(crossings)]
    assert len(half_periods) >= 3
    damped = period_s / math.sqrt(1 - damping**2)
    for half in half_periods:
        assert 2 * half == pytest.approx(damped, rel=0.02)


def test_body_ned_velocity_is_rotated_by_the_heading() -> None:
    bench = px4()
    bench.core.state[0, 4] = math.pi / 2  # flying east (the vehicle sees it from the next step)
    bench.step(2)
    body = mavlink.MAV_FRAME_BODY_NED
    bench.send(path_setpoint(0, (0.0, 0.0, -HEIGHT), (1.0, 0.0, 0.0), frame=body))
    setpoint = bench.vehicle.px4.setpoint if bench.vehicle.px4 else None
    assert setpoint is not None and setpoint.course_rad == pytest.approx(math.pi / 2, abs=1e-3)


def test_the_generic_vehicle_still_takes_only_3135() -> None:
    bench = Bench(config("generic"))
    bench.send(path_setpoint(0, (0.0, 0.0, -HEIGHT), (20.0, 0.0, 0.0)))
    bench.send(accel_setpoint_message(0, 1, 1, (0.0, 1.0, 0.0)))
    counters = bench.vehicle.counters
    assert counters.setpoints_refused == {"unsupported_type_mask": 1}
    assert counters.setpoints_accepted == 1


SPECIAL = (math.nan, math.inf, -math.inf, 0.0, -1.0, 1e30, -1e30)


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_whatever_a_peer_sends_every_command_is_acked_and_the_state_stays_finite(
    autopilot: str,
) -> None:
    rng = np.random.default_rng(7)
    bench = Bench(config(autopilot, "offboard"))
    commands = (43000, 43001, 43002, 192, 176, 178)

    def value() -> float:
        return float(rng.choice(SPECIAL)) if rng.random() < 0.3 else float(rng.normal(0, 100))

    for n in range(400):
        kind = n % 4
        if kind == 0:
            q = [value() for _ in range(4)]
            msg = mavlink.MAVLink_set_attitude_target_message(
                0, 1, 1, int(rng.integers(0, 256)), q, 0.0, 0.0, 0.0, value()
            )
        elif kind == 1:
            fields = [value() for _ in range(11)]
            frame, mask = int(rng.choice([0, 1, 7, 8, 9])), int(rng.integers(0, 4096))
            msg = mavlink.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, frame, mask, *fields
            )
        elif kind == 2:
            cmd = int(rng.choice(commands))
            x, y = (int(v) for v in rng.integers(-(2**31), 2**31 - 1, 2))
            frame = int(rng.choice([0, 1, 3, 5, 6, 10]))
            p = [value() for _ in range(4)]
            msg = mavlink.MAVLink_command_int_message(1, 1, frame, cmd, 0, 0, *p, x, y, value())
        else:
            msg = mavlink.MAVLink_set_mode_message(
                1, int(rng.integers(0, 256)), int(rng.integers(0, 20))
            )
        bench.take("COMMAND_ACK")
        bench.send(msg)
        bench.step()
        if kind == 2:
            (ack,) = bench.take("COMMAND_ACK")
            assert ack.command == msg.command
    assert np.isfinite(bench.core.state).all()
    assert all(math.isfinite(a) for a in bench.vehicle.bank)
