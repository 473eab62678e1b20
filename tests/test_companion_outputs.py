"""The companion's output profiles: each autopilot's exact wire format, command pacing, ACKs."""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any

import pytest

from companion.config import CompanionConfig
from companion.outputs import OutputStep, make_profile
from companion.outputs.ardupilot import (
    G_M_S2,
    PLANE_GUIDED,
    ArduPlaneOutput,
    quaternion_from_euler,
)
from companion.outputs.px4 import Px4Output, predicted_setpoint
from formation.inmemory import InMemoryFormation
from formation.scenario import load_scenario
from mavlink_dialect.codec import MavCodec
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.setpoint import velocity_frame_to_ned
from mavlink_dialect.telemetry import OwnState
from tests.support.scenarios import scenario_dict, write_scenario

HOME_ALT_M = 488.0


def config(autopilot: str, **changes: Any) -> CompanionConfig:
    data: dict[str, Any] = {
        "sysid": 2,
        "role": "follower",
        "reference_sysid": 1,
        "autopilot": autopilot,
        "limits": {"v_min_m_s": 0.5, "cruise_speed_m_s": 1.5},
    }
    data.update(changes)
    return CompanionConfig.model_validate(data)


def step(
    t: float = 1.0,
    accel: tuple[float, float, float] = (0.0, 0.0, 0.0),
    speed: float = 2.0,
    chi: float = 0.3,
    gamma: float = 0.1,
    desired: tuple[float, float, float] | None = (1.0, 2.0, -10.0),
    desired_vel: tuple[float, float, float] = (2.0, 0.0, -0.5),
    in_mode: bool = True,
    pos: tuple[float, float, float] = (3.0, 4.0, -12.0),
) -> OutputStep:
    h = speed * math.cos(gamma)
    vel = (h * math.cos(chi), h * math.sin(chi), -speed * math.sin(gamma))
    own = OwnState(round(t * 1000), pos, vel, speed, chi, gamma, chi + 0.02, 0.15)
    return OutputStep(
        round(t * 1000),
        t,
        own,
        accel,
        velocity_frame_to_ned(*accel, chi, gamma),
        desired,
        None if desired is None else desired_vel,
        in_mode,
    )


def sent(profile: Any, s: OutputStep) -> list[Any]:
    link = MavCodec(2, 191)
    frames = profile.step_frames(s, link)
    return [MavCodec(250, 1).decode(f).messages[0] for f in frames]


def roll_of(q: list[float]) -> float:
    w, x, y, z = q
    return math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))


def pitch_yaw_of(q: list[float]) -> tuple[float, float]:
    w, x, y, z = q
    return math.asin(2 * (w * y - z * x)), math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def test_generic_is_the_acceleration_only_setpoint() -> None:
    s = step(accel=(0.3, -0.4, 0.5))
    (msg,) = sent(make_profile(config("generic")), s)
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert (msg.type_mask, msg.coordinate_frame, msg.time_boot_ms) == (3135, 1, 1000)
    assert (msg.afx, msg.afy, msg.afz) == pytest.approx(s.accel_ned_m_s2, abs=1e-6)
    assert (msg.x, msg.vx) == (0.0, 0.0)


def test_px4_sends_the_predicted_path_with_position_velocity_and_acceleration() -> None:
    s = step(accel=(0.3, -0.4, 0.5))
    (msg,) = sent(make_profile(config("px4", px4={"horizon_s": 0.5})), s)
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert (msg.type_mask, msg.coordinate_frame, msg.time_boot_ms) == (3072, 1, 1000)
    assert (msg.target_system, msg.target_component) == (2, 1)
    a = s.accel_ned_m_s2
    p, v = s.own.pos_ned_m, s.own.vel_ned_m_s
    h = 0.5
    assert (msg.x, msg.y, msg.z) == pytest.approx(
        tuple(pi + vi * h + ai * h * h / 2 for pi, vi, ai in zip(p, v, a, strict=True)), abs=1e-5
    )
    assert (msg.vx, msg.vy, msg.vz) == pytest.approx(
        tuple(vi + ai * h for vi, ai in zip(v, a, strict=True)), abs=1e-6
    )
    assert (msg.afx, msg.afy, msg.afz) == pytest.approx(a, abs=1e-6)


