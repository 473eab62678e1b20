"""Conformance of the emulated ArduPlane, driven as a real one is, in simulation time.

Every input is a pymavlink message of the generated dialect on a vehicle's
companion link of a ``PlantCore``; what the vehicle says comes back decoded by
an independent codec. The facts checked are ArduPlane's (``sitl_plant/ardupilot.py``).
"""

from __future__ import annotations

import math
from typing import Any

import pytest

from mavlink_dialect.codec import MavCodec
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.geodesy import ned_to_geodetic
from mavlink_dialect.modes import PlaneMode
from mavlink_dialect.setpoint import accel_setpoint_message
from sitl_plant.ardupilot import (
    MAV_CMD_GUIDED_CHANGE_ALTITUDE,
    MAV_CMD_GUIDED_CHANGE_HEADING,
    MAV_CMD_GUIDED_CHANGE_SPEED,
    forced_axes,
)
from sitl_plant.config import PlantConfig
from sitl_plant.core import PlantCore
from sitl_plant.inner_loop import G_M_S2
from sitl_plant.vehicle import Vehicle

DT = 0.01
CRUISE = 20.0
HEIGHT = 50.0
HOME_ALT = 488.0
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
FAILED = mavlink.MAV_RESULT_FAILED
RELATIVE = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT


def config(
    autopilot: str = "ardupilot",
    mode: str = "offboard",
    links: dict[str, Any] | None = None,
    **emulation: Any,
) -> PlantConfig:
    vehicle: dict[str, Any] = {
        "links": links or {},
        "sysid": 1,
        "initial": {"pos_ned_m": (0.0, 0.0, -HEIGHT), "v_m_s": CRUISE},
        "cruise_speed_m_s": CRUISE,
        "a_max_m_s2": (20.0, 20.0, 20.0),
        "link": {"port": 30000},
        "camera_to": {"port": 31000},
        "autopilot": autopilot,
    }
    if autopilot == "ardupilot":
        vehicle["ardupilot"] = {"airspeed_min_m_s": 12.0, "airspeed_max_m_s": 28.0, **emulation}
    elif emulation:
        vehicle["px4"] = emulation
    return PlantConfig.model_validate(
        {
            "name": "conformance",
            "dt_s": DT,
            "duration_s": 600.0,
            "seed": 0,
            "vehicles": (vehicle,),
            "start": {"armed": True, "mode": mode},
        }
    )


class Bench:
    """One emulated vehicle in a plant core, a scripted companion on its link."""

    def __init__(self, plant: PlantConfig) -> None:
        self.core = PlantCore(plant)
        self.companion = MavCodec(1, 191)
        self.received: list[Any] = []
        self.send(
            mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
            )
        )
        self.core.start()
        self._collect()

    @property
    def vehicle(self) -> Vehicle:
        return self.core.vehicles[0]

    def send(self, *msgs: Any) -> None:
        self.core.receive_link(0, b"".join(self.companion.encode(m) for m in msgs))
        self._collect()

    def _collect(self) -> None:
        for d in self.core.take_outgoing():
            self.received.extend(MavCodec(254, 1).decode(d.data).messages)

    def step(self, count: int = 1) -> None:
        for _ in range(count):
            self.core.step()
            self._collect()

    def run(self, seconds: float, each_step: Any = None) -> None:
        for _ in range(round(seconds / DT)):
            if each_step is not None:
                each_step()
            self.step()

    def take(self, msg_type: str) -> list[Any]:
        """The messages of a type received since the last take of it."""
        out = [m for m in self.received if m.get_type() == msg_type]
        self.received = [m for m in self.received if m.get_type() != msg_type]
        return out

    def command(
        self, cmd: int, *params: float, command_int: bool = False, **int_fields: Any
    ) -> int:
        """Send a command; the result of its one COMMAND_ACK."""
        p = (*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)[:7]
        if command_int:
            frame = int_fields.get("frame", RELATIVE)
            z = int_fields.get("z", 0.0)
            msg = mavlink.MAVLink_command_int_message(1, 1, frame, cmd, 0, 0, *p[:4], 0, 0, z)
        else:
            msg = mavlink.MAVLink_command_long_message(1, 1, cmd, 0, *p)
        self.take("COMMAND_ACK")
        self.send(msg)
        (ack,) = self.take("COMMAND_ACK")
        assert ack.command == cmd
        return int(ack.result)

    @property
    def state(self) -> tuple[float, float, float, float, float, float]:
        x, y, z, v, chi, gamma = self.core.state[0].tolist()
        return (x, y, z, v, chi, gamma)

    @property
    def roll_rad(self) -> float:
        return self.vehicle.bank[0]

    @property
    def height_m(self) -> float:
        return -self.state[2]


