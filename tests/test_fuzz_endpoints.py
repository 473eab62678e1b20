"""No message a peer can send crashes the plant or a companion.

Every message type of the dialect, with arbitrary field values (NaN and
infinities included), addressed to the vehicle, broadcast or to nobody,
arrives as a valid frame on every link; the endpoints may refuse it, count
it or ignore it, but must keep stepping.
"""

from __future__ import annotations

import math
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.config import CompanionConfig
from companion.core import CompanionCore
from mavlink_dialect.codec import MavCodec
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.telemetry import attitude_message, local_position_ned_message
from sitl_plant.config import PlantConfig
from sitl_plant.core import PlantCore

CLASSES = sorted(mavlink.mavlink_map.values(), key=lambda c: c.msgname)
HANDLED = [
    mavlink.MAVLink_command_long_message,
    mavlink.MAVLink_command_int_message,
    mavlink.MAVLink_set_position_target_local_ned_message,
    mavlink.MAVLink_param_set_message,
    mavlink.MAVLink_param_request_read_message,
    mavlink.MAVLink_mission_count_message,
    mavlink.MAVLink_camera_relative_bearing_message,
    mavlink.MAVLink_local_position_ned_message,
    mavlink.MAVLink_attitude_message,
    mavlink.MAVLink_heartbeat_message,
    mavlink.MAVLink_command_ack_message,
    mavlink.MAVLink_file_transfer_protocol_message,
    mavlink.MAVLink_ping_message,
    mavlink.MAVLink_timesync_message,
]
"""What the endpoints act on: drawn as often as all the rest together."""
SIZES = {"uint8_t": 8, "int8_t": 8, "uint16_t": 16, "int16_t": 16, "uint32_t": 32,
         "int32_t": 32, "uint64_t": 64, "int64_t": 64}  # fmt: skip
PLANT = PlantConfig.model_validate(
    {
        "name": "fuzz",
        "dt_s": 0.01,
        "duration_s": 1.0,
        "seed": 0,
        "vehicles": (
            {
                "sysid": 1,
                "initial": {"pos_ned_m": (0, 0, -10), "v_m_s": 2},
                "link": {"port": 1},
                "camera_to": {"port": 2},
            },
            {
                "sysid": 2,
                "initial": {"pos_ned_m": (5, 0, -10), "v_m_s": 2},
                "link": {"port": 3},
                "camera_to": {"port": 4},
            },
        ),
        "start": {"armed": True, "mode": "offboard"},
        "gcs": {"port": 5},
    }
)


def scalar(type_name: str) -> st.SearchStrategy[Any]:
    if type_name in ("float", "double"):
        return st.floats(width=32 if type_name == "float" else 64)
    if type_name == "char":
        return st.binary(max_size=1)
    bits = SIZES[type_name]
    if type_name.startswith("u"):
        return st.integers(0, 2**bits - 1)
    return st.integers(-(2 ** (bits - 1)), 2 ** (bits - 1) - 1)


# Values that reach the handlers' deeper paths, mixed with anything at all.
INTERESTING: dict[str, st.SearchStrategy[Any]] = {
    "command": st.sampled_from(
        [
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
            mavlink.MAV_CMD_DO_SET_MODE,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
            mavlink.MAV_CMD_REQUEST_MESSAGE,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
        ]
    ),
    "type_mask": st.sampled_from([3135, 0]),
    "coordinate_frame": st.sampled_from([1, 8]),
    "param_id": st.sampled_from([b"COM_OF_LOSS_T", b"SR_GLOBAL_POS", b"FORM_AX_MAX"]),
    "param_index": st.integers(-1, 20),
    "observer_sysid": st.just(1),
    "detected_sysid": st.just(2),
    "mission_type": st.integers(0, 3),
}


@st.composite
def messages(draw: st.DrawFn) -> Any:
    cls = draw(st.sampled_from(CLASSES) | st.sampled_from(HANDLED))
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))  # wire order
    values = []
    for name, type_name in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        length = lengths[name]
        if name in INTERESTING and cls in HANDLED and draw(st.booleans()):
            values.append(draw(INTERESTING[name]))
        elif type_name == "char":
            values.append(draw(st.binary(max_size=length or 1)))
        elif length:
            values.append(draw(st.lists(scalar(type_name), min_size=length, max_size=length)))
        elif name in ("target_system", "target_component"):
            values.append(draw(st.sampled_from([0, 1, 2, 191, 250])))
        else:
            values.append(draw(scalar(type_name)))
    return cls(*values)


def frame(msg: Any, system: int, component: int) -> bytes:
    return MavCodec(system, component).encode(msg)


FUZZ = settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@FUZZ
@given(st.lists(messages(), min_size=1, max_size=8))
def test_the_plant_survives_any_message_on_any_link(batch: list[Any]) -> None:
    core = PlantCore(PLANT)
    core.receive_link(0, frame(batch[0], 1, 191))
    core.start()
    for i, msg in enumerate(batch):
        core.receive_link(i % 2, frame(msg, i % 2 + 1, 191))
        core.receive_gcs(frame(msg, 255, 190))
        core.step()
        core.take_outgoing()
    assert core.step_index == len(batch)
    assert all(math.isfinite(x) for x in core.state.ravel())


COMPANION = CompanionConfig.model_validate(
    {"sysid": 1, "role": "follower", "reference_sysid": 2, "offset_ned_m": (-2.0, 0.0, 0.0)}
)


