"""The ``generic`` profile: this project's acceleration setpoint, as MAVSDK sends one.

Each step: ``SET_POSITION_TARGET_LOCAL_NED``, ``MAV_FRAME_LOCAL_NED``,
type_mask 3135 (``mavlink_dialect.setpoint.TYPE_MASK_ACCEL_ONLY``: position,
velocity, yaw and yaw rate ignored), ``afx, afy, afz`` = the commanded NED
acceleration in m/s^2, ``time_boot_ms`` = the step's stamp -- what MAVSDK's
``Offboard::set_acceleration_ned`` sends. This project's plant flies it
(``sitl_plant``); neither ArduPlane nor PX4 fixed-wing acts on an
acceleration-only setpoint (``../shared/AUTOPILOTS.md``). Engages PX4-style
OFFBOARD, what MAVSDK asks a generic autopilot for.
"""

from __future__ import annotations

from companion.config import CompanionConfig
from companion.engagement import PX4_OFFBOARD
from companion.outputs import OutputStep
from mavlink_dialect.codec import MavCodec, MavMessage
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.ports import AUTOPILOT_COMPONENT_ID
from mavlink_dialect.setpoint import accel_setpoint_fields

MSG_ID_SET_POSITION_TARGET_LOCAL_NED = mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED


class GenericOutput:
    name = "generic"
    mode = PX4_OFFBOARD

    def __init__(self, config: CompanionConfig) -> None:
        self.sysid = config.sysid

    def step_frames(self, step: OutputStep, link: MavCodec) -> list[bytes]:
        fields = accel_setpoint_fields(
            step.stamp_ms, self.sysid, AUTOPILOT_COMPONENT_ID, step.accel_ned_m_s2
        )
        return [link.encode_fields(MSG_ID_SET_POSITION_TARGET_LOCAL_NED, *fields)]

    def on_ack(self, msg: MavMessage) -> None:
        pass

    def on_param_value(self, msg: MavMessage) -> bool:
        return False

    def counters(self) -> dict[str, object]:
        return {}