def attitude_target(
    time_boot_ms: int, type_mask: int, roll_deg: float, pitch_deg: float = 0.0, thrust: float = 0.5
) -> Any:
    """SET_ATTITUDE_TARGET with the quaternion of (roll, pitch, yaw 0)."""
    r, p = math.radians(roll_deg) / 2, math.radians(pitch_deg) / 2
    q = (
        math.cos(r) * math.cos(p),
        math.sin(r) * math.cos(p),
        math.cos(r) * math.sin(p),
        -math.sin(r) * math.sin(p),
    )
    return mavlink.MAVLink_set_attitude_target_message(
        time_boot_ms, 1, 1, type_mask, q, 0.0, 0.0, 0.0, thrust
    )


def ardupilot(mode: str = "offboard", **emulation: Any) -> Bench:
    return Bench(config("ardupilot", mode, **emulation))


# -- heartbeat and modes ---------------------------------------------------------


def test_heartbeat_says_arduplane_fixed_wing_guided_as_arduplane_does() -> None:
    bench = ardupilot()
    bench.run(1.0)
    beat = bench.take("HEARTBEAT")[-1]
    assert beat.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert beat.type == mavlink.MAV_TYPE_FIXED_WING
    assert beat.custom_mode == int(PlaneMode.GUIDED) == 15
    assert beat.base_mode == 217  # custom | stabilise | guided | manual input | armed


def test_boot_modes_map_posctl_to_fbwa_and_offboard_to_guided() -> None:
    assert ardupilot("posctl").vehicle.flight.mode is PlaneMode.FBWA
    assert ardupilot("offboard").vehicle.flight.mode is PlaneMode.GUIDED


@pytest.mark.parametrize(
    "mode",
    [
        PlaneMode.MANUAL,
        PlaneMode.CIRCLE,
        PlaneMode.FBWA,
        PlaneMode.AUTO,
        PlaneMode.RTL,
        PlaneMode.LOITER,
        PlaneMode.GUIDED,
    ],
)
def test_do_set_mode_with_the_mode_number_is_accepted_and_heartbeat_carries_it(
    mode: PlaneMode,
) -> None:
    bench = ardupilot("posctl")
    flag = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert bench.command(mavlink.MAV_CMD_DO_SET_MODE, flag, int(mode)) == ACCEPTED
    bench.run(1.0)
    assert bench.take("HEARTBEAT")[-1].custom_mode == mode
    assert bench.core.truth_rows[-1][11] == mode.name


def test_do_set_mode_fails_for_a_mode_it_has_not_and_is_denied_without_the_custom_flag() -> None:
    bench = ardupilot()
    flag = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert bench.command(mavlink.MAV_CMD_DO_SET_MODE, flag, 9) == FAILED
    assert bench.command(mavlink.MAV_CMD_DO_SET_MODE, flag, int(PlaneMode.TAKEOFF)) == FAILED
    assert bench.command(mavlink.MAV_CMD_DO_SET_MODE, 0, int(PlaneMode.LOITER)) == DENIED
    assert bench.vehicle.flight.mode is PlaneMode.GUIDED
    counted = bench.vehicle.counters.commands
    assert counted[f"{mavlink.MAV_CMD_DO_SET_MODE}:{FAILED}"] == 2


