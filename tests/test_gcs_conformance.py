"""What a ground station sees of a real-time case-1 formation: a pymavlink conformance suite.

One ``formation run --realtime`` of case 1 (plant + four companion processes)
serves every test of the module; the tests speak to it as a ground station on
its ``--gcs`` port with pymavlink's mavutil. Commands that change a vehicle
only touch UAV 4, the last in its chain, and put it back.
"""

from __future__ import annotations

import math
import time
from collections import Counter, defaultdict
from collections.abc import Iterator
from typing import Any

import pytest

from mavlink_dialect.geodesy import geodetic_to_ned
from mavlink_dialect.modes import MainMode, main_mode_of
from mavlink_dialect.setpoint import TYPE_MASK_ACCEL_ONLY, accel_setpoint_message
from tests.support.formation_run import LiveRun, live_formation
from tests.support.mavlink_client import connect, mavlink, wait_for

pytestmark = pytest.mark.processes
SYSIDS = (1, 2, 3, 4)
HOME = (47.397742, 8.545594, 488.0)


class Gcs:
    def __init__(self, port: int) -> None:
        self.conn = connect(f"udpin:127.0.0.1:{port}", 255, 190)

    def send(self, msg: Any) -> None:
        self.conn.mav.send(msg)

    def wait(self, msg_type: str | list[str], timeout_s: float = 10.0, **match: Any) -> Any:
        return wait_for(self.conn, msg_type, timeout_s, **match)

    def collect(self, seconds: float, types: list[str] | None = None) -> list[Any]:
        out = []
        deadline = time.monotonic() + seconds
        while (remaining := deadline - time.monotonic()) > 0:
            msg = self.conn.recv_match(type=types, blocking=True, timeout=remaining)
            if msg is not None and msg.get_type() != "BAD_DATA":
                out.append(msg)
        return out

    def command(self, target: int, cmd: int, *params: float, component: int = 1) -> Any:
        p = (*params, 0, 0, 0, 0, 0, 0, 0)[:7]
        self.send(mavlink.MAVLink_command_long_message(target, component, cmd, 0, *p))
        return self.wait("COMMAND_ACK", command=cmd, get_srcSystem=target)

    def close(self) -> None:
        self.conn.close()


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveRun]:
    with live_formation(tmp_path_factory.mktemp("gcs")) as run:
        yield run


@pytest.fixture
def gcs(live: LiveRun) -> Iterator[Gcs]:
    station = Gcs(live.gcs_port)
    station.wait("HEARTBEAT", timeout_s=60)  # the run may still be starting its processes
    yield station
    station.close()


def by_system(messages: list[Any]) -> dict[int, list[Any]]:
    out: dict[int, list[Any]] = defaultdict(list)
    for m in messages:
        out[m.get_srcSystem()].append(m)
    return out


def test_every_vehicle_is_a_fixed_wing_autopilot_whose_position_moves(gcs: Gcs) -> None:
    first = by_system(gcs.collect(1.5, ["HEARTBEAT", "GLOBAL_POSITION_INT"]))
    time.sleep(1.0)
    later = by_system(gcs.collect(1.5, ["GLOBAL_POSITION_INT"]))
    for sysid in SYSIDS:
        beats = [
            m for m in first[sysid] if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1
        ]
        assert beats, f"no HEARTBEAT from UAV {sysid}"
        assert (beats[0].type, beats[0].autopilot) == (
            mavlink.MAV_TYPE_FIXED_WING,
            mavlink.MAV_AUTOPILOT_GENERIC,
        )
        a = next(m for m in first[sysid] if m.get_type() == "GLOBAL_POSITION_INT")
        b = later[sysid][-1]
        assert (a.lat, a.lon) != (b.lat, b.lon), f"UAV {sysid} does not move"


