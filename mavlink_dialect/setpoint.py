"""Acceleration setpoints: the paper's velocity-frame inputs <-> the wire.

Convention (written once, here, for both the companion and the plant):

* The paper's inputs are ``(a_x, a_y, a_z)`` of Eq. (1): ``vdot = a_x``,
  ``chidot = a_z / v``, ``gammadot = -a_y / v``. So a_x is along the velocity,
  a_z turns (positive turns right, towards east when flying north) and a_y
  pitches (positive pitches down).
* The velocity frame has unit axes, in NED,
  ``x_v = (cos g cos chi, cos g sin chi, -sin g)`` (along the velocity),
  ``y_v = (-sin chi, cos chi, 0)`` (right wing, always horizontal) and
  ``z_v = x_v cross y_v = (sin g cos chi, sin g sin chi, cos g)``.
* On the wire the setpoint is the vehicle's acceleration -- the rate of change
  of its NED velocity -- which is what an autopilot means by an acceleration
  setpoint. Differentiating ``v x_v`` with Eq. (1) gives
  ``a_ned = a_x x_v + a_z cos(g) y_v + a_y z_v``: the paper's a_z is
  ``v chidot``, and the lateral acceleration of a turn is ``v cos(g) chidot``.
* The inverse is ``a_x = a.x_v``, ``a_y = a.z_v``, ``a_z = a.y_v / cos g``. It
  is singular only in vertical flight (cos g = 0), where the course itself is
  undefined; there a_z is taken as 0.

``SET_POSITION_TARGET_LOCAL_NED`` carries it in ``MAV_FRAME_LOCAL_NED`` with
type_mask 3135 (acceleration only), as MAVSDK's ``set_acceleration_ned``
sends it. ``MAV_FRAME_BODY_NED`` means body FRD axes for accelerations (the
MAVLink definition; PX4 rotates such accelerations by the full attitude); in
this kinematic model the body frame is the velocity frame.
"""

from __future__ import annotations

import enum
import math
from typing import NamedTuple

from mavlink_dialect.codec import MavMessage
from mavlink_dialect.generated import formation as mavlink

Vec3 = tuple[float, float, float]

# type_mask bits: a set bit means "ignore this dimension".
IGNORE_X = 1
IGNORE_Y = 2
IGNORE_Z = 4
IGNORE_VX = 8
IGNORE_VY = 16
IGNORE_VZ = 32
IGNORE_AX = 64
IGNORE_AY = 128
IGNORE_AZ = 256
FORCE_SET = 512
IGNORE_YAW = 1024
IGNORE_YAW_RATE = 2048
TYPE_MASK_ACCEL_ONLY = (
    IGNORE_X
    | IGNORE_Y
    | IGNORE_Z
    | IGNORE_VX
    | IGNORE_VY
    | IGNORE_VZ
    | IGNORE_YAW
    | IGNORE_YAW_RATE
)
assert TYPE_MASK_ACCEL_ONLY == 3135

SUPPORTED_FRAMES = (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_NED)

_VERTICAL_COS = 1e-9


def velocity_frame_to_ned(
    a_x_m_s2: float, a_y_m_s2: float, a_z_m_s2: float, chi_rad: float, gamma_rad: float
) -> Vec3:
    """The paper's inputs (Eq. 1) as the vehicle's NED acceleration."""
    cc, sc = math.cos(chi_rad), math.sin(chi_rad)
    cg, sg = math.cos(gamma_rad), math.sin(gamma_rad)
    lateral = a_z_m_s2 * cg
    return (
        a_x_m_s2 * cg * cc - lateral * sc + a_y_m_s2 * sg * cc,
        a_x_m_s2 * cg * sc + lateral * cc + a_y_m_s2 * sg * sc,
        -a_x_m_s2 * sg + a_y_m_s2 * cg,
    )