def test_asking_for_guided_again_keeps_the_guided_state() -> None:
    bench = ardupilot()
    assert bench.command(MAV_CMD_GUIDED_CHANGE_SPEED, 0, 24, 0, command_int=True) == ACCEPTED
    flag = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert bench.command(mavlink.MAV_CMD_DO_SET_MODE, flag, int(PlaneMode.GUIDED)) == ACCEPTED
    plane = bench.vehicle.ardupilot
    assert plane is not None and plane.airspeed_target_m_s == 24.0
    assert bench.command(mavlink.MAV_CMD_DO_SET_MODE, flag, int(PlaneMode.LOITER)) == ACCEPTED
    assert bench.command(mavlink.MAV_CMD_DO_SET_MODE, flag, int(PlaneMode.GUIDED)) == ACCEPTED
    assert plane.airspeed_target_m_s == CRUISE  # entering a mode resets it


def test_set_mode_message_is_answered_by_a_command_ack_of_command_11() -> None:
    bench = ardupilot()
    flag = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    bench.send(mavlink.MAVLink_set_mode_message(1, flag, int(PlaneMode.LOITER)))
    (ack,) = bench.take("COMMAND_ACK")
    assert (ack.command, ack.result) == (11, ACCEPTED)
    assert bench.vehicle.flight.mode is PlaneMode.LOITER
    bench.send(mavlink.MAVLink_set_mode_message(1, flag, 99))
    (ack,) = bench.take("COMMAND_ACK")
    assert (ack.command, ack.result) == (11, FAILED)


def test_a_generic_vehicle_ignores_set_mode_as_before() -> None:
    bench = Bench(config("generic"))
    bench.send(mavlink.MAVLink_set_mode_message(1, 1, 12))
    assert bench.take("COMMAND_ACK") == []
    assert bench.core.counters["ignored_set_mode"] == 1


# -- GUIDED_CHANGE_* ---------------------------------------------------------------


@pytest.mark.parametrize(
    "cmd",
    [MAV_CMD_GUIDED_CHANGE_SPEED, MAV_CMD_GUIDED_CHANGE_ALTITUDE, MAV_CMD_GUIDED_CHANGE_HEADING],
)
def test_guided_commands_fail_outside_guided(cmd: int) -> None:
    bench = ardupilot("posctl")
    assert bench.command(cmd, 0, 20, 0, command_int=True, z=70.0) == FAILED


def test_guided_change_speed_results() -> None:
    bench = ardupilot()
    speed = MAV_CMD_GUIDED_CHANGE_SPEED
    assert bench.command(speed, 1, 20, 0, command_int=True) == DENIED  # groundspeed
    assert bench.command(speed, 0, 11.9, 0, command_int=True) == FAILED  # below AIRSPEED_MIN
    assert bench.command(speed, 0, 28.1, 0, command_int=True) == FAILED  # above AIRSPEED_MAX
    assert bench.command(speed, 0, 24, 0, command_int=True) == ACCEPTED
    assert bench.command(speed, 0, 22, 0) == ACCEPTED  # COMMAND_LONG reaches it too
    assert bench.vehicle.counters.commands[f"{speed}:{ACCEPTED}"] == 2


def test_guided_change_speed_ramps_at_param3_and_the_speed_follows_first_order() -> None:
    bench = ardupilot(speed_time_constant_s=1.0)
    assert bench.command(MAV_CMD_GUIDED_CHANGE_SPEED, 0, 24, 2.0, command_int=True) == ACCEPTED
    bench.run(1.0)
    plane = bench.vehicle.ardupilot
    assert plane is not None
    assert plane.airspeed_target_m_s == pytest.approx(22.0, abs=0.03)
    bench.run(6.0)
    assert bench.state[3] == pytest.approx(24.0, abs=0.05)
    assert bench.command(MAV_CMD_GUIDED_CHANGE_SPEED, 0, 14, 0, command_int=True) == ACCEPTED
    bench.run(1.0)  # at once (param3 0): 63 % of the step after one time constant
    assert bench.state[3] == pytest.approx(24.0 - 10.0 * (1 - math.exp(-1)), abs=0.05)