def test_the_ground_station_telemetry_set(gcs: Gcs) -> None:
    wanted = {
        "HEARTBEAT", "SYS_STATUS", "GLOBAL_POSITION_INT", "GPS_RAW_INT", "LOCAL_POSITION_NED",
        "ATTITUDE", "VFR_HUD", "EXTENDED_SYS_STATE", "HOME_POSITION", "BATTERY_STATUS",
        "SYSTEM_TIME", "POSITION_TARGET_LOCAL_NED",
    }  # fmt: skip
    seen = by_system(gcs.collect(6.0, sorted(wanted)))
    for sysid in SYSIDS:
        assert {m.get_type() for m in seen[sysid]} == wanted, f"UAV {sysid}"
        status = next(m for m in seen[sysid] if m.get_type() == "SYS_STATUS")
        prearm = mavlink.MAV_SYS_STATUS_PREARM_CHECK
        for field in ("present", "enabled", "health"):
            assert getattr(status, f"onboard_control_sensors_{field}") & prearm
        landed = next(m for m in seen[sysid] if m.get_type() == "EXTENDED_SYS_STATE")
        assert landed.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
        echo = next(m for m in seen[sysid] if m.get_type() == "POSITION_TARGET_LOCAL_NED")
        assert (echo.type_mask, echo.coordinate_frame) == (TYPE_MASK_ACCEL_ONLY, 1)


def test_global_position_is_local_position_around_home(gcs: Gcs) -> None:
    messages = gcs.collect(1.0, ["LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"])

    def key(m: Any) -> tuple[int, int]:  # every vehicle reports at the same stamps
        return (m.get_srcSystem(), m.time_boot_ms)

    locals_ = {key(m): m for m in messages if m.get_type() == "LOCAL_POSITION_NED"}
    pairs = [
        (locals_[key(m)], m)
        for m in messages
        if m.get_type() == "GLOBAL_POSITION_INT" and key(m) in locals_
    ]
    assert pairs, "no LOCAL_POSITION_NED and GLOBAL_POSITION_INT of the same time"
    local, glob = pairs[-1]
    north, east, down = geodetic_to_ned(glob.lat / 1e7, glob.lon / 1e7, glob.alt / 1000, *HOME)
    assert (north, east, down) == pytest.approx((local.x, local.y, local.z), abs=0.02)
    assert glob.relative_alt / 1000 == pytest.approx(-local.z, abs=0.002)
    home = gcs.wait("HOME_POSITION", get_srcSystem=2)
    assert (home.latitude, home.longitude) == (round(HOME[0] * 1e7), round(HOME[1] * 1e7))


def test_formation_status_of_every_companion_reaches_the_ground_station(gcs: Gcs) -> None:
    statuses = by_system(gcs.collect(1.0, ["FORMATION_STATUS"]))
    for sysid in SYSIDS:
        assert statuses[sysid], f"no FORMATION_STATUS from UAV {sysid}"
        assert {m.get_srcComponent() for m in statuses[sysid]} == {191}
    assert statuses[1][-1].state == mavlink.FORMATION_STATE_LEADER
    assert {m.state for m in statuses[4]} == {mavlink.FORMATION_STATE_TRACKING}
    assert {m.reference_sysid for m in statuses[4]} == {3}


def rate_hz(gcs: Gcs, msg_type: str, sysid: int, seconds: float = 2.0) -> float:
    messages = [m for m in gcs.collect(seconds, [msg_type]) if m.get_srcSystem() == sysid]
    return len(messages) / seconds


def test_set_message_interval_is_honoured_and_acknowledged(gcs: Gcs) -> None:
    vfr = mavlink.MAVLINK_MSG_ID_VFR_HUD
    ack = gcs.command(2, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, vfr, 50_000)  # 20 Hz
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert rate_hz(gcs, "VFR_HUD", 2) == pytest.approx(20, abs=4)
    assert gcs.command(2, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, vfr, -1).result == 0
    assert rate_hz(gcs, "VFR_HUD", 2) == 0
    assert gcs.command(2, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, vfr, 0).result == 0  # default
    assert rate_hz(gcs, "VFR_HUD", 2) == pytest.approx(4, abs=1.5)
    unknown = gcs.command(2, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 100_000)
    assert unknown.result == mavlink.MAV_RESULT_DENIED


def test_request_data_stream_is_tolerated(gcs: Gcs) -> None:
    gcs.send(mavlink.MAVLink_request_data_stream_message(0, 0, 0, 10, 1))
    assert rate_hz(gcs, "GLOBAL_POSITION_INT", 1) == pytest.approx(5, abs=1.5)


