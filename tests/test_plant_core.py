"""The plant core in memory: setpoints, targets, failsafe, commands, lockstep, routing."""

from __future__ import annotations

import math
from typing import Any

import pytest

from mavlink_dialect.codec import MavCodec
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.modes import MainMode, main_mode_of
from mavlink_dialect.setpoint import accel_setpoint_message
from sitl_plant.config import PlantConfig
from sitl_plant.core import Channel, PlantCore

DT = 0.01


def plant_config(
    n: int = 1,
    armed: bool = True,
    mode: str = "offboard",
    gcs: bool = False,
    chi_deg: float = 0.0,
    gamma_deg: float = 0.0,
) -> PlantConfig:
    vehicles = [
        {
            "sysid": i + 1,
            "initial": {
                "pos_ned_m": (3.0 * i, 0.0, -10.0),
                "v_m_s": 2.0,
                "chi_deg": chi_deg,
                "gamma_deg": gamma_deg,
            },
            "link": {"port": 30000 + i},
            "camera_to": {"port": 31000 + i},
        }
        for i in range(n)
    ]
    data: dict[str, Any] = {
        "name": "test",
        "dt_s": DT,
        "duration_s": 10.0,
        "seed": 0,
        "vehicles": tuple(vehicles),
        "start": {"armed": armed, "mode": mode},
    }
    if gcs:
        data["gcs"] = {"port": 32000}
    return PlantConfig.model_validate(data)


class Harness:
    """A plant core with one scripted companion per vehicle and a scripted ground station."""

    def __init__(self, config: PlantConfig) -> None:
        self.core = PlantCore(config)
        n = len(config.vehicles)
        self.companions = [MavCodec(i + 1, 191) for i in range(n)]
        self.gcs = MavCodec(255, 190)
        self.received: list[tuple[Channel, int, Any]] = []
        for i in range(n):
            self.link(i, heartbeat())
        self.core.start()
        self.collect()

    def link(self, index: int, *msgs: Any) -> None:
        self.core.receive_link(index, b"".join(self.companions[index].encode(m) for m in msgs))
        self.collect()

    def from_gcs(self, *msgs: Any) -> None:
        self.core.receive_gcs(b"".join(self.gcs.encode(m) for m in msgs))
        self.collect()

    def collect(self) -> list[tuple[Channel, int, Any]]:
        """Messages the plant sent since the last call, decoded by an independent codec."""
        out = []
        for d in self.core.take_outgoing():
            for msg in MavCodec(254, 1).decode(d.data).messages:
                out.append((d.channel, d.index, msg))
        self.received.extend(out)
        return out

    def setpoint(self, index: int, accel: tuple[float, float, float], **fields: Any) -> Any:
        msg = accel_setpoint_message(self.core.time_boot_ms, index + 1, 1, accel)
        for key, value in fields.items():
            setattr(msg, key, value)
        self.link(index, msg)
        return msg

    def step(self, count: int = 1) -> None:
        for _ in range(count):
            self.core.step()
            self.collect()

    def of_type(self, msg_type: str, channel: Channel | None = None) -> list[tuple[int, Any]]:
        return [
            (i, m)
            for c, i, m in self.received
            if m.get_type() == msg_type and (channel is None or c is channel)
        ]


def heartbeat() -> Any:
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
    )


def command(cmd: int, *params: float, target: int = 1, component: int = 1) -> Any:
    p = (*params, 0, 0, 0, 0, 0, 0, 0)[:7]
    return mavlink.MAVLink_command_long_message(target, component, cmd, 0, *p)


def last_row(h: Harness, sysid: int = 1) -> tuple[Any, ...]:
    return [r for r in h.core.truth_rows if r[1] == sysid][-1]