def test_guided_change_heading_results() -> None:
    bench = ardupilot()
    heading = MAV_CMD_GUIDED_CHANGE_HEADING
    assert bench.command(heading, 0, 360, 5, command_int=True) == DENIED
    assert bench.command(heading, 0, -1, 5, command_int=True) == DENIED
    assert bench.command(heading, 3, 90, 5, command_int=True) == DENIED
    assert bench.command(heading, 2, 400, 5, command_int=True) == DENIED  # degrees first
    assert bench.command(heading, 0, 90, 5, command_int=True) == ACCEPTED
    assert bench.command(heading, 2, 0, 0, command_int=True) == ACCEPTED  # cancel
    plane = bench.vehicle.ardupilot
    assert plane is not None and plane.heading is None


def test_guided_change_heading_turns_onto_the_course_within_the_lateral_accel_limit() -> None:
    bench = ardupilot()
    assert bench.command(MAV_CMD_GUIDED_CHANGE_HEADING, 0, 90, 3.0, command_int=True) == ACCEPTED
    peak = 0.0

    def watch() -> None:
        nonlocal peak
        peak = max(peak, abs(bench.roll_rad))

    bench.run(30.0, watch)
    assert math.degrees(bench.state[4]) == pytest.approx(90.0, abs=0.5)
    assert peak <= math.atan(3.0 / G_M_S2) + 1e-9
    assert peak > 0.9 * math.atan(3.0 / G_M_S2)


def test_a_forced_roll_takes_priority_over_the_heading_until_it_expires() -> None:
    bench = ardupilot()
    assert bench.command(MAV_CMD_GUIDED_CHANGE_HEADING, 0, 90, 5.0, command_int=True) == ACCEPTED
    steady(bench, 198, 0.0, 0.0, 2.0)  # wings level, forced
    assert abs(math.degrees(bench.state[4])) < 1e-6
    bench.run(20.0)  # the roll expires after 3 s: the heading hold turns onto 90 deg
    assert math.degrees(bench.state[4]) == pytest.approx(90.0, abs=0.5)


def test_guided_change_altitude_results() -> None:
    bench = ardupilot()
    alt = MAV_CMD_GUIDED_CHANGE_ALTITUDE
    assert bench.command(alt, 0, 0, 0, command_int=True, z=0.0) == DENIED
    assert bench.command(alt, 0, 0, 0, command_int=True, z=-1.0) == DENIED
    local = mavlink.MAV_FRAME_LOCAL_NED
    assert bench.command(alt, 0, 0, 0, command_int=True, frame=local, z=70.0) == DENIED
    plane = bench.vehicle.ardupilot
    assert plane is not None and plane.altitude_final_m is None
    assert bench.command(alt, 0, 0, 0, command_int=True, z=70.0) == ACCEPTED
    assert plane.altitude_final_m == 70.0
    amsl = mavlink.MAV_FRAME_GLOBAL
    assert bench.command(alt, 0, 0, 0, command_int=True, frame=amsl, z=HOME_ALT + 60) == ACCEPTED
    assert plane.altitude_final_m == pytest.approx(60.0)
    assert bench.command(alt, 0, 0, 0, 0, 0, 0, 80.0) == ACCEPTED  # COMMAND_LONG: z = param7
    assert plane.altitude_final_m == 80.0
    # mavlink_coordinate_frame_to_location_alt_frame: the _INT frames and terrain (flat
    # at home here) are taken as well
    frames = {
        mavlink.MAV_FRAME_GLOBAL_INT: HOME_ALT + 61,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: 62.0,
        mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT: 63.0,
        mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: 64.0,
    }
    for frame, z in frames.items():
        assert bench.command(alt, 0, 0, 0, command_int=True, frame=frame, z=z) == ACCEPTED
        assert plane.altitude_final_m == pytest.approx(z - HOME_ALT if z > HOME_ALT else z)


def test_negative_rates_are_rates_and_a_fractional_speed_type_is_its_whole_part() -> None:
    """ArduPlane reads fabsf(param3) and int(param1)."""
    bench = ardupilot()
    plane = bench.vehicle.ardupilot
    assert plane is not None
    speed = MAV_CMD_GUIDED_CHANGE_SPEED
    assert bench.command(speed, 0.5, 24, -2.0, command_int=True) == ACCEPTED
    assert plane.airspeed_ramp_m_s2 == 2.0
    assert bench.command(speed, math.nan, 24, 0, command_int=True) == DENIED
    alt = MAV_CMD_GUIDED_CHANGE_ALTITUDE
    assert bench.command(alt, 0, 0, -3.0, command_int=True, z=HEIGHT + 20) == ACCEPTED
    assert plane.altitude_rate_m_s == 3.0