@pytest.mark.parametrize(
    ("msg_id", "reply"),
    [
        (mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, "AUTOPILOT_VERSION"),
        (mavlink.MAVLINK_MSG_ID_HOME_POSITION, "HOME_POSITION"),
        (mavlink.MAVLINK_MSG_ID_ATTITUDE, "ATTITUDE"),
    ],
)
def test_request_message(gcs: Gcs, msg_id: int, reply: str) -> None:
    ack = gcs.command(3, mavlink.MAV_CMD_REQUEST_MESSAGE, msg_id)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    msg = gcs.wait(reply, get_srcSystem=3)
    if reply == "AUTOPILOT_VERSION":
        for bit in (
            mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
            mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
            mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
        ):
            assert msg.capabilities & bit
        assert not msg.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        assert msg.uid == 3


def test_request_message_of_something_it_does_not_have(gcs: Gcs) -> None:
    ack = gcs.command(3, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_ADSB_VEHICLE)
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED


def all_params(gcs: Gcs, sysid: int) -> dict[str, Any]:
    gcs.send(mavlink.MAVLink_param_request_list_message(sysid, 1))
    first = gcs.wait("PARAM_VALUE", get_srcSystem=sysid)
    values = {first.param_id: first}
    deadline = time.monotonic() + 10
    while len(values) < first.param_count and time.monotonic() < deadline:
        msg = gcs.wait("PARAM_VALUE", get_srcSystem=sysid)
        values[msg.param_id] = msg
    return values


def test_parameter_list_is_complete_and_consistent(gcs: Gcs) -> None:
    values = all_params(gcs, 2)
    counts = {m.param_count for m in values.values()}
    assert counts == {len(values)}
    assert sorted(m.param_index for m in values.values()) == list(range(len(values)))
    for name in ("COM_OF_LOSS_T", "FW_AIRSPD_TRIM", "FORM_AX_MAX", "FORM_AY_MAX", "FORM_AZ_MAX"):
        assert name in values
    assert values["COM_OF_LOSS_T"].param_value == pytest.approx(1.0)
    assert values["FORM_AZ_MAX"].param_value == pytest.approx(5.0)
    assert all(m.param_type == mavlink.MAV_PARAM_TYPE_REAL32 for m in values.values())
    assert any(name.startswith("SR_") for name in values)


def test_parameter_read_by_name_and_by_index(gcs: Gcs) -> None:
    gcs.send(mavlink.MAVLink_param_request_read_message(2, 1, b"FW_AIRSPD_TRIM", -1))
    by_name = gcs.wait("PARAM_VALUE", get_srcSystem=2, param_id="FW_AIRSPD_TRIM")
    gcs.send(mavlink.MAVLink_param_request_read_message(2, 1, b"", by_name.param_index))
    by_index = gcs.wait("PARAM_VALUE", get_srcSystem=2, param_index=by_name.param_index)
    assert by_index.param_id == "FW_AIRSPD_TRIM"
    assert by_index.param_value == pytest.approx(1.5)


def test_parameter_set_takes_effect_at_once(gcs: Gcs) -> None:
    gcs.send(mavlink.MAVLink_param_set_message(3, 1, b"SR_GLOBAL_POS", 20.0, 9))
    reply = gcs.wait("PARAM_VALUE", get_srcSystem=3, param_id="SR_GLOBAL_POS")
    assert reply.param_value == pytest.approx(20.0)
    assert rate_hz(gcs, "GLOBAL_POSITION_INT", 3) == pytest.approx(20, abs=4)
    gcs.send(mavlink.MAVLink_param_set_message(3, 1, b"SR_GLOBAL_POS", 5.0, 9))
    gcs.wait("PARAM_VALUE", get_srcSystem=3, param_id="SR_GLOBAL_POS", param_value=5.0)


def test_parameter_set_out_of_range_keeps_the_value(gcs: Gcs) -> None:
    gcs.send(mavlink.MAVLink_param_set_message(3, 1, b"COM_OF_LOSS_T", -4.0, 9))
    reply = gcs.wait("PARAM_VALUE", get_srcSystem=3, param_id="COM_OF_LOSS_T")
    assert reply.param_value == pytest.approx(1.0)