@FUZZ
@given(st.lists(messages(), min_size=1, max_size=8), st.booleans())
def test_a_companion_survives_any_message_from_its_autopilot_or_camera(
    batch: list[Any], lockstep: bool
) -> None:
    core = CompanionCore(COMPANION.model_copy(update={"lockstep": lockstep}))
    for k, msg in enumerate(batch):
        core.receive_link(frame(msg, 1, 1), 0.01 * k)
        core.receive_camera(frame(msg, 1, 100), 0.01 * k)
        core.handle_timer(0.01 * k)
        core.take_outgoing()
    # Whatever came, it is accounted for: on the link (from its own autopilot) what it
    # does not use is counted as ignored and a non-finite pose as refused; on the
    # camera port all but its own camera's bearings are foreign.
    counters = core.counters_dict()
    types = [m.get_type() for m in batch]
    used = (
        "LOCAL_POSITION_NED",
        "ATTITUDE",
        "HEARTBEAT",
        "COMMAND_ACK",
        "POSITION_TARGET_LOCAL_NED",
    )
    ignored = sum(n for k, n in counters.items() if k.startswith("ignored_") and isinstance(n, int))
    assert ignored == sum(t not in used for t in types)
    assert counters["telemetry_refused"] == sum(map(non_finite_pose, batch))
    bearings_of_its_own = [m for m in batch if is_bearing_of(m, 1)]
    assert counters.get("camera_foreign", 0) == len(batch) - len(bearings_of_its_own)
    assert (counters["link_errors"], counters["camera_errors"]) == ({}, {})
    # ... and it still answers its autopilot's next step, with a sane setpoint (a step
    # after every stamp it was sent; there is none after the largest time_boot_ms).
    stamps = [m.time_boot_ms for m in batch if m.get_type() in ("LOCAL_POSITION_NED", "ATTITUDE")]
    stamp_ms, now = max(stamps, default=0) + 1, 0.01 * len(batch) + 1.0
    if stamp_ms > 0xFFFFFFFF:
        return
    telemetry = frame(
        local_position_ned_message(stamp_ms, (1.0, 2.0, -10.0), 2.0, 0.5, 0.0), 1, 1
    ) + frame(attitude_message(stamp_ms, 0.5, 0.0, 0.0, 0.0), 1, 1)
    bearing = mavlink.MAVLink_camera_relative_bearing_message(
        max(0, stamp_ms * 1000 - 4000), 0, 1, 2, 3.0, 0.1, 0.0, 0.05, 0.005, 1
    )
    if lockstep:  # the plant sends a step's camera packets before its telemetry
        core.receive_camera(frame(bearing, 1, 100), now)
    core.receive_link(telemetry, now)
    if not lockstep:
        core.receive_camera(frame(bearing, 1, 100), now)
    core.handle_timer(now)
    answer = [m for d in core.take_outgoing() for m in MavCodec(9, 9).decode(d).messages]
    setpoints = [m for m in answer if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert [(m.time_boot_ms, m.target_system, m.type_mask) for m in setpoints] == [
        (stamp_ms, 1, 3135)
    ]
    accel = (setpoints[0].afx, setpoints[0].afy, setpoints[0].afz)
    assert math.hypot(*accel) <= 5.0 * math.sqrt(3) + 1e-4, accel  # Eq. (2) on every axis
    statuses = [m for m in answer if m.get_type() == "FORMATION_STATUS"]
    assert [m.time_usec for m in statuses] == [stamp_ms * 1000]
    estimated = (*statuses[0].ref_pos_ned_m, *statuses[0].ref_vel_ned_m_s)
    tracking = (mavlink.FORMATION_STATE_TRACKING, mavlink.FORMATION_STATE_COASTING)
    assert statuses[0].state not in tracking or all(map(math.isfinite, estimated)), estimated
    assert all(map(math.isfinite, statuses[0].accel_cmd_m_s2))


def non_finite_pose(msg: Any) -> bool:
    fields = {
        "LOCAL_POSITION_NED": ("x", "y", "z", "vx", "vy", "vz"),
        "ATTITUDE": ("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"),
    }.get(msg.get_type(), ())
    return any(not math.isfinite(getattr(msg, name)) for name in fields)


def is_bearing_of(msg: Any, observer: int) -> bool:
    return bool(msg.get_type() == "CAMERA_RELATIVE_BEARING" and msg.observer_sysid == observer)


ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True, width=32)


@settings(max_examples=300, deadline=None)
@given(
    st.sampled_from([mavlink.MAVLink_command_long_message, mavlink.MAVLink_command_int_message]),
    INTERESTING["command"],
    st.lists(ANY_FLOAT, min_size=7, max_size=7),
)
def test_every_handled_command_with_any_parameters_is_acknowledged(
    cls: Any, command: int, params: list[float]
) -> None:
    core = PlantCore(PLANT)
    core.start()
    core.take_outgoing()
    if cls is mavlink.MAVLink_command_long_message:
        msg = cls(1, 1, command, 0, *params)
    else:
        msg = cls(1, 1, 0, command, 0, 0, *params[:4], 0, 0, params[6])
    core.receive_gcs(frame(msg, 255, 190))
    acks = [
        m
        for d in core.take_outgoing()
        for m in MavCodec(9, 9).decode(d.data).messages
        if m.get_type() == "COMMAND_ACK"
    ]
    assert [a.command for a in acks] == [command]