def climbed_in(seconds: float, rate_m_s: float) -> tuple[float, float]:
    """Height gained after a +20 m GUIDED_CHANGE_ALTITUDE at ``rate_m_s``, and the largest
    lead of the altitude TECS holds over the aircraft."""
    bench = ardupilot()
    alt = MAV_CMD_GUIDED_CHANGE_ALTITUDE
    assert bench.command(alt, 0, 0, rate_m_s, command_int=True, z=HEIGHT + 20) == ACCEPTED
    plane = bench.vehicle.ardupilot
    assert plane is not None
    lead = 0.0

    def watch() -> None:
        nonlocal lead
        lead = max(lead, plane.height_target_m - bench.height_m)

    bench.run(seconds, watch)
    return bench.height_m - HEIGHT, lead


def test_the_altitude_slew_tracks_the_aircraft_so_a_rate_limited_climb_is_slow() -> None:
    slow, slow_lead = climbed_in(5.0, 3.0)
    fast, fast_lead = climbed_in(5.0, 0.0)
    # Every 0.1 s the target is the current altitude +- 3 m/s * 0.1 s: it never leads by more
    # than 0.3 m, and the climb asked of TECS is that over its time constant, not 3 m/s.
    assert slow_lead <= 0.3 + 1e-6
    assert 0.3 < slow < 2.5
    assert fast_lead > 15.0
    assert fast > 10.0


def test_altitude_commands_at_10_hz_on_the_step_grid_still_climb() -> None:
    """A lockstep companion commands on the 0.1 s grid; the navigation loop meets each
    command 50 ms later, so the slew moves the target (it would not at the same instant)."""
    bench = ardupilot()
    for n in range(50):
        target = HEIGHT + 20 + 0.01 * n  # a new target each time, as a climbing slot's
        alt = MAV_CMD_GUIDED_CHANGE_ALTITUDE
        assert bench.command(alt, 0, 0, 0, command_int=True, z=target) == ACCEPTED
        bench.run(0.1)
    assert bench.height_m > HEIGHT + 15


def test_altitude_commands_on_the_navigation_ticks_still_climb() -> None:
    """Commands that land on the very step of each navigation tick: in ArduPlane the slew
    runs at least a main-loop pass after the handler, so the target still moves (an
    emulation that measured a zero interval pinned it to the aircraft for good)."""
    bench = ardupilot()
    bench.run(0.05)  # the ticks are at 0.05 s + n * 0.1 s
    for n in range(50):
        target = HEIGHT + 20 + 0.01 * n
        alt = MAV_CMD_GUIDED_CHANGE_ALTITUDE
        assert bench.command(alt, 0, 0, 0, command_int=True, z=target) == ACCEPTED
        bench.run(0.1)
    assert bench.height_m > HEIGHT + 15


def test_a_climb_holds_its_target_once_there() -> None:
    bench = ardupilot()
    alt = MAV_CMD_GUIDED_CHANGE_ALTITUDE
    assert bench.command(alt, 0, 0, 0, command_int=True, z=60.0) == ACCEPTED
    bench.run(20.0)
    assert bench.height_m == pytest.approx(60.0, abs=0.05)


def reposition(bench: Bench, north_m: float, east_m: float, height_m: float, *params: float) -> int:
    """DO_REPOSITION (COMMAND_INT, GLOBAL_RELATIVE_ALT_INT) to a point of the NED frame."""
    home = bench.core.config.home
    lat, lon, _ = ned_to_geodetic((north_m, east_m, 0.0), home.lat_deg, home.lon_deg, 0.0)
    p = (*params, 0.0, 0.0, 0.0, 0.0)[:4]
    msg = mavlink.MAVLink_command_int_message(
        1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_DO_REPOSITION,
        0, 0, *p, round(lat * 1e7), round(lon * 1e7), height_m,
    )  # fmt: skip
    bench.take("COMMAND_ACK")
    bench.send(msg)
    (ack,) = bench.take("COMMAND_ACK")
    return int(ack.result)