def test_a_parameter_that_does_not_exist(gcs: Gcs) -> None:
    gcs.send(mavlink.MAVLink_param_set_message(3, 1, b"NO_SUCH_PARAM", 1.0, 9))
    warning = gcs.wait("STATUSTEXT", get_srcSystem=3)
    assert "NO_SUCH_PARAM" in warning.text
    gcs.send(mavlink.MAVLink_param_request_read_message(3, 1, b"NO_SUCH_PARAM", -1))
    replies = [m for m in gcs.collect(1.0, ["PARAM_VALUE"]) if m.param_id == "NO_SUCH_PARAM"]
    assert replies == []


@pytest.mark.parametrize("mission_type", [0, 1, 2])
def test_missions_are_empty_and_uploads_refused(gcs: Gcs, mission_type: int) -> None:
    gcs.send(mavlink.MAVLink_mission_request_list_message(4, 1, mission_type))
    count = gcs.wait("MISSION_COUNT", get_srcSystem=4, mission_type=mission_type)
    assert count.count == 0
    assert (count.target_system, count.target_component) == (255, 190)
    gcs.send(mavlink.MAVLink_mission_count_message(4, 1, 3, mission_type))
    ack = gcs.wait("MISSION_ACK", get_srcSystem=4, mission_type=mission_type)
    assert ack.type == mavlink.MAV_MISSION_UNSUPPORTED


def test_every_command_gets_an_ack_and_unknown_ones_are_unsupported(gcs: Gcs) -> None:
    ack = gcs.command(4, mavlink.MAV_CMD_NAV_TAKEOFF)
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
    gcs.send(
        mavlink.MAVLink_command_int_message(
            4, 1, 0, mavlink.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, 0, 0, 0, 10.0
        )
    )
    ack = gcs.wait("COMMAND_ACK", command=mavlink.MAV_CMD_DO_REPOSITION)
    assert (ack.get_srcSystem(), ack.result) == (4, mavlink.MAV_RESULT_UNSUPPORTED)
    denied = gcs.command(4, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)  # in the air
    assert denied.result == mavlink.MAV_RESULT_DENIED


def test_commands_reach_only_their_target(gcs: Gcs) -> None:
    gcs.send(
        mavlink.MAVLink_command_long_message(
            2, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 0
        )
    )
    acks = [
        m for m in gcs.collect(1.0, ["COMMAND_ACK"]) if m.command == mavlink.MAV_CMD_NAV_TAKEOFF
    ]
    assert [m.get_srcSystem() for m in acks] == [2]
    gcs.send(
        mavlink.MAVLink_command_long_message(
            9, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 0
        )
    )
    acks = [
        m for m in gcs.collect(1.0, ["COMMAND_ACK"]) if m.command == mavlink.MAV_CMD_NAV_TAKEOFF
    ]
    assert acks == []


def set_mode(gcs: Gcs, sysid: int, mode: MainMode) -> list[Any]:
    gcs.send(
        mavlink.MAVLink_command_long_message(
            sysid, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, mode, 0, 0, 0, 0, 0
        )
    )
    return [
        m
        for m in gcs.collect(1.5, ["COMMAND_ACK", "STATUSTEXT", "HEARTBEAT"])
        if m.get_srcSystem() == sysid and m.get_srcComponent() == 1
    ]


def test_mode_change_and_back_is_acknowledged_announced_and_shown(gcs: Gcs) -> None:
    for mode in (MainMode.POSCTL, MainMode.OFFBOARD):  # back: its companion streams setpoints
        replies = set_mode(gcs, 4, mode)
        acks = [m for m in replies if m.get_type() == "COMMAND_ACK"]
        assert [m.result for m in acks] == [mavlink.MAV_RESULT_ACCEPTED]
        texts = [m.text for m in replies if m.get_type() == "STATUSTEXT"]
        assert f"Mode: {mode.name}" in texts
        beats = [m for m in replies if m.get_type() == "HEARTBEAT"]
        assert beats
        assert main_mode_of(beats[-1].custom_mode) == mode


