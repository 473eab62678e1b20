"""The ``ardupilot`` profile: ArduPlane in GUIDED, a bank angle plus speed and altitude.

ArduPlane's GUIDED mode does not fly acceleration setpoints (it reads only
the altitude of position targets), so the controller's inputs are split the
way a fixed-wing autopilot flies:

* Each step, the lateral and normal inputs as a bank angle:
  ``SET_ATTITUDE_TARGET``, ``time_boot_ms`` = the step's stamp (the step's
  answer), type_mask 198 = ATTITUDE_IGNORE 128 | THROTTLE_IGNORE 64 |
  BODY_YAW_RATE_IGNORE 4 | BODY_PITCH_RATE_IGNORE 2. ArduPlane inverts the
  mask and reads it as "roll only": its TECS keeps pitch and throttle. ``q``
  = the quaternion (w, x, y, z) of roll phi, the vehicle's current pitch and
  yaw (only roll is read), body rates 0, thrust 0. With the load factor n,
  ``a_lat = g n sin(phi)`` and ``v gammadot = g (n cos(phi) - cos(gamma))``,
  so ``phi = atan2(a_lat, g cos(gamma) + v gammadot)``; in this project's
  convention (``mavlink_dialect/setpoint.py``) ``a_lat = a_z cos(gamma)`` and
  ``v gammadot = -a_y``. phi is clamped to ``ardupilot.roll_limit_deg``.
  ArduPlane: ArduPlane/GCS_MAVLink_Plane.cpp ``handle_set_attitude_target``
  (GUIDED only: ``guided_state.forced_rpy_cd.x`` from ``q.get_euler_roll()``)
  and ArduPlane/mode_guided.cpp (a forced roll older than 3 s expires back
  to the guided waypoint; it takes priority over GUIDED_CHANGE_HEADING,
  which is therefore never sent).
* The speed: ``MAV_CMD_GUIDED_CHANGE_SPEED`` (43000, ardupilotmega.xml,
  since moved to common.xml) as ``COMMAND_INT``: param1 = 0 (airspeed),
  param2 = target m/s = v + a_x * ``ardupilot.speed_horizon_s`` (a
  first-order speed loop of that time constant then gives a_x), clamped to
  ``[max(v_min, airspeed_min), airspeed_max]`` (ArduPlane answers FAILED
  outside AIRSPEED_MIN..MAX), param3 = 0 (as fast as it can).
* The height: ``MAV_CMD_GUIDED_CHANGE_ALTITUDE`` (43001) as ``COMMAND_INT``,
  frame ``MAV_FRAME_GLOBAL`` (AMSL: ArduPlane denies z = 0 and z = -1, and a
  relative altitude of exactly 0 happens at home's level), z = home.alt_m +
  the target height above home, param3 = 0. ArduPlane reads param3 = 0 as
  1000 m/s, a step of its target; a non-zero rate makes it slew its interim
  target from around the *current* altitude (mode_guided.cpp
  ``update_target_altitude``), which barely climbs (measured: +2.2 m of a
  +20 m command in 20 s, ``../shared/AUTOPILOTS.md``). Target height = the
  height of the desired position (follower: estimated reference + offset;
  leader: the path point) + its climb rate * ``ardupilot.altitude_lead_s``.
  Both: ArduPlane/GCS_MAVLink_Plane.cpp
  ``handle_command_int_guided_slew_commands`` (FAILED when not in GUIDED),
  ArduPlane/mode_guided.cpp ``handle_change_airspeed``.

Each command goes only when its target moved by more than its deadband and
at most every ``command_period_s`` (<= 10 Hz, ArduPlane's navigation rate),
and only while the HEARTBEAT shows GUIDED (entering GUIDED sends both
again). Each is answered by a COMMAND_ACK, counted per command and result;
one unanswered for ``ACK_TIMEOUT_S`` is counted ``unacknowledged`` and sent
again, as is one that FAILED (e.g. GUIDED not yet entered); a DENIED target
is not repeated until it changes. While no reference is seen or it is lost:
speed target = the cruise speed, height = held where it was when the
reference went.

Engages GUIDED: ``MAV_CMD_DO_SET_MODE`` param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
(1), param2 = 15; done when acknowledged or when a HEARTBEAT from an
ArduPilot (``MAV_AUTOPILOT_ARDUPILOTMEGA``) shows custom_mode 15.
"""

from __future__ import annotations