R3 = math.sqrt(3.0)
# At chi = 60 deg, gamma = 30 deg -- (cos, sin) of chi (1/2, sqrt3/2), of gamma (sqrt3/2, 1/2)
# -- the velocity frame's axes in NED are, by hand, x_v = (cg cc, cg sc, -sg) =
# (sqrt3/4, 3/4, -1/2), y_v = (-sc, cc, 0) = (-sqrt3/2, 1/2, 0) and z_v = (sg cc, sg sc, cg)
# = (1/4, sqrt3/4, sqrt3/2). With Eq. (1) the vehicle's NED acceleration is
# a_x x_v + a_z cos(gamma) y_v + a_y z_v, so the inputs (1, 2, 3) are, in NED:
NED_OF_1_2_3 = ((R3 - 7) / 4, (3 + 5 * R3) / 4, R3 - 1 / 2)  # (-1.31699, 2.91506, 1.23205)
# and in body FRD axes (the velocity frame): forward a_x, right a_z cos(gamma), down a_y.
BODY_OF_1_2_3 = (1.0, 3 * R3 / 2, 2.0)


@pytest.mark.parametrize(
    ("frame", "accel"),
    [(mavlink.MAV_FRAME_LOCAL_NED, NED_OF_1_2_3), (mavlink.MAV_FRAME_BODY_NED, BODY_OF_1_2_3)],
)
def test_an_accepted_setpoint_is_applied_in_the_velocity_frame(
    frame: int, accel: tuple[float, float, float]
) -> None:
    h = Harness(plant_config(chi_deg=60.0, gamma_deg=30.0))
    h.setpoint(0, accel, coordinate_frame=frame)
    h.step()
    row = last_row(h)
    assert row[6:8] == pytest.approx((math.pi / 3, math.pi / 6))  # the attitude of the step
    assert row[8:11] == pytest.approx((1.0, 2.0, 3.0), abs=1e-6)  # float32 on the wire
    assert h.core.vehicles[0].counters.setpoints_accepted == 1


@pytest.mark.parametrize(
    ("fields", "reason"),
    [
        ({"type_mask": 0}, "unsupported_type_mask"),
        ({"coordinate_frame": mavlink.MAV_FRAME_GLOBAL}, "unsupported_frame"),
        ({"afx": math.inf}, "not_finite"),
        ({"target_system": 2}, "wrong_target"),
        ({"target_component": 191}, "wrong_target"),
    ],
)
def test_a_refused_setpoint_changes_nothing(fields: dict[str, Any], reason: str) -> None:
    h = Harness(plant_config(n=2))
    h.setpoint(0, (1.0, 0.0, 0.0))
    h.setpoint(1, (0.0, 0.0, 0.0))
    h.step()
    h.setpoint(0, (-3.0, -3.0, -3.0), **fields)
    h.setpoint(1, (0.0, 0.0, 0.0))
    h.step()
    assert last_row(h, 1)[8:11] == pytest.approx((1.0, 0.0, 0.0))
    assert last_row(h, 2)[8:11] == pytest.approx((0.0, 0.0, 0.0))
    assert h.core.vehicles[0].counters.setpoints_refused == {reason: 1}


def test_clipping_is_counted_and_bounded_by_eq2() -> None:
    h = Harness(plant_config())
    h.setpoint(0, (9.0, 0.0, -7.0))
    h.step()
    assert last_row(h)[8:11] == pytest.approx((5.0, -5.0, 0.0))
    assert h.core.vehicles[0].counters.setpoints_clipped == 1


def test_ground_station_commands_reach_only_their_target() -> None:
    h = Harness(plant_config(n=2, armed=False, mode="posctl", gcs=True))
    h.from_gcs(command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=2))
    h.step()
    assert [v.flight.armed for v in h.core.vehicles] == [False, True]
    acks = h.of_type("COMMAND_ACK", Channel.GCS)
    assert [m.get_srcSystem() for _, m in acks] == [2]
    h.from_gcs(command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=0))
    h.step()
    assert [v.flight.armed for v in h.core.vehicles] == [True, True]


def test_ground_station_setpoints_reach_only_their_target() -> None:
    h = Harness(plant_config(n=2, gcs=True))
    h.from_gcs(accel_setpoint_message(0, 2, 1, (1.0, 0.0, 0.0)))
    h.step()
    assert h.core.vehicles[0].setpoint is None
    assert h.core.vehicles[1].setpoint is not None