MARKER_NED_M_S2 = (0.375, -0.625, 0.125)
"""An acceleration no companion commands, exact in float32: an echo of it is ours."""


def echoes_while_sending(gcs: Gcs, msg: Any, seconds: float = 1.0) -> list[Any]:
    """UAV 4's POSITION_TARGET_LOCAL_NED (the active setpoint) while ``msg`` goes out
    every 2 ms: its companion sends one a step (10 ms), so a setpoint the plant takes
    is the active one at most of the steps."""
    echoes = []
    last_sent = -math.inf
    deadline = time.monotonic() + seconds
    while (now := time.monotonic()) < deadline:
        if now - last_sent >= 0.002:
            gcs.send(msg)
            last_sent = now
        echo = gcs.conn.recv_match(type="POSITION_TARGET_LOCAL_NED", blocking=True, timeout=0.002)
        if echo is not None and echo.get_srcSystem() == 4:
            echoes.append(echo)
    return echoes


def is_marker(echo: Any) -> bool:
    return (echo.afx, echo.afy, echo.afz) == MARKER_NED_M_S2


def test_unsupported_setpoints_are_not_obeyed(gcs: Gcs) -> None:
    gcs.wait("POSITION_TARGET_LOCAL_NED", get_srcSystem=4, type_mask=TYPE_MASK_ACCEL_ONLY)
    echo_id = mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED
    accepted = mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(4, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, echo_id, 20_000).result == accepted
    bad = accel_setpoint_message(0, 4, 1, MARKER_NED_M_S2)
    bad.type_mask = 0  # position + velocity + acceleration: not honoured
    try:
        refused = echoes_while_sending(gcs, bad)
        # The same setpoint with the supported mask: the probe does see a stranger's
        # setpoint take over (UAV 4's companion takes it back within a step).
        obeyed = echoes_while_sending(gcs, accel_setpoint_message(0, 4, 1, MARKER_NED_M_S2))
    finally:
        assert gcs.command(4, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, echo_id, 0).result == accepted
    assert len(refused) >= 20 and len(obeyed) >= 20, (len(refused), len(obeyed))  # ~50 each
    assert sum(map(is_marker, obeyed)) >= 0.2 * len(obeyed)
    assert not any(map(is_marker, refused))
    assert {m.type_mask for m in refused + obeyed} == {TYPE_MASK_ACCEL_ONLY}


def test_ping_and_timesync_are_answered(gcs: Gcs) -> None:
    gcs.send(mavlink.MAVLink_ping_message(123456, 77, 0, 0))
    pings = [m for m in gcs.collect(1.0, ["PING"]) if m.seq == 77]
    assert sorted(m.get_srcSystem() for m in pings) == list(SYSIDS)
    assert all(
        (m.target_system, m.target_component, m.time_usec) == (255, 190, 123456) for m in pings
    )
    gcs.send(mavlink.MAVLink_timesync_message(0, 987654321))
    replies = [m for m in gcs.collect(1.0, ["TIMESYNC"]) if m.ts1 == 987654321]
    assert sorted(m.get_srcSystem() for m in replies) == list(SYSIDS)
    assert all(m.tc1 > 0 for m in replies)


def test_the_run_keeps_flying_through_all_of_this(gcs: Gcs, live: LiveRun) -> None:
    statuses = by_system(gcs.collect(2.0, ["FORMATION_STATUS"]))
    for sysid in SYSIDS:  # each companion steps at 100 Hz
        assert len(statuses[sysid]) >= 50, f"UAV {sysid}: {len(statuses[sysid])} statuses in 2 s"
    assert {m.state for m in statuses[1]} == {mavlink.FORMATION_STATE_LEADER}
    states = Counter(m.state for sysid in SYSIDS[1:] for m in statuses[sysid])
    # A pause of the machine (up to 100 ms here) can make a follower coast for a moment.
    assert states[mavlink.FORMATION_STATE_TRACKING] >= 0.9 * sum(states.values())
    assert states[mavlink.FORMATION_STATE_LOST] == 0
    assert live.process.popen.poll() is None, live.process.output()