def ned_to_velocity_frame(
    a_north_m_s2: float, a_east_m_s2: float, a_down_m_s2: float, chi_rad: float, gamma_rad: float
) -> Vec3:
    """A NED acceleration as the paper's inputs ``(a_x, a_y, a_z)``."""
    cc, sc = math.cos(chi_rad), math.sin(chi_rad)
    cg, sg = math.cos(gamma_rad), math.sin(gamma_rad)
    along = a_north_m_s2 * cg * cc + a_east_m_s2 * cg * sc - a_down_m_s2 * sg
    lateral = -a_north_m_s2 * sc + a_east_m_s2 * cc
    normal = a_north_m_s2 * sg * cc + a_east_m_s2 * sg * sc + a_down_m_s2 * cg
    a_z = lateral / cg if abs(cg) > _VERTICAL_COS else 0.0
    return (along, normal, a_z)


def body_to_ned(
    b_forward: float, b_right: float, b_down: float, chi_rad: float, gamma_rad: float
) -> Vec3:
    """Rotate a vector from body FRD axes (the velocity frame) to NED."""
    cc, sc = math.cos(chi_rad), math.sin(chi_rad)
    cg, sg = math.cos(gamma_rad), math.sin(gamma_rad)
    return (
        b_forward * cg * cc - b_right * sc + b_down * sg * cc,
        b_forward * cg * sc + b_right * cc + b_down * sg * sc,
        -b_forward * sg + b_down * cg,
    )


def accel_setpoint_fields(
    time_boot_ms: int, target_system: int, target_component: int, accel_ned_m_s2: Vec3
) -> tuple[int | float, ...]:
    """``SET_POSITION_TARGET_LOCAL_NED``'s fields in declared order: acceleration only,
    ``MAV_FRAME_LOCAL_NED`` (for ``MavCodec.encode_fields``)."""
    a_n, a_e, a_d = accel_ned_m_s2
    return (
        time_boot_ms,
        target_system,
        target_component,
        mavlink.MAV_FRAME_LOCAL_NED,
        TYPE_MASK_ACCEL_ONLY,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        a_n,
        a_e,
        a_d,
        0.0,
        0.0,
    )


def accel_setpoint_message(
    time_boot_ms: int, target_system: int, target_component: int, accel_ned_m_s2: Vec3
) -> MavMessage:
    """``SET_POSITION_TARGET_LOCAL_NED``: acceleration only, ``MAV_FRAME_LOCAL_NED``."""
    fields = accel_setpoint_fields(time_boot_ms, target_system, target_component, accel_ned_m_s2)
    return mavlink.MAVLink_set_position_target_local_ned_message(*fields)


class SetpointRefusal(enum.Enum):
    """Why a vehicle cannot honour a received setpoint (nothing is applied)."""

    UNSUPPORTED_MASK = "unsupported_type_mask"
    UNSUPPORTED_FRAME = "unsupported_frame"
    NOT_FINITE = "not_finite"


class AccelSetpoint(NamedTuple):
    """An acceleration setpoint as received, in its own frame."""

    time_boot_ms: int
    frame: int
    """``MAV_FRAME_LOCAL_NED`` (NED axes) or ``MAV_FRAME_BODY_NED`` (body FRD axes)."""
    accel_m_s2: Vec3

    def to_ned(self, chi_rad: float, gamma_rad: float) -> Vec3:
        """The acceleration in NED, given the vehicle's attitude."""
        if self.frame == mavlink.MAV_FRAME_BODY_NED:
            return body_to_ned(*self.accel_m_s2, chi_rad, gamma_rad)
        return self.accel_m_s2


def decode_accel_setpoint(msg: MavMessage) -> AccelSetpoint | SetpointRefusal:
    """Check a ``SET_POSITION_TARGET_LOCAL_NED`` is an acceleration-only setpoint."""
    if msg.type_mask != TYPE_MASK_ACCEL_ONLY:
        return SetpointRefusal.UNSUPPORTED_MASK
    if msg.coordinate_frame not in SUPPORTED_FRAMES:
        return SetpointRefusal.UNSUPPORTED_FRAME
    a_x, a_y, a_z = float(msg.afx), float(msg.afy), float(msg.afz)
    if not (math.isfinite(a_x) and math.isfinite(a_y) and math.isfinite(a_z)):
        return SetpointRefusal.NOT_FINITE
    return AccelSetpoint(int(msg.time_boot_ms), int(msg.coordinate_frame), (a_x, a_y, a_z))
