"""MAVLink telemetry of one simulated vehicle, built from its true state.

Pure builders: a ``Kinematics`` snapshot (and what the autopilot knows of
itself) in, message objects of the generated dialect out. The sensors are
perfect: the plant simulates the formation's camera, not an INS.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from mavlink_dialect.codec import MavMessage
from mavlink_dialect.config_base import HomeConfig
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.geodesy import ned_to_geodetic
from mavlink_dialect.modes import PlaneMode, base_mode, custom_mode, plane_base_mode
from mavlink_dialect.setpoint import TYPE_MASK_ACCEL_ONLY, AccelSetpoint
from mavlink_dialect.telemetry import (
    attitude_fields,
    attitude_message,
    local_position_ned_message,
    time_boot_ms,
    wrap_pi,
)
from sitl_plant.flight_modes import FlightState


class Kinematics(NamedTuple):
    """One UAV's true state at one instant (paper Eq. 1 state and rates)."""

    time_s: float
    pos_ned_m: tuple[float, float, float]
    speed_m_s: float
    chi_rad: float
    gamma_rad: float
    chi_rate_rad_s: float
    gamma_rate_rad_s: float

    @property
    def time_boot_ms(self) -> int:
        return time_boot_ms(self.time_s)

    @property
    def vel_ned_m_s(self) -> tuple[float, float, float]:
        horizontal = self.speed_m_s * math.cos(self.gamma_rad)
        return (
            horizontal * math.cos(self.chi_rad),
            horizontal * math.sin(self.chi_rad),
            -self.speed_m_s * math.sin(self.gamma_rad),
        )


SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)
"""Present, enabled and healthy: PREARM_CHECK is what makes MAVSDK call it armable."""
HEALTHY = SENSORS | mavlink.MAV_SYS_STATUS_GEOFENCE
"""No geofence is present, and none is breached: healthy, as ArduPilot reports it (MAVProxy
announces a breach when a vehicle's geofence bit is not healthy)."""

BATTERY_FULL_V = 16.8
BATTERY_EMPTY_V = 14.0
BATTERY_ENDURANCE_S = 3600.0
"""The simulated battery drains linearly from full to empty over this time."""


def battery_fraction(time_s: float) -> float:
    return max(0.0, 1.0 - time_s / BATTERY_ENDURANCE_S)


def battery_voltage_v(time_s: float) -> float:
    return BATTERY_EMPTY_V + (BATTERY_FULL_V - BATTERY_EMPTY_V) * battery_fraction(time_s)


def heartbeat(
    flight: FlightState, failsafe: bool, autopilot: int = mavlink.MAV_AUTOPILOT_GENERIC
) -> MavMessage:
    """A PX4-numbered mode (``MAV_AUTOPILOT_GENERIC`` or ``_PX4``), or an ArduPlane one
    (``MAV_AUTOPILOT_ARDUPILOTMEGA``: custom_mode is the mode number)."""
    if failsafe:
        status = mavlink.MAV_STATE_CRITICAL
    elif flight.armed:
        status = mavlink.MAV_STATE_ACTIVE
    else:
        status = mavlink.MAV_STATE_STANDBY
    mode = flight.mode
    if isinstance(mode, PlaneMode):
        modes = (plane_base_mode(flight.armed, mode), int(mode))
    else:
        modes = (base_mode(flight.armed, mode), custom_mode(mode))
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_FIXED_WING, autopilot, *modes, status, 3
    )


def local_position_ned(k: Kinematics) -> MavMessage:
    return local_position_ned_message(
        k.time_boot_ms, k.pos_ned_m, k.speed_m_s, k.chi_rad, k.gamma_rad
    )


def attitude(k: Kinematics, roll_rad: float = 0.0, roll_rate_rad_s: float = 0.0) -> MavMessage:
    """ATTITUDE of the velocity frame; an emulated autopilot's bank as roll (and its rate
    added to rollspeed). Yaw and pitch stay the velocity's: the camera is roll-stabilised."""
    if roll_rad == 0.0 and roll_rate_rad_s == 0.0:
        return attitude_message(
            k.time_boot_ms, k.chi_rad, k.gamma_rad, k.chi_rate_rad_s, k.gamma_rate_rad_s
        )
    return mavlink.MAVLink_attitude_message(*attitude_with_roll(k, roll_rad, roll_rate_rad_s))


def attitude_with_roll(
    k: Kinematics, roll_rad: float, roll_rate_rad_s: float
) -> tuple[int, float, float, float, float, float, float]:
    """ATTITUDE's fields in declared order with a bank angle: roll = the bank, rollspeed =
    the velocity frame's p plus the bank's rate; pitch, yaw and the other rates unchanged."""
    fields = attitude_fields(
        k.time_boot_ms, k.chi_rad, k.gamma_rad, k.chi_rate_rad_s, k.gamma_rate_rad_s
    )
    return (fields[0], roll_rad, fields[2], fields[3], fields[4] + roll_rate_rad_s, *fields[5:])


