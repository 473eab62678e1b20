"""A vehicle's kinematic state <-> LOCAL_POSITION_NED and ATTITUDE.

This is everything a companion learns about its own vehicle, so the plant
and the companion share one definition:

* ``LOCAL_POSITION_NED``: position and the velocity
  ``v (cos g cos chi, cos g sin chi, -sin g)`` in NED.
* ``ATTITUDE``: the velocity frame as the body frame (the kinematic model has
  no angle of attack, sideslip or bank): roll 0, pitch = gamma, yaw = chi
  wrapped to (-pi, pi]; body rates of that frame, ``p = -chidot sin g``,
  ``q = gammadot``, ``r = chidot cos g``.
* Both carry ``time_boot_ms``, the vehicle's time since boot (simulation time
  in the SITL). In lockstep a companion answers with a setpoint stamped with
  the same ``time_boot_ms``.

Speed, course and flight-path angle come from the velocity vector (on a real
aircraft they differ from yaw and pitch by wind, angle of attack and
sideslip); below ``COURSE_FROM_VELOCITY_ABOVE_M_S`` the velocity has no
usable direction and ATTITUDE's yaw and pitch stand in (the paper's cases
start at v = 0). The body's yaw and pitch -- the camera's frame -- come from
ATTITUDE.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from mavlink_dialect.codec import MavMessage
from mavlink_dialect.generated import formation as mavlink


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle into (-pi, pi]."""
    wrapped = math.remainder(angle_rad, math.tau)
    return math.pi if wrapped == -math.pi else wrapped


def time_boot_ms(time_s: float) -> int:
    """A time in seconds as MAVLink's ``time_boot_ms`` (rounded, 32 bits)."""
    return round(time_s * 1000.0) & 0xFFFFFFFF


class OwnState(NamedTuple):
    """A vehicle's state as its telemetry tells it, all in NED."""

    time_boot_ms: int
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    speed_m_s: float
    chi_rad: float
    """Course (flight-path yaw), from the velocity (ATTITUDE.yaw when nearly still)."""
    gamma_rad: float
    """Flight-path angle, positive climbing, from the velocity (or ATTITUDE.pitch)."""
    body_yaw_rad: float
    """ATTITUDE.yaw: the heading of the body frame (the camera's)."""
    body_pitch_rad: float
    """ATTITUDE.pitch."""


def local_position_ned_fields(
    time_ms: int,
    pos_ned_m: tuple[float, float, float],
    speed_m_s: float,
    chi_rad: float,
    gamma_rad: float,
) -> tuple[int, float, float, float, float, float, float]:
    """LOCAL_POSITION_NED's fields in declared order (for ``MavCodec.encode_fields``)."""
    horizontal = speed_m_s * math.cos(gamma_rad)
    return (
        time_ms,
        pos_ned_m[0],
        pos_ned_m[1],
        pos_ned_m[2],
        horizontal * math.cos(chi_rad),
        horizontal * math.sin(chi_rad),
        -speed_m_s * math.sin(gamma_rad),
    )


def attitude_fields(
    time_ms: int, chi_rad: float, gamma_rad: float, chi_rate_rad_s: float, gamma_rate_rad_s: float
) -> tuple[int, float, float, float, float, float, float]:
    """ATTITUDE's fields in declared order (for ``MavCodec.encode_fields``)."""
    return (
        time_ms,
        0.0,
        gamma_rad,
        wrap_pi(chi_rad),
        -chi_rate_rad_s * math.sin(gamma_rad),
        gamma_rate_rad_s,
        chi_rate_rad_s * math.cos(gamma_rad),
    )


def local_position_ned_message(
    time_ms: int,
    pos_ned_m: tuple[float, float, float],
    speed_m_s: float,
    chi_rad: float,
    gamma_rad: float,
) -> MavMessage:
    fields = local_position_ned_fields(time_ms, pos_ned_m, speed_m_s, chi_rad, gamma_rad)
    return mavlink.MAVLink_local_position_ned_message(*fields)


def attitude_message(
    time_ms: int, chi_rad: float, gamma_rad: float, chi_rate_rad_s: float, gamma_rate_rad_s: float
) -> MavMessage:
    fields = attitude_fields(time_ms, chi_rad, gamma_rad, chi_rate_rad_s, gamma_rate_rad_s)
    return mavlink.MAVLink_attitude_message(*fields)


COURSE_FROM_VELOCITY_ABOVE_M_S = 0.05


def own_state(local_position: MavMessage, attitude: MavMessage) -> OwnState:
    """Combine one LOCAL_POSITION_NED and one ATTITUDE into a state.

    The caller pairs messages of the same ``time_boot_ms``; the state carries
    LOCAL_POSITION_NED's.
    """
    vn, ve, vd = float(local_position.vx), float(local_position.vy), float(local_position.vz)
    horizontal = math.hypot(vn, ve)
    speed = math.hypot(horizontal, vd)
    yaw, pitch = float(attitude.yaw), float(attitude.pitch)
    moving = speed > COURSE_FROM_VELOCITY_ABOVE_M_S
    return OwnState(
        time_boot_ms=int(local_position.time_boot_ms),
        pos_ned_m=(float(local_position.x), float(local_position.y), float(local_position.z)),
        vel_ned_m_s=(vn, ve, vd),
        speed_m_s=speed,
        chi_rad=math.atan2(ve, vn) if moving else yaw,
        gamma_rad=math.atan2(-vd, horizontal) if moving else pitch,
        body_yaw_rad=yaw,
        body_pitch_rad=pitch,
    )
