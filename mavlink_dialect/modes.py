"""Flight modes on the wire: PX4-style ``custom_mode`` encoding.

The simulated vehicles report ``MAV_AUTOPILOT_GENERIC`` but encode modes the
way PX4 does, because that is what MAVSDK sends to a generic autopilot:
``custom_mode = main_mode << 16 | sub_mode << 24``, and a mode change is
``MAV_CMD_DO_SET_MODE`` with param1 = ``MAV_MODE_FLAG_CUSTOM_MODE_ENABLED``,
param2 = main mode, param3 = sub mode (offboard: param2 = 6).
"""

from __future__ import annotations

import enum

from mavlink_dialect.generated import formation as mavlink


class MainMode(enum.IntEnum):
    """PX4 main modes (``PX4_CUSTOM_MAIN_MODE_*``)."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8


def custom_mode(main: MainMode, sub: int = 0) -> int:
    """HEARTBEAT ``custom_mode`` of a PX4 main mode and sub mode."""
    return (int(main) << 16) | ((sub & 0xFF) << 24)


def main_mode_of(custom: int) -> int:
    """The main mode number of a HEARTBEAT ``custom_mode``."""
    return (custom >> 16) & 0xFF


def base_mode(armed: bool, main: MainMode) -> int:
    """HEARTBEAT ``base_mode`` flags as PX4 sets them for a main mode."""
    flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    if main in (MainMode.OFFBOARD, MainMode.AUTO):
        flags |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_AUTO_ENABLED
    else:
        flags |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    if main == MainMode.POSCTL:
        flags |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    if armed:
        flags |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    return int(flags)


class PlaneMode(enum.IntEnum):
    """ArduPlane's flight modes: HEARTBEAT ``custom_mode`` is the number itself
    (ArduPlane/mode.h ``Mode::Number``); a change is ``MAV_CMD_DO_SET_MODE`` with
    param1 = ``MAV_MODE_FLAG_CUSTOM_MODE_ENABLED`` and param2 = the number, or SET_MODE."""

    MANUAL = 0
    CIRCLE = 1
    STABILIZE = 2
    TRAINING = 3
    ACRO = 4
    FBWA = 5
    FBWB = 6
    CRUISE = 7
    AUTOTUNE = 8
    AUTO = 10
    RTL = 11
    LOITER = 12
    TAKEOFF = 13
    GUIDED = 15


_PLANE_GUIDED_FLAG = (
    PlaneMode.CIRCLE,
    PlaneMode.AUTO,
    PlaneMode.RTL,
    PlaneMode.LOITER,
    PlaneMode.TAKEOFF,
    PlaneMode.GUIDED,
)


def plane_base_mode(armed: bool, mode: PlaneMode) -> int:
    """HEARTBEAT ``base_mode`` as ArduPlane sets it (GCS_MAVLink_Plane.cpp ``base_mode``,
    with the default stick mixing): custom mode and manual input always, stabilise in every
    mode but MANUAL, guided in the navigating modes; 217 armed in GUIDED."""
    flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    if mode != PlaneMode.MANUAL:
        flags |= mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    if mode in _PLANE_GUIDED_FLAG:
        flags |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    if armed:
        flags |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    return int(flags)
