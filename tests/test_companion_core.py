"""The companion core in memory, against a scripted autopilot and camera."""

from __future__ import annotations

import math
from typing import Any

import pytest

from companion.config import CompanionConfig
from companion.core import CompanionCore
from mavlink_dialect.codec import MavCodec
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.geodesy import ned_to_geodetic
from mavlink_dialect.modes import MainMode, PlaneMode, base_mode, custom_mode
from mavlink_dialect.setpoint import TYPE_MASK_ACCEL_ONLY
from mavlink_dialect.telemetry import attitude_message, local_position_ned_message

DT = 0.01
HOME = (47.397742, 8.545594, 488.0)
"""``HomeConfig``'s default."""


def follower(**changes: Any) -> CompanionConfig:
    data: dict[str, Any] = {
        "sysid": 2,
        "role": "follower",
        "reference_sysid": 1,
        "offset_ned_m": (-2.0, 2.0, 0.0),
        "lockstep": True,
    }
    data.update(changes)
    return CompanionConfig.model_validate(data)


LEADER_PATH = {
    "x_of_t": {"poly": (0.0, 1.0)},
    "y_of_x": {"poly": (0.0,)},
    "z_of_x": {"poly": (-10.0,)},
}


class Autopilot:
    """Scripted vehicle: straight and level north at 2 m/s, and a camera seeing UAV 1."""

    def __init__(self, core: CompanionCore) -> None:
        self.core = core
        self.link = MavCodec(core.sysid, 1)
        self.camera = MavCodec(core.sysid, 100)
        self.sent: list[Any] = []
        self.mode = MainMode.OFFBOARD
        self.armed = True
        self.chi_rad = 0.0
        self.gamma_rad = 0.0
        """The attitude its telemetry reports (the position is north, level, regardless)."""
        self.plane_mode: PlaneMode | None = None
        """An ArduPlane's mode: its HEARTBEAT is ArduPilot's (else PX4-style, generic)."""
        self.global_position = False
        """GLOBAL_POSITION_INT (around the default home) as well as LOCAL_POSITION_NED."""

    def heartbeat(self) -> Any:
        if self.plane_mode is not None:
            armed = mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
            return mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_FIXED_WING,
                mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | armed,
                int(self.plane_mode),
                4,
                3,
            )
        return mavlink.MAVLink_heartbeat_message(
            1, 0, base_mode(self.armed, self.mode), custom_mode(self.mode), 4, 3
        )

    def pos(self, t: float) -> tuple[float, float, float]:
        return (2.0 * t, 0.0, -10.0)

    def telemetry(self, t: float, now: float | None = None, heartbeat: bool = False) -> None:
        ms = round(t * 1000)
        msgs = []
        if heartbeat:
            msgs.append(self.heartbeat())
        msgs += [
            local_position_ned_message(ms, self.pos(t), 2.0, self.chi_rad, self.gamma_rad),
            attitude_message(ms, self.chi_rad, self.gamma_rad, 0.0, 0.0),
        ]
        if self.global_position:
            lat, lon, alt = ned_to_geodetic(self.pos(t), *HOME)
            msgs.append(
                mavlink.MAVLink_global_position_int_message(
                    ms, round(lat * 1e7), round(lon * 1e7), round(alt * 1e3), 0, 200, 0, 0, 0
                )
            )
        self.core.receive_link(
            b"".join(self.link.encode(m) for m in msgs), t if now is None else now
        )
        self.collect()

    def frame(
        self, t: float, latency: float = 0.004, detected: int = 1, now: float | None = None
    ) -> bool:
        """A camera frame of the reference 3 m ahead and 1 m to the right."""
        image = max(0.0, t - latency)  # as the plant: the world was still before t = 0
        rel = (3.0, 1.0, 0.0)
        r = math.sqrt(sum(c * c for c in rel))
        msg = mavlink.MAVLink_camera_relative_bearing_message(
            round(image * 1e6),
            0,
            self.core.sysid,
            detected,
            r,
            math.atan2(1, 3),
            0.0,
            0.05,
            0.005,
            1,
        )
        used = self.core.receive_camera(self.camera.encode(msg), t if now is None else now)
        self.collect()
        return used

    def collect(self) -> list[Any]:
        out = []
        for data in self.core.take_outgoing():
            out += MavCodec(250, 1).decode(data).messages
        self.sent += out
        return out

    def of_type(self, msg_type: str) -> list[Any]:
        return [m for m in self.sent if m.get_type() == msg_type]