def test_failsafe_fires_at_the_timeout_in_simulation_time() -> None:
    h = Harness(plant_config())
    for _ in range(50):  # setpoints until t = 0.49 s
        h.setpoint(0, (0.0, 0.0, 0.0))
        h.step()
    last_setpoint_s = 0.49
    while h.core.vehicles[0].flight.mode == MainMode.OFFBOARD:
        h.step()
    fired_at = h.core.truth_rows[-1][0]
    assert fired_at == pytest.approx(last_setpoint_s + 1.0 + DT, abs=1e-9)
    texts = [m.text for _, m in h.of_type("STATUSTEXT")]
    assert any(t.startswith("Failsafe") for t in texts)
    h.step(100)  # the next heartbeat shows it
    beat = h.of_type("HEARTBEAT", Channel.LINK)[-1][1]
    assert main_mode_of(beat.custom_mode) == MainMode.POSCTL
    assert beat.system_status == mavlink.MAV_STATE_CRITICAL


def test_after_a_failsafe_it_holds_course_level_at_cruise_until_commanded() -> None:
    h = Harness(plant_config())
    h.core.state[0, 5] = 0.3  # climbing
    h.step(150)  # no setpoints at all: failsafe after 1 s
    h.setpoint(0, (5.0, 5.0, 5.0))  # setpoints alone do not take control back
    h.step(1000)
    _t, _sysid, _x, _y, _z, v, chi, gamma, *_ = last_row(h)
    assert (v, gamma) == pytest.approx((1.5, 0.0), abs=1e-3)
    assert chi == pytest.approx(0.0, abs=1e-9)
    assert h.core.vehicles[0].flight.mode == MainMode.POSCTL
    h.setpoint(0, (0.0, 0.0, 0.0))
    h.link(0, command(mavlink.MAV_CMD_DO_SET_MODE, 1, MainMode.OFFBOARD))
    assert h.core.vehicles[0].flight.mode == MainMode.OFFBOARD
    (ack,) = [m for _, m in h.of_type("COMMAND_ACK")]
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED


def test_offboard_needs_a_setpoint_stream() -> None:
    h = Harness(plant_config(armed=False, mode="posctl"))
    h.link(0, command(mavlink.MAV_CMD_DO_SET_MODE, 1, MainMode.OFFBOARD))
    h.setpoint(0, (0.0, 0.0, 0.0))
    h.link(0, command(mavlink.MAV_CMD_DO_SET_MODE, 1, MainMode.OFFBOARD))
    results = [m.result for _, m in h.of_type("COMMAND_ACK")]
    assert results == [mavlink.MAV_RESULT_TEMPORARILY_REJECTED, mavlink.MAV_RESULT_ACCEPTED]


@pytest.mark.parametrize(
    ("msg", "result"),
    [
        (command(mavlink.MAV_CMD_NAV_TAKEOFF), mavlink.MAV_RESULT_UNSUPPORTED),
        (command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4), mavlink.MAV_RESULT_UNSUPPORTED),
        (command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0), mavlink.MAV_RESULT_DENIED),  # in air
        (command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196), mavlink.MAV_RESULT_ACCEPTED),
    ],
)
def test_every_command_is_acknowledged(msg: Any, result: int) -> None:
    h = Harness(plant_config())
    h.link(0, msg)
    (ack,) = [m for _, m in h.of_type("COMMAND_ACK")]
    assert (ack.command, ack.result) == (msg.command, result)
    assert (ack.target_system, ack.target_component) == (1, 191)


def test_set_message_interval_changes_a_stream() -> None:
    h = Harness(plant_config(gcs=True))
    h.from_gcs(
        command(
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 20_000
        )
    )
    h.step(100)
    assert len(h.of_type("GLOBAL_POSITION_INT", Channel.GCS)) == pytest.approx(50, abs=1)
    h.from_gcs(
        command(
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, -1
        )
    )
    before = len(h.of_type("GLOBAL_POSITION_INT"))
    h.step(100)
    assert len(h.of_type("GLOBAL_POSITION_INT")) == before


