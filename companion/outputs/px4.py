"""The ``px4`` profile: PX4 fixed-wing offboard, a setpoint on the predicted own path.

Each step: ``SET_POSITION_TARGET_LOCAL_NED``, ``MAV_FRAME_LOCAL_NED``,
type_mask 3072 (``IGNORE_YAW 1024 | IGNORE_YAW_RATE 2048``: position,
velocity and acceleration used), ``time_boot_ms`` = the step's stamp, NED
metres, m/s and m/s^2:

* position ``x, y, z = p + v h + a h^2 / 2``,
* velocity ``vx, vy, vz = v + a h``,
* acceleration ``afx, afy, afz = a``,

with p and v the vehicle's own (telemetry), a the controller's command in NED
(``velocity_frame_to_ned``) and h = ``px4.horizon_s``: where the commanded
acceleration would take the UAV h from now. With ``px4.altitude_lead_s`` set,
z is instead the desired position's down + its down rate * that lead (while
there is a desired position; the prediction's otherwise).

Where PX4 handles it: ``src/modules/mavlink/mavlink_receiver.cpp``,
``handle_message_set_position_target_local_ned`` (LOCAL_NED; the type_mask
picks position, velocity and acceleration into the trajectory setpoint), and
``src/modules/fw_pos_control/FixedwingPositionControl.cpp``, ``Run()`` /
``control_auto_path``: offboard flies the setpoint as a path. A position is
required and its z is the TECS's altitude setpoint; the velocity gives the
path's direction; the acceleration's horizontal part normal to the
horizontal velocity becomes the path's curvature (``loiter_radius =
|v_xy|^2 / |a_n|``). PX4 fixed-wing flies its trim airspeed in offboard (the
setpoint's cruising_speed is forced to NaN), so the along-track part of the
command -- the speed the controller asks for -- cannot act: only the path's
geometry does. Height, too, acts only through the prediction: with
``horizon_s`` = 0 the altitude setpoint is the present altitude (held);
with h > 0 it leads by ``v_z h + a_z h^2 / 2``. Engages OFFBOARD
(``custom_mode = 6 << 16``), as the generic profile.
"""

from __future__ import annotations

from companion.config import CompanionConfig
from companion.engagement import PX4_OFFBOARD
from companion.outputs import OutputStep, Vec3
from mavlink_dialect.codec import MavCodec, MavMessage
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.ports import AUTOPILOT_COMPONENT_ID
from mavlink_dialect.setpoint import IGNORE_YAW, IGNORE_YAW_RATE

MSG_ID_SET_POSITION_TARGET_LOCAL_NED = mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
TYPE_MASK_POSITION_VELOCITY_ACCEL = IGNORE_YAW | IGNORE_YAW_RATE
assert TYPE_MASK_POSITION_VELOCITY_ACCEL == 3072


def predicted_setpoint(
    pos_ned_m: Vec3, vel_ned_m_s: Vec3, accel_ned_m_s2: Vec3, horizon_s: float
) -> tuple[Vec3, Vec3]:
    """(position, velocity) after ``horizon_s`` at constant acceleration."""
    h = horizon_s
    half_h2 = 0.5 * h * h
    (px, py, pz), (vx, vy, vz), (ax, ay, az) = pos_ned_m, vel_ned_m_s, accel_ned_m_s2
    return (
        (px + vx * h + ax * half_h2, py + vy * h + ay * half_h2, pz + vz * h + az * half_h2),
        (vx + ax * h, vy + ay * h, vz + az * h),
    )


class Px4Output:
    name = "px4"
    mode = PX4_OFFBOARD

    def __init__(self, config: CompanionConfig) -> None:
        self.sysid = config.sysid
        self.horizon_s = config.px4.horizon_s
        self.altitude_lead_s = config.px4.altitude_lead_s

    def step_frames(self, step: OutputStep, link: MavCodec) -> list[bytes]:
        accel = step.accel_ned_m_s2
        own = step.own
        pos, vel = predicted_setpoint(own.pos_ned_m, own.vel_ned_m_s, accel, self.horizon_s)
        lead = self.altitude_lead_s
        slot, slot_vel = step.desired_pos_ned_m, step.desired_vel_ned_m_s
        if lead is not None and slot is not None and slot_vel is not None:
            pos = (pos[0], pos[1], slot[2] + slot_vel[2] * lead)
        fields = (
            step.stamp_ms,
            self.sysid,
            AUTOPILOT_COMPONENT_ID,
            mavlink.MAV_FRAME_LOCAL_NED,
            TYPE_MASK_POSITION_VELOCITY_ACCEL,
            *pos,
            *vel,
            *accel,
            0.0,
            0.0,
        )
        return [link.encode_fields(MSG_ID_SET_POSITION_TARGET_LOCAL_NED, *fields)]

    def on_ack(self, msg: MavMessage) -> None:
        pass

    def counters(self) -> dict[str, object]:
        return {}