def test_lockstep_answers_each_step_with_one_setpoint_stamped_with_its_time() -> None:
    ap = Autopilot(CompanionCore(follower()))
    for k in range(20):
        ap.frame(k * DT)
        ap.telemetry(k * DT, heartbeat=k == 0)
    setpoints = ap.of_type("SET_POSITION_TARGET_LOCAL_NED")
    assert [m.time_boot_ms for m in setpoints] == [k * 10 for k in range(20)]
    assert all(m.type_mask == TYPE_MASK_ACCEL_ONLY and m.coordinate_frame == 1 for m in setpoints)
    assert all((m.target_system, m.target_component) == (2, 1) for m in setpoints)
    statuses = ap.of_type("FORMATION_STATUS")
    assert [m.time_usec for m in statuses] == [k * 10_000 for k in range(20)]
    # the track starts from detections spanning 0.05 s (estimator.start_detections,
    # start_span_s: images at 0, 6, 16, ..., 56 ms: the seventh), then tracks
    assert [m.state for m in statuses[:6]] == [mavlink.FORMATION_STATE_NO_REFERENCE] * 6
    assert {m.state for m in statuses[6:]} == {mavlink.FORMATION_STATE_TRACKING}
    assert all(m.get_srcComponent() == 191 for m in ap.sent)


def test_a_repeated_telemetry_step_is_not_answered_twice() -> None:
    ap = Autopilot(CompanionCore(follower()))
    ap.telemetry(0.0)
    ap.telemetry(0.0)
    assert len(ap.of_type("SET_POSITION_TARGET_LOCAL_NED")) == 1


@pytest.mark.parametrize("latency_s", [0.004, 0.05])
def test_the_estimate_is_the_reference_seen_from_the_pose_at_the_image_time(
    latency_s: float,
) -> None:
    ap = Autopilot(CompanionCore(follower()))
    for k in range(50):
        ap.frame(k * DT, latency=latency_s)
        ap.telemetry(k * DT)
    status = ap.of_type("FORMATION_STATUS")[-1]
    # The camera always reports (3, 1, 0) from where the UAV was at the image time, so
    # the reference flies with the UAV, 3 m ahead of it: at the control time t it is
    # at 2 t + 3. Seen from the pose at the control time instead, the estimate would be
    # 2 m/s * latency further ahead (8 mm, 100 mm); noiseless, the filter is within 0.1 mm.
    t = 49 * DT
    assert status.ref_pos_ned_m == pytest.approx((2.0 * t + 3.0, 1.0, -10.0), abs=0.002)
    assert status.ref_vel_ned_m_s == pytest.approx((2.0, 0.0, 0.0), abs=0.01)


def test_without_a_reference_it_flies_level_at_cruise_speed() -> None:
    ap = Autopilot(CompanionCore(follower()))
    ap.chi_rad, ap.gamma_rad = math.radians(60.0), math.radians(30.0)  # climbing north-east
    ap.telemetry(0.0)
    (status,) = ap.of_type("FORMATION_STATUS")
    assert status.state == mavlink.FORMATION_STATE_NO_REFERENCE
    # Towards the cruise speed, a_x = 1.5 - 2 = -0.5; levelling, a_y = V gamma = pi/3; a_z = 0.
    assert status.accel_cmd_m_s2 == pytest.approx((-0.5, math.pi / 3, 0.0), abs=1e-6)
    # The setpoint is a_x x_v + a_y z_v in NED, with (cos, sin) of chi = (1/2, sqrt3/2) and
    # of gamma = (sqrt3/2, 1/2): x_v = (sqrt3/4, 3/4, -1/2), z_v = (1/4, sqrt3/4, sqrt3/2).
    (setpoint,) = ap.of_type("SET_POSITION_TARGET_LOCAL_NED")
    r3 = math.sqrt(3.0)
    expected = (-r3 / 8 + math.pi / 12, -3 / 8 + math.pi * r3 / 12, 1 / 4 + math.pi * r3 / 6)
    assert (setpoint.afx, setpoint.afy, setpoint.afz) == pytest.approx(expected, abs=1e-5)
    assert all(math.isnan(v) for v in status.ref_pos_ned_m)


