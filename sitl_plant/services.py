"""MAVLink microservices of a simulated autopilot, beyond setpoints and commands.

Pure handlers: a message addressed to the vehicle in, replies into the
vehicle's outbox on the link it came from.

* Parameters: PARAM_REQUEST_LIST, PARAM_REQUEST_READ (by id or index),
  PARAM_SET (answered with the value in force; an unknown name gets no
  PARAM_VALUE, only a STATUSTEXT warning, as it exists nowhere).
* Missions: this vehicle flies no missions. MISSION_REQUEST_LIST gets
  MISSION_COUNT 0 of the asked mission_type; an upload (MISSION_COUNT > 0)
  gets MISSION_ACK UNSUPPORTED; MISSION_CLEAR_ALL is ACCEPTED (nothing to
  clear).
* PING and TIMESYNC requests are answered (PING targeted at the requester;
  the TIMESYNC of this MAVLink version has no target fields); the vehicle's
  clock is simulation time (TIMESYNC in ns since boot).
* MAVLink FTP is not offered (no FTP capability bit): every
  FILE_TRANSFER_PROTOCOL request gets a NAK ``UnknownCommand`` at once, so a
  client falls back to the parameter protocol instead of timing out.
* REQUEST_DATA_STREAM (the pre-2019 stream request MAVProxy still sends) is
  tolerated and ignored: rates are SET_MESSAGE_INTERVAL's and the SR_*
  parameters' business.
"""

from __future__ import annotations

import struct
from collections.abc import Callable

from mavlink_dialect.codec import MavMessage
from mavlink_dialect.generated import formation as mavlink
from sitl_plant import telemetry_messages
from sitl_plant.parameters import VehicleParameters
from sitl_plant.telemetry_messages import Kinematics

Reply = Callable[[MavMessage], None]


def param_value(params: VehicleParameters, index: int) -> MavMessage:
    name = params.specs[index].name
    return mavlink.MAVLink_param_value_message(
        name.encode("ascii"),
        params.values[name],
        mavlink.MAV_PARAM_TYPE_REAL32,
        params.count,
        index,
    )


def _param_name(raw: object) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).rstrip("\x00")


def handle(
    msg: MavMessage, params: VehicleParameters, k: Kinematics, reply: Reply, warn: Reply
) -> bool:
    """Answer ``msg`` if it belongs to a service here; False if it does not."""
    msg_type = msg.get_type()
    if msg_type == "PARAM_REQUEST_LIST":
        for index in range(params.count):
            reply(param_value(params, index))
    elif msg_type == "PARAM_REQUEST_READ":
        by_index = msg.param_index >= 0
        name = params.name_at(msg.param_index) if by_index else _param_name(msg.param_id)
        _answer(params, name or f"#{msg.param_index}", None, reply, warn)
    elif msg_type == "PARAM_SET":
        _answer(params, _param_name(msg.param_id), float(msg.param_value), reply, warn)
    elif msg_type == "MISSION_REQUEST_LIST":
        reply(
            mavlink.MAVLink_mission_count_message(
                msg.get_srcSystem(), msg.get_srcComponent(), 0, msg.mission_type
            )
        )
    elif msg_type == "MISSION_COUNT":
        result = mavlink.MAV_MISSION_ACCEPTED if msg.count == 0 else mavlink.MAV_MISSION_UNSUPPORTED
        reply(_mission_ack(msg, result))
    elif msg_type == "MISSION_CLEAR_ALL":
        reply(_mission_ack(msg, mavlink.MAV_MISSION_ACCEPTED))
    elif msg_type in ("MISSION_ITEM_INT", "MISSION_ITEM"):
        reply(_mission_ack(msg, mavlink.MAV_MISSION_UNSUPPORTED))
    elif msg_type == "PING":
        if msg.target_system == 0 and msg.target_component == 0:  # a request, not a reply
            reply(
                mavlink.MAVLink_ping_message(
                    msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
                )
            )
    elif msg_type == "TIMESYNC":
        if msg.tc1 == 0:  # a request (this TIMESYNC has no target fields)
            reply(mavlink.MAVLink_timesync_message(round(k.time_s * 1e9), msg.ts1))
    elif msg_type == "FILE_TRANSFER_PROTOCOL":
        reply(_ftp_nak(msg))
    elif msg_type == "REQUEST_DATA_STREAM":
        pass
    else:
        return False
    return True


FTP_NAK = 129
FTP_ERR_UNKNOWN_COMMAND = 7
_FTP_HEADER = struct.Struct("<HBBBBBBI")


def _ftp_nak(msg: MavMessage) -> MavMessage:
    """A NAK of any MAVLink FTP request (sequence + 1, same session, one error byte)."""
    seq, session, opcode, *_ = _FTP_HEADER.unpack(bytes(msg.payload[: _FTP_HEADER.size]))
    header = _FTP_HEADER.pack((seq + 1) & 0xFFFF, session, FTP_NAK, 1, opcode, 0, 0, 0)
    payload = [*list(header), FTP_ERR_UNKNOWN_COMMAND]
    payload += [0] * (251 - len(payload))
    return mavlink.MAVLink_file_transfer_protocol_message(
        0, msg.get_srcSystem(), msg.get_srcComponent(), payload
    )


def _answer(
    params: VehicleParameters, name: str, new_value: float | None, reply: Reply, warn: Reply
) -> None:
    """PARAM_VALUE of ``name`` (after setting it, if ``new_value``), or a warning."""
    index = params.index_of(name)
    if index is None:
        text = f"Unknown parameter {name}"
        warn(telemetry_messages.statustext(mavlink.MAV_SEVERITY_WARNING, text))
        return
    if new_value is not None:
        params.set(name, new_value)
    reply(param_value(params, index))


def _mission_ack(msg: MavMessage, result: int) -> MavMessage:
    return mavlink.MAVLink_mission_ack_message(
        msg.get_srcSystem(), msg.get_srcComponent(), result, getattr(msg, "mission_type", 0)
    )


def autopilot_version(sysid: int) -> MavMessage:
    """What the vehicle can do, truthfully: MAVLink 2, COMMAND_INT, local NED setpoints."""
    capabilities = (
        mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    )
    version = (0 << 24) | (1 << 16) | (0 << 8) | 255  # 0.1.0, release
    zeros8 = [0] * 8
    return mavlink.MAVLink_autopilot_version_message(
        capabilities, version, 0, 0, 0, zeros8, zeros8, zeros8, 0, 0, sysid
    )