def sys_status(k: Kinematics) -> MavMessage:
    return mavlink.MAVLink_sys_status_message(
        SENSORS,
        SENSORS,
        HEALTHY,
        100,
        round(battery_voltage_v(k.time_s) * 1000),
        -1,
        round(100 * battery_fraction(k.time_s)),
        0,
        0,
        0,
        0,
        0,
        0,
    )


def _fit(value: float, bits: int, signed: bool = True) -> int:
    """``value`` rounded and saturated to a wire integer field (a fast vehicle's cm/s)."""
    low, high = (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1) if signed else (0, 2**bits - 1)
    return int(max(low, min(high, round(value))))


def _hdg_cdeg(chi_rad: float) -> int:
    return round(math.degrees(wrap_pi(chi_rad)) % 360.0 * 100) % 36000


def global_position_int(k: Kinematics, home: HomeConfig) -> MavMessage:
    lat, lon, alt = ned_to_geodetic(k.pos_ned_m, home.lat_deg, home.lon_deg, home.alt_m)
    vn, ve, vd = k.vel_ned_m_s
    return mavlink.MAVLink_global_position_int_message(
        k.time_boot_ms,
        _fit(lat * 1e7, 32),
        _fit(lon * 1e7, 32),
        _fit(alt * 1000, 32),
        _fit(-k.pos_ned_m[2] * 1000, 32),
        _fit(vn * 100, 16),
        _fit(ve * 100, 16),
        _fit(vd * 100, 16),
        _hdg_cdeg(k.chi_rad),
    )


def gps_raw_int(k: Kinematics, home: HomeConfig) -> MavMessage:
    lat, lon, alt = ned_to_geodetic(k.pos_ned_m, home.lat_deg, home.lon_deg, home.alt_m)
    vn, ve, _ = k.vel_ned_m_s
    return mavlink.MAVLink_gps_raw_int_message(
        round(k.time_s * 1e6),
        mavlink.GPS_FIX_TYPE_3D_FIX,
        _fit(lat * 1e7, 32),
        _fit(lon * 1e7, 32),
        _fit(alt * 1000, 32),
        80,
        120,
        _fit(math.hypot(vn, ve) * 100, 16, signed=False),
        _hdg_cdeg(k.chi_rad),
        16,
    )


def vfr_hud(k: Kinematics, home: HomeConfig, throttle_pct: int) -> MavMessage:
    vn, ve, vd = k.vel_ned_m_s
    return mavlink.MAVLink_vfr_hud_message(
        k.speed_m_s,
        math.hypot(vn, ve),
        _hdg_cdeg(k.chi_rad) // 100,
        throttle_pct,
        home.alt_m - k.pos_ned_m[2],
        -vd,
    )


def extended_sys_state(in_air: bool) -> MavMessage:
    landed = mavlink.MAV_LANDED_STATE_IN_AIR if in_air else mavlink.MAV_LANDED_STATE_ON_GROUND
    return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, landed)


def battery_status(k: Kinematics) -> MavMessage:
    cell_mv = round(battery_voltage_v(k.time_s) * 1000 / 4)
    return mavlink.MAVLink_battery_status_message(
        0,
        mavlink.MAV_BATTERY_FUNCTION_ALL,
        mavlink.MAV_BATTERY_TYPE_LIPO,
        2500,
        [cell_mv] * 4 + [65535] * 6,
        -1,
        -1,
        -1,
        round(100 * battery_fraction(k.time_s)),
        round(BATTERY_ENDURANCE_S * battery_fraction(k.time_s)),
    )


def system_time(k: Kinematics, boot_unix_us: int) -> MavMessage:
    return mavlink.MAVLink_system_time_message(boot_unix_us + round(k.time_s * 1e6), k.time_boot_ms)


def home_position(k: Kinematics, home: HomeConfig) -> MavMessage:
    return mavlink.MAVLink_home_position_message(
        round(home.lat_deg * 1e7),
        round(home.lon_deg * 1e7),
        round(home.alt_m * 1000),
        0.0,
        0.0,
        0.0,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        round(k.time_s * 1e6),
    )


def position_target_local_ned(k: Kinematics, setpoint: AccelSetpoint | None) -> MavMessage:
    """The active setpoint, echoed; all zero with every dimension ignored when there is none."""
    if setpoint is None:
        frame, mask, accel = mavlink.MAV_FRAME_LOCAL_NED, 0xFFFF, (0.0, 0.0, 0.0)
    else:
        frame, mask, accel = setpoint.frame, TYPE_MASK_ACCEL_ONLY, setpoint.accel_m_s2
    return mavlink.MAVLink_position_target_local_ned_message(
        k.time_boot_ms, frame, mask, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, *accel, 0.0, 0.0
    )


def statustext(severity: int, text: str) -> MavMessage:
    return mavlink.MAVLink_statustext_message(severity, text.encode("ascii", "replace")[:50])


def command_ack(command: int, result: int, target_system: int, target_component: int) -> MavMessage:
    return mavlink.MAVLink_command_ack_message(
        command, result, 0, 0, target_system, target_component
    )