def test_do_reposition_moves_the_guided_loiter_and_can_switch_to_guided() -> None:
    bench = ardupilot("posctl")
    assert reposition(bench, 500.0, 0.0, 60.0) == FAILED  # not in GUIDED, no mode-change bit
    assert reposition(bench, 500.0, 0.0, 60.0, -1, 1, 100.0) == ACCEPTED
    assert bench.vehicle.flight.mode is PlaneMode.GUIDED
    long = mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_DO_REPOSITION, 0, -1, 1, 0, 0, 0, 0, 0
    )
    bench.send(long)
    assert bench.take("COMMAND_ACK")[-1].result == mavlink.MAV_RESULT_UNSUPPORTED
    bench.run(120.0)
    x, y = bench.state[:2]
    assert math.hypot(x - 500.0, y) == pytest.approx(100.0, abs=1.0)
    assert bench.height_m == pytest.approx(60.0, abs=0.05)


def test_a_reposition_without_a_finite_altitude_or_a_position_is_denied() -> None:
    bench = ardupilot()
    assert reposition(bench, 500.0, 0.0, math.nan) == DENIED
    relative = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    no_position = bench.command(  # x = y = 0: lat = lon = 0
        mavlink.MAV_CMD_DO_REPOSITION, -1, 1, 0, 0, command_int=True, frame=relative, z=60.0
    )
    assert no_position == DENIED
    plane = bench.vehicle.ardupilot
    assert plane is not None and plane.center_ne_m == (0.0, 0.0)


# -- SET_ATTITUDE_TARGET -------------------------------------------------------------


def test_mask_semantics_of_ardupilot_set_attitude_target() -> None:
    roll_only, roll_pitch = forced_axes(198), forced_axes(196)
    assert (roll_only.roll, roll_only.pitch, roll_only.yaw, roll_only.throttle) == (
        True,
        False,
        False,
        False,
    )
    assert (roll_pitch.roll, roll_pitch.pitch, roll_pitch.yaw) == (True, True, False)
    for mask in (0, 7, 64, 126, 127):  # ATTITUDE_IGNORE clear: every angle is forced
        axes = forced_axes(mask)
        assert axes.roll and axes.pitch and axes.yaw
    assert forced_axes(132).throttle and not forced_axes(196).throttle


def steady(bench: Bench, mask: int, roll_deg: float, pitch_deg: float, seconds: float) -> None:
    bench.run(
        seconds,
        lambda: bench.send(attitude_target(bench.core.time_boot_ms, mask, roll_deg, pitch_deg)),
    )


def test_198_rolls_and_tecs_keeps_height_and_speed() -> None:
    bench = ardupilot()
    steady(bench, 198, 30.0, 10.0, 5.0)
    assert math.degrees(bench.roll_rad) == pytest.approx(30.0, abs=0.01)
    assert bench.height_m == pytest.approx(HEIGHT, abs=0.05)
    assert bench.state[3] == pytest.approx(CRUISE, abs=0.01)
    assert math.degrees(bench.state[5]) == pytest.approx(0.0, abs=0.2)
    counters = bench.vehicle.counters
    assert counters.attitude_targets_accepted == 500
    assert counters.ignored == {}


def test_196_forces_pitch_too() -> None:
    bench = ardupilot()
    steady(bench, 196, 0.0, 10.0, 3.0)
    assert math.degrees(bench.state[5]) == pytest.approx(10.0, abs=0.01)
    assert bench.height_m > HEIGHT + 5.0


def test_a_forced_pitch_is_clamped_to_the_pitch_limits() -> None:
    bench = ardupilot(pitch_max_deg=20.0)
    steady(bench, 196, 0.0, 40.0, 3.0)
    assert math.degrees(bench.state[5]) == pytest.approx(20.0, abs=0.01)