def test_get_message_interval_reports_each_links_rate() -> None:
    h = Harness(plant_config(gcs=True))
    position = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    h.from_gcs(command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, position))
    h.link(0, command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, position))
    h.from_gcs(command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ADSB_VEHICLE))
    replies = [(c, m.interval_us) for c, _, m in h.received if m.get_type() == "MESSAGE_INTERVAL"]
    assert replies == [(Channel.GCS, 200_000), (Channel.LINK, 10_000)]  # 5 Hz; every step
    results = [m.result for _, m in h.of_type("COMMAND_ACK")]
    assert results == [0, 0, mavlink.MAV_RESULT_UNSUPPORTED]


def test_lockstep_waits_for_answers_stamped_with_the_step() -> None:
    h = Harness(plant_config(n=2))
    assert h.core.lockstep_pending() == [0, 1]
    h.setpoint(0, (0.0, 0.0, 0.0))
    stale = accel_setpoint_message(h.core.time_boot_ms + 10, 2, 1, (0.0, 0.0, 0.0))
    h.link(1, stale)
    assert h.core.lockstep_pending() == [1]
    h.core.mark_missed([1])
    assert h.core.lockstep_pending() == []
    h.step()
    assert h.core.lockstep_pending() == [0]  # 1 stays out until it answers a step again
    h.setpoint(1, (0.0, 0.0, 0.0))
    h.setpoint(0, (0.0, 0.0, 0.0))
    h.step()
    assert h.core.lockstep_pending() == [0, 1]
    assert h.core.vehicles[1].counters.lockstep_misses == 1


def test_camera_frames_precede_telemetry_and_carry_the_image_time() -> None:
    h = Harness(plant_config(n=2))
    h.received.clear()
    h.setpoint(0, (0.0, 0.0, 0.0))
    h.setpoint(1, (0.0, 0.0, 0.0))
    h.step()
    channels = [c for c, _, _ in h.received]
    assert channels.index(Channel.CAMERA) < channels.index(Channel.LINK)
    frames = h.of_type("CAMERA_RELATIVE_BEARING")
    assert {(i, m.observer_sysid, m.detected_sysid) for i, m in frames} == {(0, 1, 2), (1, 2, 1)}
    assert all(
        m.get_srcComponent() == 100 and m.get_srcSystem() == m.observer_sysid for _, m in frames
    )
    assert {m.time_usec for _, m in frames} == {round((DT - 0.004) * 1e6)}


def test_routing_between_companions_and_the_ground_station() -> None:
    h = Harness(plant_config(n=2, gcs=True))
    status = mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_INFO, b"from companion 2")
    h.link(1, status)
    h.from_gcs(mavlink.MAVLink_param_request_list_message(1, 191))
    h.collect()
    forwarded = [m for c, _, m in h.received if c is Channel.GCS and m.get_type() == "STATUSTEXT"]
    assert [(m.get_srcSystem(), m.get_srcComponent()) for m in forwarded] == [(2, 191)]
    to_companion = [(i, m) for c, i, m in h.received if m.get_type() == "PARAM_REQUEST_LIST"]
    assert [i for i, _ in to_companion] == [0]


def test_garbage_is_counted_and_the_plant_keeps_stepping() -> None:
    h = Harness(plant_config(gcs=True))
    frame = bytearray(h.companions[0].encode(heartbeat()))
    frame[-1] ^= 0xFF
    h.core.receive_link(0, b"\x00garbage\xff" * 5)
    h.core.receive_link(0, bytes(frame))
    h.core.receive_gcs(b"\xfd\x09")
    counters = h.core.counters_dict()["plant"]
    assert counters["link_datagrams_with_errors"] == 2  # type: ignore[index]
    assert counters["link_error_bad_crc"] == 1  # type: ignore[index]
    assert counters["gcs_error_truncated"] == 1  # type: ignore[index]
    h.setpoint(0, (0.0, 0.0, 0.0))
    h.step(3)
    assert h.core.step_index == 3


