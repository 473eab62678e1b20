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

Opt-in speed channel (``px4.trim_airspeed_control``): what PX4 flies in
offboard *is* a parameter, FW_AIRSPD_TRIM, and it reads it again whenever a
parameter changes. ``PARAM_SET`` (target the autopilot, param_id
``FW_AIRSPD_TRIM``, ``MAV_PARAM_TYPE_REAL32`` -- PX4 ignores a set whose type
differs from the parameter's), value = the trim target ``v + a_x *
px4.speed_horizon_s`` (the cruise speed while no reference is seen), clamped
to ``[max(v_min, airspeed_min), airspeed_max]``; sent only while the
HEARTBEAT shows OFFBOARD, only when the target moved by more than
``px4.speed_deadband_m_s`` from the last one written, and at most every
``px4.param_period_s`` (default 0.5 s, at least 0.1 s: the writes are
what limits the along-track bandwidth, and their cost is below). What PX4
does with it (PX4 main, early 2026):

* ``src/modules/mavlink/mavlink_parameters.cpp``: PARAM_SET of a float
  parameter with ``MAV_PARAM_TYPE_REAL32`` -> ``param_set()`` then
  ``send_param()``: a PARAM_VALUE echo, always; no range check. The changed
  value may be sent once more with the other unsaved ones
  (``send_untransmitted``); every FW_AIRSPD_TRIM PARAM_VALUE is counted.
* ``src/lib/parameters/parameters.cpp`` ``param_set_internal``: a change
  (more than FLT_EPSILON) publishes ``parameter_update`` -- every module
  re-reads its parameters -- and requests an autosave;
  ``src/lib/parameters/autosave.cpp``: the whole set is saved 300 ms later,
  at most every 2 s (``rate_limit = 2_s``), and on boards that keep
  parameters in flash not before disarming. So while the trim moves, the
  parameter file is rewritten every 2 s whatever the write rate; a faster
  rate costs a ``parameter_update`` (and a PARAM_VALUE on every link) each.
* ``src/modules/fw_lateral_longitudinal_control/FwLateralLongitudinalControl.cpp``:
  ``parameters_update()`` on the next ``parameter_update`` (the next control
  cycle), ``adapt_airspeed_setpoint``: the offboard path's NaN airspeed
  becomes ``PerformanceModel::getCalibratedTrimAirspeed()`` =
  ``constrain(FW_AIRSPD_TRIM * sqrt(weight ratio), FW_AIRSPD_MIN,
  FW_AIRSPD_MAX)`` (``src/lib/fw_performance_model/PerformanceModel.cpp``),
  and the airspeed setpoint moves to it at ``ASPD_SP_SLEW_RATE`` = 1 m/s^2.

Caveats: it is a parameter write, not a setpoint. It persists: saved to
storage, it is the trim after a reboot, and it is the speed of position mode,
of RTL and of the failsafes too (offboard loss included) -- a companion that
stops should write back the value it found (PARAM_REQUEST_READ at
engagement), which this one does not do yet (the PARAM_VALUE answers reach
``on_param_value``, which counts them and keeps the value in force). The
target is a ground speed (the companion knows no wind), PX4 flies it as a
calibrated airspeed.
"""

from __future__ import annotations

import math

from companion.config import CompanionConfig
from companion.engagement import PX4_OFFBOARD
from companion.outputs import OutputStep, Vec3
from companion.outputs.pacing import PacedTarget
from mavlink_dialect.codec import MavCodec, MavMessage
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.ports import AUTOPILOT_COMPONENT_ID
from mavlink_dialect.setpoint import IGNORE_YAW, IGNORE_YAW_RATE

MSG_ID_SET_POSITION_TARGET_LOCAL_NED = mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
TYPE_MASK_POSITION_VELOCITY_ACCEL = IGNORE_YAW | IGNORE_YAW_RATE
assert TYPE_MASK_POSITION_VELOCITY_ACCEL == 3072
TRIM_PARAM = "FW_AIRSPD_TRIM"
ECHO_TOLERANCE_M_S = 1e-3
"""A PARAM_VALUE within this of the value written echoes it (float32 on the wire)."""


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


class TrimChannel(PacedTarget):
    """FW_AIRSPD_TRIM writes: when to write again, and the echoes heard."""

    def __init__(self, deadband_m_s: float, period_s: float) -> None:
        super().__init__(deadband_m_s, period_s)
        self.in_force_m_s: float | None = None
        """The value of the latest FW_AIRSPD_TRIM PARAM_VALUE."""

    def on_value(self, value: float) -> None:
        self.in_force_m_s = value
        written = self.last_value
        if written is None or abs(value - written) > ECHO_TOLERANCE_M_S:
            self.results["values_other"] += 1  # read, refused, or someone else's set
        else:
            self.results["echoes"] += 1


def _param_id(raw: object) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).rstrip("\x00")


class Px4Output:
    name = "px4"
    mode = PX4_OFFBOARD

    def __init__(self, config: CompanionConfig) -> None:
        self.sysid = config.sysid
        out = config.px4
        self.horizon_s = out.horizon_s
        self.altitude_lead_s = out.altitude_lead_s
        self.trim_control = out.trim_airspeed_control
        self.speed_horizon_s = out.speed_horizon_s
        self.cruise_speed_m_s = config.limits.cruise_speed_m_s
        self.speed_min_m_s = max(config.limits.v_min_m_s, out.airspeed_min_m_s or 0.0)
        self.speed_max_m_s = math.inf if out.airspeed_max_m_s is None else out.airspeed_max_m_s
        self.trim = TrimChannel(out.speed_deadband_m_s, out.param_period_s)
        self._was_in_mode = False

    def trim_target_m_s(self, step: OutputStep) -> float:
        if step.desired_pos_ned_m is None:
            target = self.cruise_speed_m_s
        else:
            target = step.own.speed_m_s + step.accel_cmd_m_s2[0] * self.speed_horizon_s
        return max(self.speed_min_m_s, min(self.speed_max_m_s, target))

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
        frames = [link.encode_fields(MSG_ID_SET_POSITION_TARGET_LOCAL_NED, *fields)]
        if self.trim_control:
            frames.extend(self._trim_frames(step, link))
        return frames

    def _trim_frames(self, step: OutputStep, link: MavCodec) -> list[bytes]:
        if step.in_mode and not self._was_in_mode:
            self.trim.last_value = None  # (re-)entering OFFBOARD: write the trim again
        self._was_in_mode = step.in_mode
        if not step.in_mode:
            return []
        target = self.trim_target_m_s(step)
        if not self.trim.due(target, step.time_s):
            return []
        self.trim.sent(target, step.time_s)
        message = mavlink.MAVLink_param_set_message(
            self.sysid,
            AUTOPILOT_COMPONENT_ID,
            TRIM_PARAM.encode("ascii"),
            target,
            mavlink.MAV_PARAM_TYPE_REAL32,
        )
        return [link.encode(message)]

    def on_ack(self, msg: MavMessage) -> None:
        pass

    def on_param_value(self, msg: MavMessage) -> bool:
        """A PARAM_VALUE from the autopilot; FW_AIRSPD_TRIM's are counted (with the trim
        channel on)."""
        if not self.trim_control or _param_id(msg.param_id) != TRIM_PARAM:
            return False
        self.trim.on_value(float(msg.param_value))
        return True

    def counters(self) -> dict[str, object]:
        if not self.trim_control:
            return {}
        counts = dict(sorted(self.trim.results.items()))
        return {"fw_airspd_trim": {**counts, "in_force_m_s": self.trim.in_force_m_s}}