def test_px4_altitude_can_come_from_the_slot_instead_of_the_prediction() -> None:
    profile = make_profile(config("px4", px4={"altitude_lead_s": 1.5}))
    (msg,) = sent(profile, step(desired=(1.0, 2.0, -10.0), desired_vel=(2.0, 0.0, -0.5)))
    assert msg.z == pytest.approx(-10.0 - 0.5 * 1.5)  # the slot's, climbing 0.5 m/s
    assert (msg.x, msg.y) == pytest.approx((3.0, 4.0))  # the own prediction's (h = 0)
    (lost,) = sent(profile, step(desired=None))
    assert lost.z == pytest.approx(-12.0)  # no slot: the present altitude, held


def test_px4_prediction_at_zero_horizon_is_the_present_state() -> None:
    assert predicted_setpoint((1, 2, 3), (4, 5, 6), (7, 8, 9), 0.0) == ((1, 2, 3), (4, 5, 6))
    assert predicted_setpoint((0, 0, 0), (1, 0, 0), (0, 2, 0), 2.0) == ((2, 4, 0), (1, 4, 0))


def trim_profile(**px4: Any) -> Px4Output:
    profile = make_profile(config("px4", px4={"trim_airspeed_control": True, **px4}))
    assert isinstance(profile, Px4Output)
    return profile


def trims(profile: Px4Output, s: OutputStep) -> list[float]:
    """The FW_AIRSPD_TRIM values the step writes (after its setpoint)."""
    first, *rest = sent(profile, s)
    assert first.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    for msg in rest:
        assert msg.get_type() == "PARAM_SET"
        assert (msg.target_system, msg.target_component) == (2, 1)
        assert (msg.param_id, msg.param_type) == ("FW_AIRSPD_TRIM", 9)  # REAL32
    return [msg.param_value for msg in rest]


def test_px4_trim_airspeed_control_is_opt_in() -> None:
    profile = make_profile(config("px4"))
    assert len(sent(profile, step(accel=(1.0, 0.0, 0.0)))) == 1
    assert profile.counters() == {}


def test_px4_writes_the_trim_only_on_a_change_and_at_most_every_param_period() -> None:
    profile = trim_profile(speed_horizon_s=0.5, speed_deadband_m_s=0.05, param_period_s=0.5)
    assert trims(profile, step(t=1.0, accel=(0.4, 0.0, 0.0))) == pytest.approx([2.2])
    assert trims(profile, step(t=1.3, accel=(2.0, 0.0, 0.0))) == []  # too soon
    assert trims(profile, step(t=1.5, accel=(0.5, 0.0, 0.0))) == []  # within the deadband
    assert trims(profile, step(t=1.6, accel=(-1.0, 0.0, 0.0))) == pytest.approx([1.5])
    assert trims(profile, step(t=2.0, accel=(-1.0, 0.0, 0.0))) == []  # unchanged
    # 100 Hz of a changing command for 10 s: at most 2 Hz
    written = [
        trims(profile, step(t=3.0 + i / 100, accel=(math.sin(i / 10), 0, 0))) for i in range(1000)
    ]
    times = [i / 100 for i, values in enumerate(written) if values]
    assert 15 <= len(times) <= 20
    assert min(b - a for a, b in itertools.pairwise(times)) >= 0.5 - 1e-9
    assert profile.counters()["fw_airspd_trim"] == {"sent": 2 + len(times), "in_force_m_s": None}


def test_px4_trim_target_clamps_and_falls_back_to_the_cruise_speed() -> None:
    profile = trim_profile(airspeed_min_m_s=1.0, airspeed_max_m_s=2.5, speed_deadband_m_s=0.0)
    assert trims(profile, step(t=1.0, accel=(3.0, 0.0, 0.0))) == pytest.approx([2.5])
    assert trims(profile, step(t=2.0, accel=(-3.0, 0.0, 0.0))) == pytest.approx([1.0])
    assert trims(profile, step(t=3.0, desired=None)) == pytest.approx([1.5])  # no reference
    low = trim_profile()  # limits.v_min_m_s 0.5 is the floor without airspeed_min_m_s
    assert trims(low, step(t=1.0, accel=(-5.0, 0.0, 0.0))) == pytest.approx([0.5])