def test_intervals_beyond_what_message_interval_can_say_are_refused() -> None:
    h = Harness(plant_config(gcs=True))
    gpi = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
    h.from_gcs(command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 3e9))
    h.from_gcs(mavlink.MAVLink_param_set_message(1, 1, b"SR_GPS_RAW", 0.0001, 9))
    h.from_gcs(command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_GPS_RAW_INT))
    results = [m.result for _, m in h.of_type("COMMAND_ACK")]
    assert results == [mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_ACCEPTED]
    (interval,) = [m.interval_us for _, m in h.of_type("MESSAGE_INTERVAL")]
    assert interval == 2**31 - 1  # saturated, as the field allows


def test_set_message_interval_shows_in_the_rate_parameter() -> None:
    h = Harness(plant_config(gcs=True))
    h.from_gcs(
        command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_VFR_HUD, 50_000)
    )
    h.from_gcs(mavlink.MAVLink_param_request_read_message(1, 1, b"SR_VFR_HUD", -1))
    (value,) = [m.param_value for _, m in h.of_type("PARAM_VALUE")]
    assert value == pytest.approx(20.0)


def test_telemetry_of_a_very_fast_vehicle_saturates_instead_of_failing() -> None:
    h = Harness(plant_config(gcs=True))
    h.core.state[0, 3] = 400.0  # m/s: beyond GLOBAL_POSITION_INT's int16 cm/s
    h.setpoint(0, (0.0, 0.0, 0.0))
    h.step(20)
    fast = [m for _, m in h.of_type("GLOBAL_POSITION_INT", Channel.GCS)][-1]
    assert fast.vx == 2**15 - 1
    assert not any(k.startswith("encode_errors") for k in h.core.counters)


def test_commanding_a_mode_ends_the_failsafe() -> None:
    h = Harness(plant_config())
    h.step(150)  # no setpoints: failsafe
    assert h.core.vehicles[0].failsafe
    h.link(0, command(mavlink.MAV_CMD_DO_SET_MODE, 1, MainMode.POSCTL))
    assert not h.core.vehicles[0].failsafe


def test_only_the_vehicles_own_system_counts_as_its_companion_being_heard() -> None:
    """A ground-station tool on a vehicle's link (e.g. its TCP endpoint) does not start the
    lockstep wait for a companion; a companion, which shares its vehicle's id, does."""
    core = PlantCore(plant_config(n=1))
    tool = MavCodec(255, 190)
    core.receive_link(0, tool.encode(heartbeat()))
    camera = MavCodec(1, 100)  # formation camera speaks as the vehicle's camera
    core.receive_link(0, camera.encode(heartbeat()))
    assert core.peer_heard == [False]
    assert core.link_open == [True]  # but the link streams to them
    core.start()
    assert core.lockstep_pending() == []
    core.receive_link(0, MavCodec(1, 191).encode(heartbeat()))
    assert core.peer_heard == [True]
    assert core.lockstep_pending() == [0]


def test_before_its_first_answer_a_companion_draws_nothing_from_its_lossy_uplink() -> None:
    """Its introductions come on its own clock, as many as wall time allows: kept out of
    the link's random stream, so a lockstep run repeats however long the start took."""
    data = plant_config(n=1).model_dump()
    data["vehicles"][0]["links"] = {"uplink": {"loss": 0.5}}
    core = PlantCore(PlantConfig.model_validate(data))
    companion = MavCodec(1, 191)
    core.receive_link(0, companion.encode(heartbeat()))
    core.start()
    pipe = core.links.pipe("uplink", 0)
    assert pipe is not None
    for _ in range(5):  # a companion whose first telemetry has not reached it yet
        assert core.receive_link(0, companion.encode(heartbeat())) == 1
    assert core.counters["uplink_unimpaired_before_first_answer"] == 5
    assert core.links.counters([1])["1"]["uplink"]["sent"] == 0
    answer = accel_setpoint_message(core.time_boot_ms, 1, 1, (0.0, 0.0, 0.0))
    core.receive_link(0, companion.encode(answer))
    core.receive_link(0, companion.encode(heartbeat()))  # from now on through the link
    assert core.links.counters([1])["1"]["uplink"]["sent"] == 2