import math
from collections import deque

from companion.config import CompanionConfig
from companion.engagement import ModeTarget
from companion.outputs import OutputStep
from companion.outputs.pacing import PacedTarget
from mavlink_dialect.codec import MavCodec, MavMessage
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.modes import PlaneMode
from mavlink_dialect.ports import AUTOPILOT_COMPONENT_ID

G_M_S2 = 9.80665
MSG_ID_SET_ATTITUDE_TARGET = mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
TYPE_MASK_ROLL_ONLY = (
    mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
    | mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
    | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
    | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
)
assert TYPE_MASK_ROLL_ONLY == 198
MAV_CMD_GUIDED_CHANGE_SPEED = 43000
"""ardupilotmega.xml (now also common.xml), ArduPlane >= 4.1."""
MAV_CMD_GUIDED_CHANGE_ALTITUDE = 43001
"""ardupilotmega.xml (now also common.xml), ArduPlane >= 4.1."""
assert mavlink.MAV_CMD_GUIDED_CHANGE_SPEED == MAV_CMD_GUIDED_CHANGE_SPEED
assert mavlink.MAV_CMD_GUIDED_CHANGE_ALTITUDE == MAV_CMD_GUIDED_CHANGE_ALTITUDE
SPEED_TYPE_AIRSPEED = 0
ACK_TIMEOUT_S = 1.0
"""A command not acknowledged within this (vehicle time) is counted and sent again."""


def _guided(heartbeat: MavMessage) -> bool:
    return (
        heartbeat.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        and int(heartbeat.custom_mode) == PlaneMode.GUIDED
    )


PLANE_GUIDED = ModeTarget(
    "GUIDED",
    (float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(PlaneMode.GUIDED), 0.0),
    _guided,
    (int(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA),),
)


MIN_LIFT_M_S2 = 0.1 * G_M_S2
"""The vertical part of the load the bank formula divides by is kept at least this: a
push-over (a_y >= g cos(gamma), a load factor at or below zero) has no coordinated bank,
and atan2 would give +-180 deg, clamped to a full bank on the sign of a tiny a_z."""


def bank_angle_rad(a_y_m_s2: float, a_z_m_s2: float, gamma_rad: float, limit_rad: float) -> float:
    """The bank angle that gives the paper's (a_y, a_z) in a coordinated turn, clamped."""
    cos_gamma = math.cos(gamma_rad)
    lift = max(MIN_LIFT_M_S2, G_M_S2 * cos_gamma - a_y_m_s2)
    phi = math.atan2(a_z_m_s2 * cos_gamma, lift)
    return max(-limit_rad, min(limit_rad, phi))