def test_when_the_reference_disappears_it_coasts_then_flies_level() -> None:
    ap = Autopilot(CompanionCore(follower(estimator={"coast_time_s": 0.5})))
    for k in range(30):
        ap.frame(k * DT)
        ap.telemetry(k * DT)
    states = []
    for k in range(30, 130):
        ap.telemetry(k * DT)
        states.append(ap.of_type("FORMATION_STATUS")[-1].state)
    last_seen = 29 * DT - 0.004
    coasting_from = next(i for i, s in enumerate(states) if s == mavlink.FORMATION_STATE_COASTING)
    lost_from = next(i for i, s in enumerate(states) if s == mavlink.FORMATION_STATE_LOST)
    assert (30 + coasting_from) * DT - last_seen == pytest.approx(0.1, abs=DT + 1e-9)
    assert (30 + lost_from) * DT - last_seen == pytest.approx(0.6, abs=DT + 1e-9)
    assert set(states[lost_from:]) == {mavlink.FORMATION_STATE_LOST}
    # a new track starts from detections again (spanning 0.05 s: the sixth)
    for k in range(130, 136):
        ap.frame(k * DT)
        ap.telemetry(k * DT)
        tracking = ap.of_type("FORMATION_STATUS")[-1].state == mavlink.FORMATION_STATE_TRACKING
        assert tracking == (k == 135)


def test_other_neighbours_foreign_packets_and_garbage_are_counted_and_dropped() -> None:
    core = CompanionCore(follower())
    ap = Autopilot(core)
    ap.telemetry(0.0)
    assert not ap.frame(0.01, detected=3)
    other_observer = MavCodec(5, 100).encode(
        mavlink.MAVLink_camera_relative_bearing_message(0, 0, 5, 1, 3.0, 0.0, 0.0, 0.05, 0.005, 1)
    )
    assert not core.receive_camera(other_observer, 0.01)
    core.receive_camera(b"\xfd\x05garbage", 0.01)
    core.receive_link(b"\x00" * 40, 0.01)
    counters = core.counters_dict()
    assert counters["camera_other_neighbours"] == 1
    assert counters["camera_foreign"] == 1
    assert counters["camera_datagrams_with_errors"] == 1
    assert counters["link_datagrams_with_errors"] == 1


def test_it_asks_for_offboard_then_arming_until_acknowledged() -> None:
    ap = Autopilot(CompanionCore(follower()))
    ap.mode, ap.armed = MainMode.POSCTL, False
    for k in range(250):
        ap.telemetry(k * DT, heartbeat=k % 100 == 0)
    commands = ap.of_type("COMMAND_LONG")
    assert [c.command for c in commands] == [mavlink.MAV_CMD_DO_SET_MODE] * 3  # at 0, 1, 2 s
    assert [c.confirmation for c in commands] == [0, 1, 2]
    assert (commands[0].param1, commands[0].param2) == (1, MainMode.OFFBOARD)
    setpoint_first = ap.sent.index(ap.of_type("SET_POSITION_TARGET_LOCAL_NED")[0])
    assert setpoint_first < ap.sent.index(commands[0])  # the stream exists before the request
    ack = mavlink.MAVLink_command_ack_message(mavlink.MAV_CMD_DO_SET_MODE, 0, 0, 0, 2, 191)
    ap.core.receive_link(ap.link.encode(ack), 2.5)
    ap.telemetry(2.5)
    assert ap.of_type("COMMAND_LONG")[-1].command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM


def test_a_vehicle_already_engaged_gets_no_commands() -> None:
    ap = Autopilot(CompanionCore(follower()))
    for k in range(200):
        ap.telemetry(k * DT, heartbeat=k == 0)
    assert ap.of_type("COMMAND_LONG") == []


def test_leader_mode_tracks_the_path() -> None:
    ap = Autopilot(CompanionCore(follower(role="leader", reference_sysid=None, path=LEADER_PATH)))
    ap.telemetry(0.5)
    (status,) = ap.of_type("FORMATION_STATUS")
    assert status.state == mavlink.FORMATION_STATE_LEADER
    assert status.reference_sysid == 0
    assert status.ref_pos_ned_m == pytest.approx((0.5, 0.0, -10.0))
    assert status.ref_vel_ned_m_s == pytest.approx((1.0, 0.0, 0.0))


def test_a_leader_engaged_late_starts_its_path_then_with_path_time_origin_engaged() -> None:
    """A real SITL instance boots and loiters long before the formation: with
    ``path_time_origin: engaged`` the path's t = 0 is the first step armed in the mode."""
    config = follower(
        role="leader", reference_sysid=None, path=LEADER_PATH, path_time_origin="engaged"
    )
    ap = Autopilot(CompanionCore(config))
    ap.mode, ap.armed = MainMode.POSCTL, False
    ap.telemetry(100.0, heartbeat=True)
    ap.telemetry(100.01)
    held = ap.of_type("FORMATION_STATUS")
    assert [s.ref_pos_ned_m for s in held] == [pytest.approx((0.0, 0.0, -10.0))] * 2
    ap.mode, ap.armed = MainMode.OFFBOARD, True
    ap.telemetry(120.0, heartbeat=True)  # engaged from here
    ap.telemetry(120.5)
    started, later = ap.of_type("FORMATION_STATUS")[2:]
    assert started.ref_pos_ned_m == pytest.approx((0.0, 0.0, -10.0))
    assert later.ref_pos_ned_m == pytest.approx((0.5, 0.0, -10.0))
    assert ap.core.counters["path_started_at_ms"] == 120_000
    boot = Autopilot(CompanionCore(follower(role="leader", reference_sysid=None, path=LEADER_PATH)))
    boot.telemetry(120.5)
    assert boot.of_type("FORMATION_STATUS")[0].ref_pos_ned_m == pytest.approx((120.5, 0.0, -10.0))


def test_real_time_sends_at_once_on_a_camera_frame_and_streams_at_the_control_rate() -> None:
    core = CompanionCore(follower(lockstep=False, estimator={"start_detections": 1}))
    ap = Autopilot(core)
    ap.telemetry(0.0, now=100.0)
    assert len(ap.of_type("SET_POSITION_TARGET_LOCAL_NED")) == 1  # first telemetry
    ap.telemetry(0.01, now=100.0055)  # covers the next frames' image times
    assert len(ap.of_type("SET_POSITION_TARGET_LOCAL_NED")) == 1
    assert ap.frame(0.01, now=100.006)  # half a period after: a setpoint at once
    assert len(ap.of_type("SET_POSITION_TARGET_LOCAL_NED")) == 2
    assert ap.frame(0.012, now=100.008)  # too soon after the last one: estimator only
    assert len(ap.of_type("SET_POSITION_TARGET_LOCAL_NED")) == 2
    now = 100.008
    while now < 100.1:  # no more frames: the timer keeps the stream at the control rate
        due = core.next_timer_s()
        assert due is not None
        now = due
        core.handle_timer(now)
        ap.collect()
    count = len(ap.of_type("SET_POSITION_TARGET_LOCAL_NED"))
    assert count == pytest.approx(2 + (100.1 - 100.006) / DT, abs=1.5)
    stamps = [m.time_boot_ms for m in ap.of_type("SET_POSITION_TARGET_LOCAL_NED")]
    assert stamps == sorted(stamps)  # vehicle time advances with the runner's clock