def test_tecs_climbs_at_the_pitch_limit_when_slow_and_far_below_its_target() -> None:
    bench = ardupilot(pitch_max_deg=20.0, climb_rate_max_m_s=50.0)
    bench.core.state[0, 3] = 0.0  # at rest: no climb rate is possible, the pitch is bounded
    alt = MAV_CMD_GUIDED_CHANGE_ALTITUDE
    assert bench.command(alt, 0, 0, 0, command_int=True, z=HEIGHT + 100) == ACCEPTED
    bench.run(3.0)
    assert math.degrees(bench.state[5]) == pytest.approx(20.0, abs=0.01)


def test_a_forced_roll_is_clamped_to_roll_limit_deg_which_param_set_changes() -> None:
    bench = ardupilot()
    bench.send(mavlink.MAVLink_param_set_message(1, 1, b"ROLL_LIMIT_DEG", 25.0, 9))
    (value,) = bench.take("PARAM_VALUE")
    assert value.param_value == 25.0
    steady(bench, 198, 40.0, 0.0, 5.0)
    assert math.degrees(bench.roll_rad) == pytest.approx(25.0, abs=0.01)


def test_attitude_targets_outside_guided_are_ignored_and_counted() -> None:
    bench = ardupilot("posctl")
    steady(bench, 198, 30.0, 0.0, 2.0)
    assert bench.roll_rad == 0.0
    assert bench.vehicle.counters.ignored == {"set_attitude_target:not_guided": 200}
    assert bench.vehicle.counters.attitude_targets_accepted == 0


def test_an_attitude_target_without_a_finite_quaternion_is_ignored_and_counted() -> None:
    bench = ardupilot()
    for q in ((math.nan, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0), (1.0, math.inf, 0.0, 0.0)):
        bench.send(mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 198, q, 0, 0, 0, 0.5))
    assert bench.vehicle.counters.ignored == {"set_attitude_target:bad_quaternion": 3}
    plane = bench.vehicle.ardupilot
    assert plane is not None and plane.forced == {}


def test_yaw_goes_to_the_rudder_and_thrust_follows_trim_throttle() -> None:
    bench = ardupilot(trim_throttle_pct=1.0)
    bench.send(attitude_target(0, 0, 10.0, 0.0, thrust=0.9))  # every axis and thrust
    ignored = bench.vehicle.counters.ignored
    assert ignored == {"set_attitude_target:yaw_to_rudder": 1, "set_attitude_target:thrust": 1}
    bench = ardupilot()  # TRIM_THROTTLE 45: thrust 0.5 asks cruise * 50 / 45 = 22.2 m/s
    steady(bench, 0, 0.0, 0.0, 1.0)
    plane = bench.vehicle.ardupilot
    assert plane is not None and "throttle" in plane.forced
    wanted = CRUISE * 50 / 45
    assert bench.state[3] == pytest.approx(
        CRUISE + (wanted - CRUISE) * (1 - math.exp(-1)), abs=0.02
    )


def test_each_forced_axis_expires_3_s_after_its_last_message() -> None:
    bench = ardupilot(loiter_radius_m=300.0)
    steady(bench, 198, -30.0, 0.0, 1.0)
    last_s = bench.core.time_s - DT
    bench.run(last_s + 3.0 - bench.core.time_s)
    assert math.degrees(bench.roll_rad) == pytest.approx(-30.0, abs=0.05)
    assert dict(bench.vehicle.counters.attitude_target_expiries) == {}
    bench.run(2.0)
    assert dict(bench.vehicle.counters.attitude_target_expiries) == {"roll": 1}
    # back to the guided waypoint: the loiter about where GUIDED was entered steers now
    assert abs(math.degrees(bench.roll_rad) + 30.0) > 10.0
    bench.run(120.0)
    x, y = bench.state[:2]
    assert math.hypot(x, y) == pytest.approx(300.0, abs=3.0)


def test_the_bank_follows_a_first_order_lag_63_percent_after_one_time_constant() -> None:
    bench = ardupilot(roll_time_constant_s=0.5)
    steady(bench, 198, 30.0, 0.0, 0.5)
    (attitude,) = bench.take("ATTITUDE")[-1:]
    assert math.degrees(attitude.roll) == pytest.approx(30.0 * (1 - math.exp(-1)), rel=1e-4)
    assert attitude.rollspeed > 0
    steady(bench, 198, 30.0, 0.0, 0.5)
    assert math.degrees(bench.roll_rad) == pytest.approx(30.0 * (1 - math.exp(-2)), rel=1e-4)