def quaternion_from_euler(
    roll_rad: float, pitch_rad: float, yaw_rad: float
) -> tuple[float, float, float, float]:
    """(w, x, y, z) of the ZYX (yaw, pitch, roll) Euler angles, as MAVLink's ``q``."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def _result_name(result: int) -> str:
    entry = mavlink.enums["MAV_RESULT"].get(result)
    name = entry.name if entry is not None else f"MAV_RESULT_{result}"
    return name.removeprefix("MAV_RESULT_").lower()


class CommandChannel(PacedTarget):
    """One GUIDED_CHANGE_* command: when to send it again and how it was answered."""

    def __init__(self, command: int, deadband: float, period_s: float) -> None:
        super().__init__(deadband, period_s)
        self.command = command
        self.unanswered_s: deque[float] = deque()
        """Send times of the commands still waiting for their COMMAND_ACK, oldest first."""

    def sent(self, value: float, now_s: float) -> None:
        super().sent(value, now_s)
        self.unanswered_s.append(now_s)

    def expire(self, now_s: float) -> None:
        while self.unanswered_s and now_s - self.unanswered_s[0] > ACK_TIMEOUT_S:
            self.unanswered_s.popleft()
            self.results["unacknowledged"] += 1
            self.last_value = None

    def on_ack(self, result: int) -> None:
        if self.unanswered_s:
            self.unanswered_s.popleft()
        self.results[_result_name(result)] += 1
        if result not in (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED):
            self.last_value = None  # FAILED (not GUIDED yet), busy...: the next one goes


class ArduPlaneOutput:
    name = "ardupilot"
    mode = PLANE_GUIDED

    def __init__(self, config: CompanionConfig) -> None:
        self.sysid = config.sysid
        out = config.ardupilot
        limits = config.limits
        self.roll_limit_rad = math.radians(out.roll_limit_deg)
        self.speed_horizon_s = out.speed_horizon_s
        self.altitude_lead_s = out.altitude_lead_s
        self.cruise_speed_m_s = limits.cruise_speed_m_s
        self.speed_min_m_s = max(limits.v_min_m_s, out.airspeed_min_m_s or 0.0)
        self.speed_max_m_s = math.inf if out.airspeed_max_m_s is None else out.airspeed_max_m_s
        self.home_alt_m = config.home.alt_m
        self.speed = CommandChannel(
            MAV_CMD_GUIDED_CHANGE_SPEED, out.speed_deadband_m_s, out.command_period_s
        )
        self.altitude = CommandChannel(
            MAV_CMD_GUIDED_CHANGE_ALTITUDE, out.altitude_deadband_m, out.command_period_s
        )
        self._held_height_m: float | None = None
        self._was_in_mode = False
        self.attitude_targets_sent = 0

    def bank_angle_rad(self, step: OutputStep) -> float:
        _, a_y, a_z = step.accel_cmd_m_s2
        return bank_angle_rad(a_y, a_z, step.own.gamma_rad, self.roll_limit_rad)

    def speed_target_m_s(self, step: OutputStep) -> float:
        if step.desired_pos_ned_m is None:
            target = self.cruise_speed_m_s
        else:
            target = step.own.speed_m_s + step.accel_cmd_m_s2[0] * self.speed_horizon_s
        return max(self.speed_min_m_s, min(self.speed_max_m_s, target))

    def height_target_m(self, step: OutputStep) -> float:
        """Above home (NED's origin), m."""
        pos, vel = step.desired_pos_ned_m, step.desired_vel_ned_m_s
        if pos is None or vel is None:
            if self._held_height_m is None:
                self._held_height_m = -step.own.pos_ned_m[2]
            return self._held_height_m
        self._held_height_m = None
        return -pos[2] - vel[2] * self.altitude_lead_s

    def step_frames(self, step: OutputStep, link: MavCodec) -> list[bytes]:
        own = step.own
        q = quaternion_from_euler(self.bank_angle_rad(step), own.body_pitch_rad, own.body_yaw_rad)
        frames = [
            link.encode_fields(
                MSG_ID_SET_ATTITUDE_TARGET,
                step.stamp_ms,
                self.sysid,
                AUTOPILOT_COMPONENT_ID,
                TYPE_MASK_ROLL_ONLY,
                q,
                0.0,
                0.0,
                0.0,
                0.0,
            )
        ]
        self.attitude_targets_sent += 1
        speed = self.speed_target_m_s(step)
        height = self.height_target_m(step)
        if step.in_mode and not self._was_in_mode:
            self.speed.last_value = self.altitude.last_value = None
        self._was_in_mode = step.in_mode
        now = step.time_s
        self.speed.expire(now)
        self.altitude.expire(now)
        if not step.in_mode:
            return frames
        if self.speed.due(speed, now):
            self.speed.sent(speed, now)
            command = self._command(self.speed.command, SPEED_TYPE_AIRSPEED, speed)
            frames.append(link.encode(command))
        altitude_amsl_m = self.home_alt_m + height
        if self.altitude.due(height, now):
            self.altitude.sent(height, now)
            frames.append(
                link.encode(self._command(self.altitude.command, 0.0, 0.0, altitude_amsl_m))
            )
        return frames

    def _command(self, command: int, param1: float, param2: float, z: float = 0.0) -> MavMessage:
        return mavlink.MAVLink_command_int_message(
            self.sysid,
            AUTOPILOT_COMPONENT_ID,
            mavlink.MAV_FRAME_GLOBAL,
            command,
            0,
            0,
            param1,
            param2,
            0.0,
            0.0,
            0,
            0,
            z,
        )

    def on_ack(self, msg: MavMessage) -> None:
        for channel in (self.speed, self.altitude):
            if int(msg.command) == channel.command:
                channel.on_ack(int(msg.result))

    def on_param_value(self, msg: MavMessage) -> bool:
        return False

    def counters(self) -> dict[str, object]:
        return {
            "attitude_targets_sent": self.attitude_targets_sent,
            "guided_change_speed": dict(sorted(self.speed.results.items())),
            "guided_change_altitude": dict(sorted(self.altitude.results.items())),
        }