def test_real_time_frames_drive_the_steps_even_when_they_come_just_after_the_timer() -> None:
    core = CompanionCore(follower(lockstep=False, estimator={"start_detections": 1}))
    ap = Autopilot(core)
    ap.telemetry(0.0, now=100.0)  # a first step at 100.000
    frames = [100.0 + 0.0102 * (k + 1) for k in range(50)]  # each a little late for the timer
    triggered = 0
    for k, arrival in enumerate(frames):
        while (due := core.next_timer_s()) is not None and due < arrival:
            core.handle_timer(due)
            ap.collect()
        before = len(ap.of_type("SET_POSITION_TARGET_LOCAL_NED"))
        ap.telemetry(0.0102 * (k + 1), now=arrival - 0.0001)
        ap.frame(0.0102 * (k + 1), now=arrival)
        triggered += len(ap.of_type("SET_POSITION_TARGET_LOCAL_NED")) > before
    # The first frame comes just after a timer step; from the second on, frames drive.
    assert triggered >= len(frames) - 1


def test_a_frame_from_the_future_is_refused_and_tracking_goes_on() -> None:
    ap = Autopilot(CompanionCore(follower()))
    for k in range(10):
        ap.frame(k * DT)
        ap.telemetry(k * DT)
    future = mavlink.MAVLink_camera_relative_bearing_message(
        10**9, 0, 2, 1, 3.0, 0.3, 0.0, 0.05, 0.005, 1
    )
    ap.core.receive_camera(ap.camera.encode(future), 0.1)
    for k in range(10, 200):
        ap.frame(k * DT)
        ap.telemetry(k * DT)
    assert ap.core.counters["camera_from_the_future"] == 1
    assert ap.core.estimator.counters.out_of_sequence == 0
    assert ap.of_type("FORMATION_STATUS")[-1].state == mavlink.FORMATION_STATE_TRACKING


def test_a_restarted_autopilot_starts_a_new_flight() -> None:
    ap = Autopilot(CompanionCore(follower()))
    for k in range(300):
        ap.frame(k * DT)
        ap.telemetry(k * DT)
    for k in range(5):  # time since boot begins again: known from the third position on
        ap.frame(k * DT)
        ap.telemetry(k * DT)
    assert ap.core.counters["autopilot_restarts"] == 1
    stamps = [m.time_boot_ms for m in ap.of_type("SET_POSITION_TARGET_LOCAL_NED")][-4:]
    assert stamps == [2990, 20, 30, 40]
    assert ap.core.estimator.counters.out_of_sequence == 0


def test_in_lockstep_it_announces_itself_again_when_telemetry_stops() -> None:
    core = CompanionCore(follower())
    ap = Autopilot(core)
    ap.telemetry(0.0, now=50.0)
    ap.sent.clear()
    now = 50.0
    while now < 55.0:
        due = core.next_timer_s()
        assert due is not None and due > now
        now = due
        core.handle_timer(now)
        ap.collect()
    assert 3 <= len(ap.of_type("HEARTBEAT")) <= 5  # ~1 Hz after a second of silence


def test_lockstep_frames_without_telemetry_do_not_pile_up() -> None:
    ap = Autopilot(CompanionCore(follower()))
    ap.telemetry(0.0)
    for k in range(1, 200):
        ap.frame(k * DT)
    assert ap.core.counters["camera_pending_dropped"] == 199 - 64


ANSWERS = {
    "generic": "SET_POSITION_TARGET_LOCAL_NED",
    "px4": "SET_POSITION_TARGET_LOCAL_NED",
    "ardupilot": "SET_ATTITUDE_TARGET",
}


