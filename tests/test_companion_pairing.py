"""Camera and telemetry merged by time in the companion core: a packet is paired with the
pose at its image time whatever order the sockets deliver them in."""

from __future__ import annotations

import math
from typing import Any

import pytest

from companion.config import CompanionConfig
from companion.core import CompanionCore
from companion.own_state import CommandHistory, extrapolated_pose
from mavlink_dialect.codec import MavCodec
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.telemetry import OwnState, attitude_message, local_position_ned_message

DT = 0.01
SPEED = 2.0
REL_BODY = (3.0, 1.0, 0.0)
"""Where the camera sees the reference, in the body frame of the true pose."""
MISLEADING_YAW_RATE = 3.0
"""What every ATTITUDE reports as yaw rate while the heading stays 0 (a bang-bang input
just reversed): extrapolating with it turns the pose 0.03 rad in one step."""


def follower(lockstep: bool) -> CompanionCore:
    config = CompanionConfig.model_validate(
        {
            "sysid": 2,
            "role": "follower",
            "reference_sysid": 1,
            "offset_ned_m": (-2.0, 2.0, 0.0),
            "lockstep": lockstep,
            "estimator": {"pairing_wait_s": 0.05},
        }
    )
    return CompanionCore(config)


class Vehicle:
    """North at 2 m/s, level, heading 0; its ATTITUDE claims a yaw rate it does not fly."""

    def __init__(self, core: CompanionCore) -> None:
        self.core = core
        self.link = MavCodec(2, 1)
        self.camera = MavCodec(2, 100)
        self.statuses: list[Any] = []

    def telemetry(self, t: float, now: float) -> None:
        ms = round(t * 1000)
        msgs = [
            local_position_ned_message(ms, (SPEED * t, 0.0, -10.0), SPEED, 0.0, 0.0),
            attitude_message(ms, 0.0, 0.0, MISLEADING_YAW_RATE, 0.0),
        ]
        self.core.receive_link(b"".join(self.link.encode(m) for m in msgs), now)
        self._collect()

    def frame(self, image_t: float, now: float) -> None:
        r = math.sqrt(sum(c * c for c in REL_BODY))
        az = math.atan2(REL_BODY[1], REL_BODY[0])
        msg = mavlink.MAVLink_camera_relative_bearing_message(
            round(image_t * 1e6), 0, 2, 1, r, az, 0.0, 0.05, 0.005, 1
        )
        self.core.receive_camera(self.camera.encode(msg), now)
        self._collect()

    def timer(self, now: float) -> None:
        self.core.handle_timer(now)
        self._collect()

    def _collect(self) -> None:
        for data in self.core.take_outgoing():
            self.statuses += [
                m
                for m in MavCodec(0, 0).decode(data).messages
                if m.get_type() == "FORMATION_STATUS"
            ]


def reference_y_error(core: CompanionCore) -> float:
    estimate = core.estimator.estimate()
    assert estimate is not None
    return abs(estimate.pos_ned_m[1] - REL_BODY[1])


def test_a_camera_packet_before_its_telemetry_is_paired_with_the_interpolated_pose() -> None:
    """Real time, the plant's order: step k's camera frame arrives before step k's
    telemetry. The packet waits for it and is paired with the pose at its image time."""
    core = follower(lockstep=False)
    vehicle = Vehicle(core)
    vehicle.telemetry(0.0, now=100.0)
    for k in range(1, 60):
        t = k * DT
        now = 100.0 + t
        vehicle.frame(t, now=now)  # image time t: newer than the newest telemetry (t - DT)
        vehicle.telemetry(t, now=now + 0.002)
    assert core.counters["camera_pose_extrapolated"] == 0
    # every packet used: those that started the track, and then each one accepted
    started = core.counters["measurements_starting"] + core.counters["measurements_initialised"]
    assert core.estimator.counters.accepted + started == 59
    assert core.estimator.counters.rejected == 0
    # Extrapolated with the reported yaw rate the pose would be 0.03 rad off: the
    # reference 0.1 m to the side, and every packet rejected at the gate.
    assert reference_y_error(core) < 0.005


def test_the_wait_is_bounded_and_then_the_pose_is_extrapolated_and_counted() -> None:
    core = follower(lockstep=False)
    vehicle = Vehicle(core)
    for k in range(30):
        vehicle.frame(k * DT, now=100.0 + k * DT)
        vehicle.telemetry(k * DT, now=100.0 + k * DT + 0.001)
    before = core.estimator.counters.accepted
    # Telemetry stops; a frame newer than it waits 0.05 s (pairing_wait_s), no longer.
    vehicle.frame(0.30, now=100.30)
    vehicle.timer(100.34)
    assert core.counters["camera_pose_extrapolated"] == 0
    assert core.next_timer_s() == pytest.approx(100.35)
    vehicle.timer(100.351)
    assert core.counters["camera_pose_extrapolated"] == 1
    # Inflated for the pose's uncertainty, the packet passes the gate
    assert core.estimator.counters.accepted == before + 1


def test_lockstep_pairs_late_telemetry_and_camera_by_stamp() -> None:
    """Lockstep with a downlink that reorders: step 2's telemetry arrives after step 3's.
    Late, it still goes into the history by its stamp, and the packet of image time 0.02
    is paired with it -- not with a pose interpolated across the gap."""
    core = follower(lockstep=True)
    vehicle = Vehicle(core)
    for k in range(2):
        vehicle.frame(k * DT, now=0.0)
        vehicle.telemetry(k * DT, now=0.0)
    vehicle.frame(0.02, now=0.0)
    vehicle.frame(0.03, now=0.0)
    vehicle.telemetry(0.03, now=0.0)
    vehicle.telemetry(0.02, now=0.0)
    assert core.own.late_used == 1
    assert core.counters["camera_pose_extrapolated"] == 0
    # one answer per new stamp: the late step is not answered
    assert [round(s.time_usec / 1000) for s in vehicle.statuses] == [0, 10, 30]


def test_the_extrapolated_pose_flies_the_commands_in_force() -> None:
    state = OwnState(1000, (0.0, 0.0, -10.0), (2.0, 0.0, 0.0), 2.0, 0.0, 0.0, 0.0, 0.0)
    commands = CommandHistory()
    commands.record(0.9, (0.0, 0.0, 0.0))
    commands.record(1.0, (0.0, 0.0, 4.0))  # turning right at 4 / 2 = 2 rad/s from t = 1
    commands.record(1.05, (0.0, 0.0, -4.0))
    guess = extrapolated_pose(state, 1.1, commands, 0.5, 2.5)
    # 0.05 s right then 0.05 s left: back to heading 0
    assert guess.pose.chi_rad == pytest.approx(0.0, abs=1e-9)
    turned = extrapolated_pose(state, 1.05, commands, 0.5, 2.5)
    assert turned.pose.chi_rad == pytest.approx(0.1, abs=1e-9)
    # the uncertainty grows with the time extrapolated: (a dt^2 / 2)^2 and (a dt / v)^2
    assert guess.position_var_m2 == pytest.approx((0.5 * 2.5 * 0.1**2) ** 2)
    assert guess.angle_var_rad2 == pytest.approx((2.5 * 0.1 / 2.0) ** 2)