def test_px4_writes_the_trim_only_in_offboard_and_again_on_entering_it() -> None:
    profile = trim_profile()
    assert trims(profile, step(t=1.0, in_mode=False)) == []
    assert trims(profile, step(t=2.0)) == pytest.approx([2.0])
    assert trims(profile, step(t=3.0, in_mode=False)) == []
    assert trims(profile, step(t=3.1)) == pytest.approx([2.0])  # unchanged, but re-entered


def test_px4_counts_the_fw_airspd_trim_param_values() -> None:
    profile = trim_profile()
    trims(profile, step(t=1.0, accel=(0.25, 0.0, 0.0)))

    def value(name: bytes, v: float) -> Any:
        return mavlink.MAVLink_param_value_message(name, v, 9, 30, 1)

    profile.on_param_value(value(b"FW_AIRSPD_TRIM", 2.25))  # the echo
    profile.on_param_value(value(b"FW_AIRSPD_TRIM", 2.25))  # sent again with the unsaved ones
    profile.on_param_value(value(b"FW_R_LIM", 50.0))
    profile.on_param_value(value(b"FW_AIRSPD_TRIM", 1.7))  # someone else's set
    assert profile.counters()["fw_airspd_trim"] == {
        "sent": 1,
        "echoes": 2,
        "values_other": 1,
        "in_force_m_s": pytest.approx(1.7),
    }