@pytest.mark.parametrize("autopilot", sorted(ANSWERS))
def test_each_profile_answers_each_lockstep_step_once_stamped_with_its_time(
    autopilot: str,
) -> None:
    ap = Autopilot(CompanionCore(follower(autopilot=autopilot)))
    ap.plane_mode = PlaneMode.GUIDED if autopilot == "ardupilot" else None
    for k in range(30):
        ap.frame(k * DT)
        ap.telemetry(k * DT, heartbeat=k == 0)
        ap.telemetry(k * DT)  # a repeated step is not answered again
    answers = ap.of_type(ANSWERS[autopilot])
    assert [m.time_boot_ms for m in answers] == [k * 10 for k in range(30)]
    others = {"SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED"} - {ANSWERS[autopilot]}
    assert not [m for m in ap.sent if m.get_type() in others]
    assert len(ap.of_type("FORMATION_STATUS")) == 30
    if autopilot == "px4":
        assert {m.type_mask for m in answers} == {3072}
    commands = [m.command for m in ap.of_type("COMMAND_INT")]
    if autopilot == "ardupilot":  # speed and altitude, each at most every 0.1 s
        assert 2 <= commands.count(43000) <= 3 and 1 <= commands.count(43001) <= 3
    else:
        assert commands == []


def test_ardupilot_engages_guided_until_acknowledged_or_shown_then_arms() -> None:
    ap = Autopilot(CompanionCore(follower(autopilot="ardupilot")))
    ap.plane_mode, ap.mode, ap.armed = PlaneMode.FBWA, MainMode.POSCTL, False
    for k in range(250):
        ap.telemetry(k * DT, heartbeat=k % 100 == 0)
    commands = ap.of_type("COMMAND_LONG")
    assert [c.command for c in commands] == [mavlink.MAV_CMD_DO_SET_MODE] * 3  # at 0, 1, 2 s
    assert {(c.param1, c.param2, c.param3) for c in commands} == {(1.0, 15.0, 0.0)}
    assert ap.of_type("COMMAND_INT") == []  # no GUIDED_CHANGE_* outside GUIDED
    ap.plane_mode = PlaneMode.GUIDED  # the HEARTBEAT shows it done, without an ACK
    for k in range(250, 260):
        ap.telemetry(k * DT, heartbeat=k == 250)
    assert ap.of_type("COMMAND_LONG")[-1].command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    assert {m.command for m in ap.of_type("COMMAND_INT")} == {43000, 43001}
    ack = mavlink.MAVLink_command_ack_message(43000, mavlink.MAV_RESULT_ACCEPTED, 0, 0, 2, 191)
    ap.core.receive_link(ap.link.encode(ack), 2.6)
    ack = mavlink.MAVLink_command_ack_message(43001, mavlink.MAV_RESULT_FAILED, 0, 0, 2, 191)
    ap.core.receive_link(ap.link.encode(ack), 2.6)
    counters = ap.core.counters_dict()
    assert counters["guided_change_speed"] == {"accepted": 1, "sent": 1}
    assert counters["guided_change_altitude"] == {"failed": 1, "sent": 1}


def test_a_px4_heartbeat_does_not_show_guided_nor_get_arduplanes_mode_numbers() -> None:
    ap = Autopilot(CompanionCore(follower(autopilot="ardupilot")))
    ap.mode, ap.armed = MainMode.POSCTL, False  # a generic/PX4 autopilot, not engaged
    for k in range(120):
        ap.telemetry(k * DT, heartbeat=k % 100 == 0)
    assert not ap.core.engagement.in_mode
    # Mode 15 means nothing to PX4, and arming without the mode is not engaging.
    assert ap.of_type("COMMAND_LONG") == []
    assert ap.core.counters_dict()["autopilot_mismatched_heartbeats"] == 2


