"""The emulated PX4 fixed-wing in offboard: what it takes from a companion, and its inner loop.

Modes, arming and the offboard-loss failsafe (COM_OF_LOSS_T) are the ones of
``sitl_plant/flight_modes.py`` (PX4's numbering). What differs from the
generic vehicle, as PX4 main does it (src/modules/mavlink/mavlink_receiver.cpp,
src/modules/fw_mode_manager/FixedWingModeManager.cpp; ``../shared/AUTOPILOTS.md``):

* SET_POSITION_TARGET_LOCAL_NED in ``MAV_FRAME_LOCAL_NED`` or
  ``MAV_FRAME_BODY_NED`` (velocity and acceleration rotated from the heading to
  NED; the position taken as local NED); any other frame is refused
  ("unsupported frame", counted) and changes nothing. A fixed-wing needs a
  position (type_mask bits 1, 2 and 4 clear): with it and a horizontal velocity
  the vehicle follows the path through the position along the velocity's
  horizontal direction (NPFG ``navigatePathTangent``) with the curvature of the
  acceleration's part normal to the velocity, ``a_n = a - (a.v^) v^``,
  ``kappa = (v^ x a_n) / |v|^2`` (positive right); with a position alone it
  flies straight at it. Its height target is the setpoint's -z. The velocity's
  magnitude is never a speed: offboard sets the cruising speed to NaN and TECS
  holds the trim airspeed -- FW_AIRSPD_TRIM within FW_AIRSPD_MIN..MAX, the
  parameters' value in force (``sitl_plant/parameters.py``; it starts at the
  vehicle's ``cruise_speed_m_s``). A PARAM_SET of FW_AIRSPD_TRIM is read at
  once, as PX4's FwLateralLongitudinalControl reads it on the next
  ``parameter_update``, and the airspeed setpoint moves to the new trim at
  ``ASPD_SP_SLEW_RATE`` = 1 m/s^2 (``adapt_airspeed_setpoint``; PX4 starts
  that slew from the measured airspeed, here from the first trim). A velocity-only or
  acceleration-only setpoint gives no guidance (ignored, by cause; it still
  keeps the offboard stream alive, as PX4's offboard signal is any setpoint) and
  the vehicle flies level at trim on its course. type_mask 3072 (yaw and yaw
  rate ignored) is the whole setpoint.
* MAV_CMD_DO_CHANGE_SPEED is ACCEPTED and not applied (counted): offboard path
  following flies at trim whatever it is asked.
* SET_ATTITUDE_TARGET is not emulated (ignored, counted).
* Inner loop (``sitl_plant.inner_loop``): the lateral law with the
  ``path_period_s`` and ``path_damping`` gains gives a lateral acceleration,
  bank ``atan(a_lat / g)`` within FW_R_LIM, a first-order roll lag
  (``roll_time_constant_s``) and the coordinated turn ``a_z = g tan(phi)``;
  TECS as the ArduPlane emulation's. Out of offboard, or with no position
  setpoint: level flight at trim on the current course.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

from mavlink_dialect.codec import MavMessage
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.setpoint import (
    IGNORE_AX,
    IGNORE_AY,
    IGNORE_VX,
    IGNORE_VY,
    IGNORE_X,
    IGNORE_Y,
    IGNORE_Z,
)
from sitl_plant import inner_loop
from sitl_plant.config import Px4Emulation
from sitl_plant.inner_loop import Bank, Longitudinal, Path
from sitl_plant.telemetry_messages import Kinematics

TYPE_MASK_PATH = 3072
"""Position, velocity and acceleration; yaw and yaw rate ignored (the px4 profile's)."""
FRAMES = (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_NED)
POSITION_BITS = IGNORE_X | IGNORE_Y | IGNORE_Z
VELOCITY_BITS = IGNORE_VX | IGNORE_VY
ACCEL_BITS = IGNORE_AX | IGNORE_AY
COURSE_FROM_SPEED_ABOVE_M_S = 1e-3
"""A setpoint velocity slower than this horizontally has no direction."""
AIRSPEED_SETPOINT_SLEW_M_S2 = 1.0
"""PX4's ASPD_SP_SLEW_RATE (FwLateralLongitudinalControl.cpp): the airspeed setpoint's
rate limit."""


@dataclass(frozen=True, slots=True)
class PathSetpoint:
    """What a position setpoint asks of a fixed-wing, in NED."""

    time_boot_ms: int
    pos_ned_m: tuple[float, float, float]
    course_rad: float | None
    """The path's course; None: fly straight at the position."""
    curvature_1_m: float


def _to_ned(frame: int, north: float, east: float, heading_rad: float) -> tuple[float, float]:
    if frame != mavlink.MAV_FRAME_BODY_NED:
        return north, east
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    return c * north - s * east, s * north + c * east


def decode(msg: MavMessage, heading_rad: float) -> PathSetpoint | str:
    """A SET_POSITION_TARGET_LOCAL_NED as a path, or why it gives none (a counter key)."""
    frame = int(msg.coordinate_frame)
    if frame not in FRAMES:
        return "unsupported_frame"
    mask = int(msg.type_mask)
    if mask & POSITION_BITS:
        if not mask & VELOCITY_BITS:
            return "velocity_only"
        if not mask & ACCEL_BITS:
            return "acceleration_only"
        return "no_position"
    pos = (float(msg.x), float(msg.y), float(msg.z))
    vel = (float(msg.vx), float(msg.vy)) if not mask & VELOCITY_BITS else (0.0, 0.0)
    acc = (float(msg.afx), float(msg.afy)) if not mask & ACCEL_BITS else (0.0, 0.0)
    if not all(math.isfinite(c) for c in (*pos, *vel, *acc)):
        return "not_finite"
    vn, ve = _to_ned(frame, *vel, heading_rad)
    an, ae = _to_ned(frame, *acc, heading_rad)
    speed = math.hypot(vn, ve)
    if speed < COURSE_FROM_SPEED_ABOVE_M_S:
        return PathSetpoint(int(msg.time_boot_ms), pos, None, 0.0)
    un, ue = vn / speed, ve / speed
    along = an * un + ae * ue
    normal_n, normal_e = an - along * un, ae - along * ue
    curvature = (un * normal_e - ue * normal_n) / (speed * speed)
    return PathSetpoint(int(msg.time_boot_ms), pos, math.atan2(ve, vn), curvature)


class Px4FixedWing:
    """The PX4-specific state of one vehicle (the ``Vehicle`` holds the rest)."""

    def __init__(self, emulation: Px4Emulation, dt_s: float, ignored: Counter[str]) -> None:
        self.emu = emulation
        self.dt_s = dt_s
        self.ignored = ignored
        self.tecs: Longitudinal = emulation
        self.roll_limit_deg = emulation.roll_limit_deg
        self.bank = Bank()
        self.setpoint: PathSetpoint | None = None
        self.airspeed_setpoint_m_s: float | None = None
        """TECS's airspeed target: the trim, slewed (None until the first step)."""

    def position_target(self, msg: MavMessage, heading_rad: float) -> str | None:
        """Take a setpoint; None if accepted, else the refusal (``unsupported_frame``,
        ``not_finite``: nothing changes) or why it gives no guidance (the path is dropped)."""
        decoded = decode(msg, heading_rad)
        if isinstance(decoded, PathSetpoint):
            self.setpoint = decoded
            return None
        if decoded not in ("unsupported_frame", "not_finite"):
            self.setpoint = None
            self.ignored[f"set_position_target_local_ned:{decoded}"] += 1
        return decoded

    def wanted_accel(
        self, k: Kinematics, offboard: bool, trim_m_s: float, v_min_m_s: float
    ) -> inner_loop.Accel:
        """The paper's inputs asked for over the next step (before Eq. 2); moves the bank."""
        guard = max(k.speed_m_s, v_min_m_s)
        dt = self.dt_s
        a_x = inner_loop.speed_accel(k.speed_m_s, self._slew_airspeed(trim_m_s), self.tecs, dt)
        a_z = inner_loop.turn_accel(self.bank.roll_rad)
        setpoint = self.setpoint if offboard else None
        if setpoint is None:
            target = 0.0
            a_y = inner_loop.pitch_accel(
                k.gamma_rad, 0.0, guard, self.tecs.pitch_time_constant_s, dt
            )
        else:
            pos = (k.pos_ned_m[0], k.pos_ned_m[1])
            point = (setpoint.pos_ned_m[0], setpoint.pos_ned_m[1])
            course = setpoint.course_rad
            if course is None:
                course = math.atan2(point[1] - pos[1], point[0] - pos[0])
            path = Path(point, course, setpoint.curvature_1_m)
            gains = inner_loop.lateral_gains(self.emu.path_period_s, self.emu.path_damping, guard)
            a_lat = inner_loop.path_lateral_accel(path, pos, k.chi_rad, guard, gains)
            target = inner_loop.bank_for_lateral_accel(a_lat, math.radians(self.roll_limit_deg))
            a_y = inner_loop.height_accel(
                -setpoint.pos_ned_m[2], -k.pos_ned_m[2], k.gamma_rad, guard, self.tecs, dt
            )
        self.bank = inner_loop.bank_step(self.bank, target, self.emu.roll_time_constant_s, dt)
        return (a_x, a_y, a_z)

    def _slew_airspeed(self, trim_m_s: float) -> float:
        previous = self.airspeed_setpoint_m_s
        if previous is None:
            self.airspeed_setpoint_m_s = trim_m_s
            return trim_m_s
        step = AIRSPEED_SETPOINT_SLEW_M_S2 * self.dt_s
        self.airspeed_setpoint_m_s = min(max(trim_m_s, previous - step), previous + step)
        return self.airspeed_setpoint_m_s