def test_a_banked_vehicle_turns_coordinated_at_g_tan_phi_over_v() -> None:
    bench = ardupilot()
    steady(bench, 198, 30.0, 0.0, 5.0)
    chi_before = bench.state[4]
    steady(bench, 198, 30.0, 0.0, 1.0)
    rate = (bench.state[4] - chi_before) / 1.0
    assert rate == pytest.approx(G_M_S2 * math.tan(math.radians(30.0)) / CRUISE, rel=1e-3)
    attitude = bench.take("ATTITUDE")[-1]
    assert attitude.yawspeed == pytest.approx(rate, rel=1e-3)


def test_an_attitude_target_with_the_steps_stamp_is_the_lockstep_answer() -> None:
    bench = ardupilot()
    bench.step()
    assert bench.core.lockstep_pending() == [0]
    bench.send(attitude_target(bench.core.time_boot_ms - 10, 198, 0.0))
    assert bench.core.lockstep_pending() == [0]  # an older stamp answers nothing
    bench.send(attitude_target(bench.core.time_boot_ms, 198, 0.0))
    assert bench.core.lockstep_pending() == []


def test_through_an_impaired_uplink_an_attitude_target_answers_when_it_arrives() -> None:
    bench = Bench(config("ardupilot", links={"uplink": {"delay_s": 0.05}}))
    bench.step()
    bench.send(attitude_target(bench.core.time_boot_ms, 198, 20.0))
    assert bench.core.lockstep_pending() == []  # answered on arrival
    plane = bench.vehicle.ardupilot
    assert plane is not None and "roll" not in plane.forced  # applied when delivered
    bench.step(10)
    assert "roll" in plane.forced


# -- SET_POSITION_TARGET_LOCAL_NED -------------------------------------------------------


def test_an_acceleration_setpoint_does_nothing_and_is_counted() -> None:
    bench = ardupilot()
    reference = ardupilot()
    for _ in range(100):
        bench.send(accel_setpoint_message(bench.core.time_boot_ms, 1, 1, (0.0, 3.0, -2.0)))
        bench.step()
        reference.step()
    assert bench.state == reference.state
    counters = bench.vehicle.counters
    assert counters.ignored == {"set_position_target_local_ned:frame": 100}
    assert counters.setpoints_accepted == 0


def test_a_local_offset_setpoint_moves_the_guided_altitude_by_minus_z() -> None:
    bench = ardupilot()
    msg = accel_setpoint_message(0, 1, 1, (0.0, 0.0, 0.0))
    msg.coordinate_frame, msg.z = mavlink.MAV_FRAME_LOCAL_OFFSET_NED, -5.0
    bench.send(msg)
    texts = [t.text for t in bench.take("STATUSTEXT")]
    assert texts == ["Change alt to 55.0"]
    bench.run(10.0)
    assert bench.height_m == pytest.approx(HEIGHT + 5.0, abs=0.05)
    fbwa = ardupilot("posctl")
    fbwa.send(msg)
    assert fbwa.vehicle.counters.ignored == {"set_position_target_local_ned:not_guided": 1}


def test_parameters_carry_arduplane_names() -> None:
    bench = ardupilot()
    params = bench.vehicle.params
    names = {spec.name for spec in params.specs}
    assert {"ROLL_LIMIT_DEG", "AIRSPEED_MIN", "AIRSPEED_MAX", "TRIM_THROTTLE"} <= names
    assert "AIRSPEED_CRUISE" in names and "FW_AIRSPD_TRIM" not in names
    assert params.values["AIRSPEED_MIN"] == 12.0
    bench.send(mavlink.MAVLink_param_set_message(1, 1, b"AIRSPEED_MAX", 30.0, 9))
    assert bench.command(MAV_CMD_GUIDED_CHANGE_SPEED, 0, 29, 0, command_int=True) == ACCEPTED