def test_a_generic_companion_never_sends_px4s_offboard_number_to_an_arduplane() -> None:
    """PX4's OFFBOARD is main mode 6: on ArduPlane, DO_SET_MODE 6 is FBWB."""
    ap = Autopilot(CompanionCore(follower()))
    ap.plane_mode, ap.mode, ap.armed = PlaneMode.FBWA, MainMode.POSCTL, False
    for k in range(250):
        ap.telemetry(k * DT, heartbeat=k % 100 == 0)
    assert ap.of_type("COMMAND_LONG") == []
    assert ap.core.counters_dict()["autopilot_mismatched_heartbeats"] == 3
    ap.plane_mode = None  # now a generic autopilot: the offboard request goes out
    ap.telemetry(2.5, heartbeat=True)
    ap.telemetry(2.51)
    assert [c.param2 for c in ap.of_type("COMMAND_LONG")] == [6.0]


def test_global_own_state_asks_for_its_stream_and_steps_on_global_position_int() -> None:
    core = CompanionCore(
        follower(
            own_state_source="global",
            home=dict(zip(("lat_deg", "lon_deg", "alt_m"), HOME, strict=True)),
        )
    )
    ap = Autopilot(core)
    core.handle_timer(0.0)  # its first HEARTBEAT carries the request
    assert [m.get_type() for m in ap.collect()] == ["HEARTBEAT", "COMMAND_LONG"]
    ap.sent.clear()
    hello = ap.link.encode(ap.heartbeat())
    for now in (0.0, 1.0):  # before telemetry: each heartbeat carries the request
        core.receive_link(hello, now)
    requests = ap.collect()
    assert [(m.command, m.param1, m.param2) for m in requests] == [
        (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 33.0, 10_000.0)
    ] * 2
    ap.telemetry(0.0)  # LOCAL_POSITION_NED and ATTITUDE only: no step
    assert ap.of_type("SET_POSITION_TARGET_LOCAL_NED") == []
    ap.global_position = True
    for k in range(1, 4):
        ap.frame(k * DT)
        ap.telemetry(k * DT)
    assert [m.time_boot_ms for m in ap.of_type("SET_POSITION_TARGET_LOCAL_NED")] == [10, 20, 30]
    assert core.counters["ignored_local_position_ned"] == 4
    assert core.counters_dict()["global_position_stream_granted"] is False
    assert core.own.latest is not None
    assert core.own.latest.pos_ned_m == pytest.approx((0.06, 0.0, -10.0), abs=0.01)
    # retried on the vehicle's time until acknowledged
    for k in range(4, 250):
        ap.telemetry(k * DT)
    intervals = [
        m for m in ap.of_type("COMMAND_LONG") if m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
    ]
    assert len(intervals) == 2 + 3  # at 0.01, 1.01, 2.01 s
    ack = mavlink.MAVLink_command_ack_message(
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_ACCEPTED, 0, 0, 2, 191
    )
    core.receive_link(ap.link.encode(ack), 2.5)
    for k in range(250, 400):
        ap.telemetry(k * DT)
    assert len([m for m in ap.of_type("COMMAND_LONG") if m.param1 == 33.0]) == 5
    assert core.counters_dict()["global_position_stream_granted"] is True


def test_ardupilot_reengages_guided_after_a_failsafe_when_asked_to() -> None:
    config = follower(autopilot="ardupilot", engagement={"reengage_after_failsafe": True})
    ap = Autopilot(CompanionCore(config))
    ap.plane_mode = PlaneMode.GUIDED
    for k in range(10):
        ap.telemetry(k * DT, heartbeat=k == 0)
    assert ap.of_type("COMMAND_LONG") == []
    ap.plane_mode = PlaneMode.RTL
    failsafe = ap.heartbeat()
    failsafe.system_status = mavlink.MAV_STATE_CRITICAL
    ap.core.receive_link(ap.link.encode(failsafe), 0.1)
    ap.telemetry(0.11)
    (request,) = ap.of_type("COMMAND_LONG")
    assert (request.command, request.param2) == (mavlink.MAV_CMD_DO_SET_MODE, 15.0)
    assert ap.core.counters_dict()["reengagements"] == 1