@pytest.mark.parametrize(
    "px4",
    [
        {"param_period_s": 0.05},  # above 10 Hz
        {"airspeed_min_m_s": 2.0, "airspeed_max_m_s": 2.0},
        {"speed_horizon_s": 0.0},
    ],
)
def test_px4_trim_settings_are_validated(px4: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        config("px4", px4=px4)


def test_the_emulated_px4_flies_the_trims_the_companion_writes_in_memory(tmp_path: Path) -> None:
    data = scenario_dict(
        "case1",
        duration_s=5.0,
        vehicle_defaults={"autopilot": "px4"},
        companion={"px4": {"trim_airspeed_control": True, "altitude_lead_s": 1.0}},
    )
    formation = InMemoryFormation.from_scenario(load_scenario(write_scenario(tmp_path, data)))
    formation.run()
    for vehicle in formation.plant.vehicles:
        companion = formation.companions[vehicle.index].counters_dict()
        written = companion["fw_airspd_trim"]
        assert isinstance(written, dict)
        assert 2 <= written["sent"] <= 11, vehicle.sysid  # at most every 0.5 s in 5 s
        # every write answered with its echo (the last may come after the last step),
        # routed to the profile, which holds the value in force
        answers = written.get("echoes", 0)
        assert isinstance(answers, int)
        assert written["sent"] - 1 <= answers <= written["sent"], vehicle.sysid
        assert "ignored_param_value" not in companion
        assert written["in_force_m_s"] == vehicle.params.values["FW_AIRSPD_TRIM"]
        assert vehicle.params.values["FW_AIRSPD_TRIM"] != 1.5, vehicle.sysid
        assert vehicle.counters.ignored == {}, vehicle.sysid


def test_ardupilot_sends_roll_only_attitude_targets_from_the_bank_angle_formula() -> None:
    s = step(accel=(0.2, -0.7, 1.3))
    msg = sent(make_profile(config("ardupilot")), s)[0]
    assert msg.get_type() == "SET_ATTITUDE_TARGET"
    assert (msg.time_boot_ms, msg.type_mask) == (1000, 198)
    assert (msg.target_system, msg.target_component) == (2, 1)
    gamma = s.own.gamma_rad
    phi = math.atan2(1.3 * math.cos(gamma), G_M_S2 * math.cos(gamma) + 0.7)
    assert roll_of(msg.q) == pytest.approx(phi, abs=1e-6)
    # pitch and yaw are the vehicle's own (ArduPlane reads only roll with mask 198)
    assert pitch_yaw_of(msg.q) == pytest.approx((0.15, 0.32), abs=1e-6)
    assert (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate, msg.thrust) == (0, 0, 0, 0)


@pytest.mark.parametrize("a_z", [60.0, -60.0])
def test_ardupilot_bank_is_clamped_at_the_roll_limit(a_z: float) -> None:
    profile = make_profile(config("ardupilot", ardupilot={"roll_limit_deg": 30.0}))
    msg = sent(profile, step(accel=(0.0, 0.0, a_z)))[0]
    assert roll_of(msg.q) == pytest.approx(math.copysign(math.radians(30.0), a_z), abs=1e-6)


def test_level_flight_without_turning_is_wings_level() -> None:
    msg = sent(make_profile(config("ardupilot")), step(accel=(0.5, 0.3, 0.0)))[0]
    assert roll_of(msg.q) == pytest.approx(0.0, abs=1e-7)


def test_quaternion_round_trips_euler_angles() -> None:
    q = quaternion_from_euler(0.4, -0.2, 2.9)
    assert sum(c * c for c in q) == pytest.approx(1.0)
    assert (roll_of(list(q)), *pitch_yaw_of(list(q))) == pytest.approx((0.4, -0.2, 2.9))


def commands(msgs: list[Any]) -> dict[int, Any]:
    return {m.command: m for m in msgs if m.get_type() == "COMMAND_INT"}


def test_ardupilot_speed_and_altitude_commands_carry_the_targets() -> None:
    cfg = config("ardupilot", ardupilot={"speed_horizon_s": 2.0, "altitude_lead_s": 1.5})
    s = step(accel=(0.4, 0.0, 0.0), speed=2.0, desired=(1.0, 2.0, -10.0), desired_vel=(2, 0, -0.5))
    cmds = commands(sent(make_profile(cfg), s))
    speed = cmds[43000]
    assert (speed.param1, speed.param2, speed.param3) == pytest.approx((0.0, 2.0 + 0.4 * 2, 0.0))
    assert (speed.target_system, speed.target_component) == (2, 1)
    altitude = cmds[43001]
    assert altitude.frame == mavlink.MAV_FRAME_GLOBAL
    # 10 m above home, climbing at 0.5 m/s: 1.5 s ahead, AMSL
    assert altitude.z == pytest.approx(HOME_ALT_M + 10.0 + 0.5 * 1.5, abs=1e-4)
    assert altitude.param3 == 0.0  # a step (a slew from the current altitude barely climbs)


def test_speed_targets_stay_within_the_airspeed_envelope() -> None:
    cfg = config("ardupilot", ardupilot={"airspeed_max_m_s": 3.0, "airspeed_min_m_s": 1.0})
    high = commands(sent(make_profile(cfg), step(accel=(5.0, 0.0, 0.0))))[43000]
    low = commands(sent(make_profile(cfg), step(accel=(-5.0, 0.0, 0.0))))[43000]
    assert (high.param2, low.param2) == (3.0, 1.0)
    below_v_min = commands(sent(make_profile(config("ardupilot")), step(accel=(-5, 0, 0))))
    assert below_v_min[43000].param2 == 0.5


def test_without_a_reference_it_asks_for_cruise_speed_and_holds_its_height() -> None:
    profile = make_profile(config("ardupilot"))
    cmds = commands(sent(profile, step(accel=(2.0, 0.0, 0.0), desired=None)))
    assert cmds[43000].param2 == pytest.approx(1.5)
    assert cmds[43001].z == pytest.approx(HOME_ALT_M + 12.0)  # own height 12 m
    later = step(t=1.5, desired=None, pos=(3.0, 4.0, -14.0))  # climbed 2 m since
    assert 43001 not in commands(sent(profile, later))  # still holding 12 m
    back = commands(sent(profile, step(t=2.0, pos=(3.0, 4.0, -14.0))))
    assert back[43001].z == pytest.approx(HOME_ALT_M + 10.0 + 0.5)  # the slot's again
    lost_again = commands(sent(profile, step(t=2.5, desired=None, pos=(3.0, 4.0, -14.0))))
    assert lost_again[43001].z == pytest.approx(HOME_ALT_M + 14.0)  # held where it is now


def run_steps(profile: Any, targets: list[float], dt: float = 0.01) -> list[tuple[float, Any]]:
    """Steps with a speed target (through a_x); the speed commands sent, with their time."""
    out = []
    for k, v in enumerate(targets):
        s = step(t=k * dt, accel=(v - 2.0, 0.0, 0.0), speed=2.0)
        cmd = commands(sent(profile, s)).get(43000)
        if cmd is not None:
            out.append((k * dt, cmd))
            profile.on_ack(mavlink.MAVLink_command_ack_message(43000, 0, 0, 0, 2, 191))
    return out


def test_commands_go_only_on_a_meaningful_change_and_at_most_at_10_hz() -> None:
    profile = make_profile(config("ardupilot"))
    # 0.4 s of a target creeping 1 mm a step (4 cm in all: inside the 5 cm deadband),
    # then one that jumps by 0.5 m/s every step
    targets = [3.0 + 0.001 * k for k in range(40)] + [4.0 + 0.5 * k for k in range(60)]
    speeds = run_steps(profile, targets)
    times = [round(t, 6) for t, _ in speeds]
    assert times == [0.0, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]  # then 10 Hz, not 100
    assert [c.param2 for _, c in speeds][:3] == pytest.approx([3.0, 4.0, 9.0])
    steady = run_steps(make_profile(config("ardupilot")), [3.0] * 100)
    assert len(steady) == 1  # nothing changes: sent once


def test_no_commands_outside_guided_and_both_again_on_entering_it() -> None:
    profile = make_profile(config("ardupilot"))
    assert commands(sent(profile, step(t=0.0, in_mode=False))) == {}
    assert set(commands(sent(profile, step(t=0.2)))) == {43000, 43001}
    assert commands(sent(profile, step(t=0.4))) == {}  # unchanged
    sent(profile, step(t=0.6, in_mode=False))
    assert set(commands(sent(profile, step(t=0.8)))) == {43000, 43001}


def ack(command: int, result: int) -> Any:
    return mavlink.MAVLink_command_ack_message(command, result, 0, 0, 2, 191)


def test_acks_are_counted_per_command_and_result() -> None:
    profile = make_profile(config("ardupilot"))
    assert isinstance(profile, ArduPlaneOutput)
    sent(profile, step(t=0.0))
    profile.on_ack(ack(43000, mavlink.MAV_RESULT_ACCEPTED))
    profile.on_ack(ack(43001, mavlink.MAV_RESULT_DENIED))
    profile.on_ack(ack(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_ACCEPTED))  # not its own
    # DENIED: the same target is not sent again; ACCEPTED neither
    assert commands(sent(profile, step(t=0.2))) == {}
    counters = profile.counters()
    assert counters["guided_change_speed"] == {"accepted": 1, "sent": 1}
    assert counters["guided_change_altitude"] == {"denied": 1, "sent": 1}
    assert counters["attitude_targets_sent"] == 2


def test_a_failed_or_unacknowledged_command_is_sent_again() -> None:
    profile = make_profile(config("ardupilot"))
    sent(profile, step(t=0.0))
    profile.on_ack(ack(43000, mavlink.MAV_RESULT_FAILED))  # e.g. not in GUIDED yet
    assert set(commands(sent(profile, step(t=0.1)))) == {43000}
    profile.on_ack(ack(43000, mavlink.MAV_RESULT_ACCEPTED))
    assert commands(sent(profile, step(t=0.9))) == {}
    # the altitude command of t = 0 was never answered: after 1 s it counts, and goes again
    assert set(commands(sent(profile, step(t=1.05)))) == {43001}
    counters = profile.counters()
    assert counters["guided_change_altitude"] == {"sent": 2, "unacknowledged": 1}
    assert counters["guided_change_speed"] == {"accepted": 1, "failed": 1, "sent": 2}


def test_guided_is_an_ardupilot_heartbeat_in_custom_mode_15() -> None:
    def heartbeat(autopilot: int, custom: int) -> Any:
        return mavlink.MAVLink_heartbeat_message(1, autopilot, 0, custom, 4, 3)

    assert PLANE_GUIDED.reached(heartbeat(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 15))
    assert not PLANE_GUIDED.reached(heartbeat(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 10))
    assert not PLANE_GUIDED.reached(heartbeat(mavlink.MAV_AUTOPILOT_PX4, 15))
    assert PLANE_GUIDED.set_mode_params == (1.0, 15.0, 0.0)


@pytest.mark.parametrize(
    ("autopilot", "own_state_source"),
    [("ardupilot", "local"), ("px4", "local"), ("ardupilot", "global")],
)
def test_the_emulated_autopilot_takes_every_message_of_its_profile_in_memory(
    autopilot: str, own_state_source: str, tmp_path: Path
) -> None:
    # The wire contract end to end: plant emulation and companion profile agree on
    # every mask, frame, command and unit (whether the formation converges is the
    # scenario's business, tests/test_formation_run.py).
    data = scenario_dict(
        "case1",
        duration_s=1.0,
        vehicle_defaults={"autopilot": autopilot},
        companion={"own_state_source": own_state_source},
    )
    scenario = load_scenario(write_scenario(tmp_path, data))
    formation = InMemoryFormation.from_scenario(scenario)
    formation.run()
    plant: dict[str, Any] = formation.plant.counters_dict()
    steps = plant["steps"]
    assert steps == 100
    for sysid, vehicle in plant["vehicles"].items():
        assert vehicle["ignored"] == {} and vehicle["lockstep_misses"] == 0, sysid
        if autopilot == "px4":
            assert vehicle["setpoints_accepted"] == steps, sysid
        else:
            assert vehicle["attitude_targets_accepted"] == steps, sysid
    for companion in formation.companions.values():
        counters = companion.counters_dict()
        assert counters["setpoints_sent"] == steps
        assert counters["engaged"] is True
        if autopilot == "ardupilot":
            for command in ("guided_change_speed", "guided_change_altitude"):
                results = counters[command]
                assert isinstance(results, dict)
                # every one accepted, but the last one's ACK may come after the last step
                assert set(results) == {"sent", "accepted"}, command
                assert results["sent"] - 1 <= results["accepted"] <= results["sent"], command
                assert results["sent"] >= 5, command
        if own_state_source == "global":
            assert counters["global_position_stream_granted"] is True


def test_a_push_over_asks_for_no_full_bank() -> None:
    from companion.outputs.ardupilot import bank_angle_rad

    limit = math.radians(45.0)
    # a_y beyond g cos(gamma): no coordinated bank exists; a tiny a_z must stay a small bank
    for a_z in (0.001, -0.001):
        assert abs(bank_angle_rad(12.0, a_z, 0.0, limit)) < 0.01
    assert bank_angle_rad(12.0, 5.0, 0.0, limit) == pytest.approx(limit)  # a real turn
    assert bank_angle_rad(0.0, 9.80665, 0.0, limit) == pytest.approx(math.radians(45.0))


def test_a_global_own_state_needs_its_home_given() -> None:
    with pytest.raises(ValueError, match="needs home"):
        config("generic", own_state_source="global")
    home = {"lat_deg": -35.36, "lon_deg": 149.16, "alt_m": 584.0}
    assert config("generic", own_state_source="global", home=home).home.alt_m == 584.0


@pytest.mark.parametrize("profile", ["ardupilot", "px4"])
def test_an_airspeed_range_upside_down_is_refused_in_one_line(profile: str) -> None:
    from pydantic import ValidationError

    from companion.config import CompanionConfig

    data = {"sysid": 2, "role": "follower", "reference_sysid": 1, "autopilot": profile}
    bounds = {"airspeed_min_m_s": 2.0, "airspeed_max_m_s": 2.0}
    with pytest.raises(ValidationError, match="airspeed_min_m_s must be below airspeed_max_m_s"):
        CompanionConfig.model_validate({**data, profile: bounds})
    ok = CompanionConfig.model_validate({**data, profile: {**bounds, "airspeed_max_m_s": 3.0}})
    assert getattr(ok, profile).airspeed_max_m_s == 3.0
