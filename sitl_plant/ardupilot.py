"""The emulated ArduPlane: its modes, what it takes from a companion, and its inner loop.

What it does, as ArduPlane does it (ArduPilot master, mid-2025:
ArduPlane/GCS_MAVLink_Plane.cpp, mode_guided.cpp, Attitude.cpp, mode.cpp;
``../shared/AUTOPILOTS.md``), in this kinematic world (Eq. 1, no wind, no
angle of attack: heading = course, pitch = flight-path angle):

* Modes (``MODES``, HEARTBEAT ``custom_mode`` = the number,
  ``mavlink_dialect.modes.plane_base_mode``). ``MAV_CMD_DO_SET_MODE`` with
  ``MAV_MODE_FLAG_CUSTOM_MODE_ENABLED`` in param1 and the number in param2, or
  the SET_MODE message (its COMMAND_ACK says command 11): ACCEPTED, FAILED for
  a number it has not (TAKEOFF is not emulated either), DENIED without the
  custom-mode flag. What each mode flies here:

  - MANUAL, STABILIZE, TRAINING, ACRO, FBWA, FBWB, CRUISE, AUTOTUNE: level
    flight (bank and flight-path angle to 0) at the cruise speed on the
    current course;
  - LOITER, CIRCLE, AUTO (no mission): a clockwise circle of
    ``loiter_radius_m`` (WP_LOITER_RAD) about where the mode was entered, at
    the cruise speed and the height it was entered at;
  - RTL: the same circle about home;
  - GUIDED: the guided waypoint -- that circle about where GUIDED was entered
    or the last DO_REPOSITION, at its altitude (moved by the altitude
    commands and setpoints), at the airspeed target
    (cruise at entry); what the companion forces overrides it.

  Entering any mode clears the forced axes, the heading and the altitude slew,
  and the airspeed target goes back to the cruise speed (mode.cpp
  ``Mode::enter``); asking for the mode it is in changes nothing. Boot: the
  scenario's ``posctl`` is FBWA, ``offboard`` is GUIDED.
* SET_ATTITUDE_TARGET, GUIDED only (elsewhere ignored and counted). The
  type_mask is inverted (``mask ^ 0xFF``); ``attitude_mask = inverted &
  0b10000111``; roll is forced if ``attitude_mask & 0b10000001`` or
  ``attitude_mask == 0b10000000``, pitch with ``0b10000010``, yaw with
  ``0b10000100`` -- so 198 forces roll, 196 roll and pitch, and any mask with
  ATTITUDE_IGNORE (128) clear forces all three. Yaw goes to the rudder: here
  it is ignored (counted). Thrust is forced when THROTTLE_IGNORE (64) is clear
  and TRIM_THROTTLE > 1 (else ignored, counted); a forced throttle replaces the
  TECS speed loop with the speed it would settle at, ``cruise * throttle /
  TRIM_THROTTLE`` (a crude stand-in: this world has no thrust). Each forced
  axis expires ``ATTITUDE_TARGET_TIMEOUT_S`` after its last message (counted)
  and the guided waypoint takes over again.
* SET_POSITION_TARGET_LOCAL_NED: GUIDED only, ``MAV_FRAME_LOCAL_OFFSET_NED``
  only, and only z: the guided waypoint's altitude changes by -z ("Change alt
  to"); the type_mask is not read. Anything else is ignored, counted by cause:
  an acceleration-only setpoint (3135, LOCAL_NED) does nothing here.
* MAV_CMD_DO_REPOSITION (COMMAND_INT only) moves the guided waypoint: the
  loiter's centre, altitude, radius (param3 > 0) and direction (param4 non-zero
  counter-clockwise); param2 bit 0 switches to GUIDED, else it FAILED outside.
* MAV_CMD_GUIDED_CHANGE_SPEED / _ALTITUDE / _HEADING (ardupilotmega.xml
  43000-43002) in COMMAND_INT, and in COMMAND_LONG through ArduPilot's
  long-to-int conversion (frame GLOBAL_RELATIVE_ALT, z = param7). FAILED
  outside GUIDED. SPEED: param1 must be 0 (airspeed, else DENIED), param2
  within AIRSPEED_MIN..MAX (else FAILED), param3 the ramp in m/s^2 (0: at
  once). ALTITUDE: z is the absolute target in the frame given (GLOBAL = AMSL,
  GLOBAL_RELATIVE_ALT = above home; other frames and z = 0 or -1 DENIED; the
  same target again changes nothing), param3 the rate (0: 1000 m/s). The slew
  is ArduPlane's (mode_guided.cpp ``update_target_altitude``): every 0.1 s
  (``NAV_PHASE_S``) the altitude TECS holds is the target constrained to the
  *current* altitude +- rate * the time since the last command or update, so it
  leads the aircraft by at most rate * 0.1 s -- a slow climb (on a real SITL,
  +2.2 m in 20 s at 3 m/s). HEADING: param2 in [0, 360) (else
  DENIED, checked first), param1 0 course / 1 heading (the same here, no wind)
  / 2 cancel / else DENIED, param3 the lateral-acceleration limit
  (``max(param3, 0.05)`` m/s^2 bounds the bank). A forced roll takes priority.
* Inner loop (``sitl_plant.inner_loop``): the bank follows the forced roll, or
  the heading or loiter controller's bank, through a first-order lag
  (``roll_time_constant_s``), clamped to ROLL_LIMIT_DEG, and turns
  coordinated (``a_z = g tan(phi)``, the bank at the start of the step). TECS:
  the speed lags to the airspeed target, the climb rate is the height error
  over ``height_time_constant_s`` within TECS_CLMB_MAX / TECS_SINK_MAX, and
  the flight-path angle lags (``pitch_time_constant_s``) to ``asin(climb / V)``
  -- or to the forced pitch, within PTCH_LIM_MIN/MAX. The vehicle then clips
  the result to Eq. (2). The bank is reported as ATTITUDE.roll; the camera
  stays in the velocity frame (roll-stabilised).
"""

from __future__ import annotations

import enum
import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

from mavlink_dialect.codec import MavMessage
from mavlink_dialect.config_base import HomeConfig
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.geodesy import geodetic_to_ned
from mavlink_dialect.modes import PlaneMode
from sitl_plant import inner_loop
from sitl_plant.config import ArduPlaneEmulation
from sitl_plant.inner_loop import Bank, Longitudinal
from sitl_plant.telemetry_messages import Kinematics

MAV_CMD_GUIDED_CHANGE_SPEED = int(mavlink.MAV_CMD_GUIDED_CHANGE_SPEED)
"""43000: ardupilotmega.xml first, common.xml now (so the generated dialect has it)."""
MAV_CMD_GUIDED_CHANGE_ALTITUDE = int(mavlink.MAV_CMD_GUIDED_CHANGE_ALTITUDE)
"""43001."""
MAV_CMD_GUIDED_CHANGE_HEADING = int(mavlink.MAV_CMD_GUIDED_CHANGE_HEADING)
"""43002."""
GUIDED_COMMANDS = (
    MAV_CMD_GUIDED_CHANGE_SPEED,
    MAV_CMD_GUIDED_CHANGE_ALTITUDE,
    MAV_CMD_GUIDED_CHANGE_HEADING,
)
ATTITUDE_TARGET_TIMEOUT_S = 3.0
"""A forced roll, pitch or throttle lasts this long after its last SET_ATTITUDE_TARGET."""
NAV_PERIOD_S = 0.1
"""ArduPlane's navigation loop (10 Hz) runs the altitude slew."""
NAV_PHASE_S = 0.05
"""The emulated navigation loop runs at ``NAV_PHASE_S + n * NAV_PERIOD_S``: half a period
off the 0.1 s grid, so that commands sent on that grid (a lockstep companion's at 10 Hz)
meet it 50 ms later -- the average of a real, unsynchronised companion -- never at once
(which would slew by nothing)."""
ALTITUDE_RATE_UNLIMITED_M_S = 1000.0
"""GUIDED_CHANGE_ALTITUDE param3 = 0."""
HEADING_ACCEL_MIN_M_S2 = 0.05
"""GUIDED_CHANGE_HEADING's lateral-acceleration limit is at least this."""

IGNORE_ROLL_RATE = 1
IGNORE_PITCH_RATE = 2
IGNORE_YAW_RATE = 4
IGNORE_THROTTLE = 64
IGNORE_ATTITUDE = 128

ACCEPTED = int(mavlink.MAV_RESULT_ACCEPTED)
DENIED = int(mavlink.MAV_RESULT_DENIED)
FAILED = int(mavlink.MAV_RESULT_FAILED)

RELATIVE_FRAMES = (
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
)
AMSL_FRAMES = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT)
"""GUIDED_CHANGE_ALTITUDE's frames (ArduPlane's ``mavlink_coordinate_frame_to_location_alt_
frame``); the terrain is flat at home's altitude here, so above terrain is above home."""
REPOSITION_RELATIVE_FRAMES = (
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
)
REPOSITION_AMSL_FRAMES = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT)
"""DO_REPOSITION's frames (no terrain here)."""


class Flies(enum.Enum):
    """What a mode flies in this kinematic world."""

    LEVEL = "level"
    CIRCLE_HERE = "circle_here"
    CIRCLE_HOME = "circle_home"
    GUIDED = "guided"


MODES: dict[PlaneMode, Flies] = {
    PlaneMode.MANUAL: Flies.LEVEL,
    PlaneMode.CIRCLE: Flies.CIRCLE_HERE,
    PlaneMode.STABILIZE: Flies.LEVEL,
    PlaneMode.TRAINING: Flies.LEVEL,
    PlaneMode.ACRO: Flies.LEVEL,
    PlaneMode.FBWA: Flies.LEVEL,
    PlaneMode.FBWB: Flies.LEVEL,
    PlaneMode.CRUISE: Flies.LEVEL,
    PlaneMode.AUTOTUNE: Flies.LEVEL,
    PlaneMode.AUTO: Flies.CIRCLE_HERE,
    PlaneMode.RTL: Flies.CIRCLE_HOME,
    PlaneMode.LOITER: Flies.CIRCLE_HERE,
    PlaneMode.GUIDED: Flies.GUIDED,
}
"""Every mode the emulation can be put in, and what it flies there."""
BOOT_MODE = {"posctl": PlaneMode.FBWA, "offboard": PlaneMode.GUIDED}


@dataclass(frozen=True, slots=True)
class Euler:
    roll_rad: float
    pitch_rad: float
    yaw_rad: float


def euler_of(q: tuple[float, float, float, float]) -> Euler:
    """Roll, pitch, yaw (ZYX) of a unit quaternion ``(w, x, y, z)`` (normalised here)."""
    norm = math.sqrt(sum(c * c for c in q))
    w, x, y, z = (c / norm for c in q)
    return Euler(
        math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)),
        math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x)))),
        math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)),
    )


@dataclass(frozen=True, slots=True)
class ForcedAxes:
    """Which axes a SET_ATTITUDE_TARGET type_mask forces (GCS_MAVLink_Plane.cpp)."""

    roll: bool
    pitch: bool
    yaw: bool
    throttle: bool


def forced_axes(type_mask: int) -> ForcedAxes:
    """ArduPlane also forces an axis when ``attitude_mask == 0b10000000``; every test mask
    has that bit already, so that case needs no test of its own."""
    inverted = (type_mask ^ 0xFF) & 0xFF
    attitude = inverted & 0b10000111
    return ForcedAxes(
        roll=bool(attitude & 0b10000001),
        pitch=bool(attitude & 0b10000010),
        yaw=bool(attitude & 0b10000100),
        throttle=bool(inverted & IGNORE_THROTTLE),
    )


@dataclass(slots=True)
class Forced:
    value: float
    """Radians for roll and pitch, percent for throttle."""
    time_s: float


@dataclass(frozen=True, slots=True)
class HeadingHold:
    course_rad: float
    bank_limit_rad: float


class ArduPlane:
    """The ArduPlane-specific state of one vehicle (the ``Vehicle`` holds the rest)."""

    def __init__(
        self,
        emulation: ArduPlaneEmulation,
        home: HomeConfig,
        dt_s: float,
        ignored: Counter[str],
        expiries: Counter[str],
        say: Callable[[str], None],
    ) -> None:
        self.emu = emulation
        self.home = home
        self.dt_s = dt_s
        self.ignored = ignored
        self.expiries = expiries
        self.say = say
        self.tecs: Longitudinal = emulation
        self.trim_throttle_pct = emulation.trim_throttle_pct
        self.roll_limit_deg = emulation.roll_limit_deg
        self.airspeed_min_m_s = emulation.airspeed_min_m_s
        self.airspeed_max_m_s = emulation.airspeed_max_m_s
        self.bank = Bank()
        self.mode = PlaneMode.FBWA
        self._reset((0.0, 0.0), 0.0, 0.0, 0.0)

    # -- modes ----------------------------------------------------------------

    def _reset(
        self, center_ne_m: tuple[float, float], height_m: float, cruise_m_s: float, now_s: float
    ) -> None:
        self.center_ne_m = center_ne_m
        self.loiter_radius_m = self.emu.loiter_radius_m
        self.loiter_clockwise = True
        self.height_target_m = height_m
        """Above home: the guided waypoint's (or the loiter's) altitude."""
        self.airspeed_target_m_s = cruise_m_s
        self.airspeed_final_m_s = cruise_m_s
        self.airspeed_ramp_m_s2 = 0.0
        self.altitude_final_m: float | None = None
        self.altitude_rate_m_s = 0.0
        self.altitude_update_s = now_s
        self.nav_tick = math.floor((now_s - NAV_PHASE_S) / NAV_PERIOD_S + 1e-9)
        self.heading: HeadingHold | None = None
        self.forced: dict[str, Forced] = {}

    def enter(self, mode: PlaneMode, k: Kinematics, cruise_m_s: float) -> None:
        """Enter ``mode`` (one of ``MODES``) at the state ``k``."""
        self.mode = mode
        here = (k.pos_ned_m[0], k.pos_ned_m[1])
        center = (0.0, 0.0) if MODES[mode] is Flies.CIRCLE_HOME else here
        self._reset(center, -k.pos_ned_m[2], cruise_m_s, k.time_s)

    def set_mode(self, base_mode: int, number: int, k: Kinematics, cruise_m_s: float) -> int:
        """DO_SET_MODE / SET_MODE (GCS_Common.cpp ``_set_mode_common``); the mode it is in
        already is accepted and not entered again (Plane::set_mode)."""
        if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return DENIED
        if number not in MODES:
            return FAILED
        if number != self.mode:
            self.enter(PlaneMode(number), k, cruise_m_s)
        return ACCEPTED

    @property
    def guided(self) -> bool:
        return self.mode is PlaneMode.GUIDED

    # -- messages from a companion ---------------------------------------------

    def attitude_target(self, msg: MavMessage, now_s: float) -> bool:
        """SET_ATTITUDE_TARGET; True if any axis was forced."""
        if not self.guided:
            self.ignored["set_attitude_target:not_guided"] += 1
            return False
        q = (float(msg.q[0]), float(msg.q[1]), float(msg.q[2]), float(msg.q[3]))
        if not all(math.isfinite(c) for c in q) or not any(q):
            self.ignored["set_attitude_target:bad_quaternion"] += 1
            return False
        axes = forced_axes(int(msg.type_mask))
        euler = euler_of(q)
        if axes.roll:
            self.forced["roll"] = Forced(euler.roll_rad, now_s)
        if axes.pitch:
            self.forced["pitch"] = Forced(euler.pitch_rad, now_s)
        if axes.yaw:
            self.ignored["set_attitude_target:yaw_to_rudder"] += 1
        thrust = float(msg.thrust)
        if axes.throttle:
            if self.trim_throttle_pct > 1 and math.isfinite(thrust):
                self.forced["throttle"] = Forced(100.0 * thrust, now_s)
            else:
                self.ignored["set_attitude_target:thrust"] += 1
        return axes.roll or axes.pitch

    def position_target(self, msg: MavMessage) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED; True if it moved the guided altitude."""
        if not self.guided:
            self.ignored["set_position_target_local_ned:not_guided"] += 1
            return False
        if msg.coordinate_frame != mavlink.MAV_FRAME_LOCAL_OFFSET_NED:
            self.ignored["set_position_target_local_ned:frame"] += 1
            return False
        z = float(msg.z)
        if not math.isfinite(z):
            self.ignored["set_position_target_local_ned:not_finite"] += 1
            return False
        self.height_target_m -= z
        self.say(f"Change alt to {self.height_target_m:.1f}")
        return True

    # -- commands ----------------------------------------------------------------

    def command(
        self, cmd: int, params: tuple[float, float, float], frame: int, z: float, k: Kinematics
    ) -> int:
        """One of ``GUIDED_COMMANDS`` (GCS_MAVLink_Plane.cpp, COMMAND_INT ``frame`` and ``z``)."""
        if not self.guided:
            return FAILED
        p1, p2, p3 = params
        if cmd == MAV_CMD_GUIDED_CHANGE_SPEED:
            return self._change_speed(p1, p2, p3)
        if cmd == MAV_CMD_GUIDED_CHANGE_ALTITUDE:
            return self._change_altitude(frame, z, p3, k)
        return self._change_heading(p1, p2, p3)

    def _change_speed(self, speed_type: float, airspeed_m_s: float, accel_m_s2: float) -> int:
        if not math.isfinite(speed_type) or int(speed_type) != 0:  # ArduPlane: int(param1)
            return DENIED
        if not self.airspeed_min_m_s <= airspeed_m_s <= self.airspeed_max_m_s:
            return FAILED
        self.airspeed_final_m_s = airspeed_m_s
        if math.isfinite(accel_m_s2) and accel_m_s2 != 0:  # ArduPlane: fabsf(param3)
            self.airspeed_ramp_m_s2 = abs(accel_m_s2)
        else:
            self.airspeed_ramp_m_s2 = 0.0
            self.airspeed_target_m_s = airspeed_m_s
        return ACCEPTED

    def _change_altitude(self, frame: int, z: float, rate_m_s: float, k: Kinematics) -> int:
        if not math.isfinite(z) or z in (0.0, -1.0):
            return DENIED
        target = self._above_home(frame, z, RELATIVE_FRAMES, AMSL_FRAMES)
        if target is None:
            return DENIED
        self.altitude_final_m = target
        fast = not math.isfinite(rate_m_s) or rate_m_s == 0  # ArduPlane: fabsf(param3)
        self.altitude_rate_m_s = ALTITUDE_RATE_UNLIMITED_M_S if fast else abs(rate_m_s)
        self.altitude_update_s = k.time_s
        return ACCEPTED

    def _above_home(
        self, frame: int, z_m: float, relative: tuple[int, ...], amsl: tuple[int, ...]
    ) -> float | None:
        """An altitude in ``frame`` as the height above home; None for another frame."""
        if frame in relative:
            return z_m
        if frame in amsl:
            return z_m - self.home.alt_m
        return None

    def _change_heading(self, heading_type: float, heading_deg: float, accel_m_s2: float) -> int:
        if not 0.0 <= heading_deg < 360.0:
            return DENIED
        if heading_type == 2:
            self.heading = None
            return ACCEPTED
        if heading_type not in (0, 1):
            return DENIED
        accel = accel_m_s2 if math.isfinite(accel_m_s2) else 0.0
        limit = math.atan(max(accel, HEADING_ACCEL_MIN_M_S2) / inner_loop.G_M_S2)
        self.heading = HeadingHold(math.radians(heading_deg), limit)
        return ACCEPTED

    def reposition(
        self,
        params: tuple[float, float, float, float],
        frame: int,
        lat_e7: int,
        lon_e7: int,
        z: float,
        k: Kinematics,
        cruise_m_s: float,
    ) -> int:
        """MAV_CMD_DO_REPOSITION in COMMAND_INT (GCS_MAVLink_Plane.cpp
        ``handle_command_int_do_reposition``): param2 bit 0 switches to GUIDED (else it
        FAILED outside GUIDED), param3 > 0 the loiter radius, param4 non-zero counter-
        clockwise; the guided waypoint moves there (no position, or an unknown frame: DENIED)."""
        _, flags, radius_m, ccw = params
        outside = abs(lat_e7) > 900_000_000 or abs(lon_e7) > 1_800_000_000
        if not math.isfinite(z) or (lat_e7, lon_e7) == (0, 0) or outside:
            return DENIED
        height = self._above_home(frame, z, REPOSITION_RELATIVE_FRAMES, REPOSITION_AMSL_FRAMES)
        if height is None:
            return DENIED
        change_mode = math.isfinite(flags) and int(flags) & 1
        if not change_mode and not self.guided:
            return FAILED
        if not self.guided:
            self.enter(PlaneMode.GUIDED, k, cruise_m_s)
        home = self.home
        north, east, _ = geodetic_to_ned(
            lat_e7 * 1e-7, lon_e7 * 1e-7, home.alt_m, home.lat_deg, home.lon_deg, home.alt_m
        )
        self.center_ne_m = (north, east)
        self.height_target_m = height
        self.altitude_final_m = None
        if math.isfinite(radius_m) and radius_m > 0:
            self.loiter_radius_m = radius_m
            self.loiter_clockwise = not (math.isfinite(ccw) and ccw != 0)
        return ACCEPTED

    # -- time ----------------------------------------------------------------------

    def tick(self, k: Kinematics) -> None:
        """Expire forced axes, ramp the airspeed target, slew the altitude (at ``k.time_s``)."""
        for axis, forced in list(self.forced.items()):
            if k.time_s - forced.time_s > ATTITUDE_TARGET_TIMEOUT_S:
                del self.forced[axis]
                self.expiries[axis] += 1
        if self.airspeed_ramp_m_s2 > 0:
            step = self.airspeed_ramp_m_s2 * self.dt_s
            error = self.airspeed_final_m_s - self.airspeed_target_m_s
            self.airspeed_target_m_s += max(-step, min(step, error))
        tick = math.floor((k.time_s - NAV_PHASE_S) / NAV_PERIOD_S + 1e-9)
        if tick != self.nav_tick:
            self.nav_tick = tick
            self._slew_altitude(k)

    def _slew_altitude(self, k: Kinematics) -> None:
        """mode_guided.cpp ``update_target_altitude``: the target within the current
        altitude +- rate * the time since the last command or update. In ArduPlane the
        task runs at least one main-loop pass after the message handler that took a
        command, never in the same instant; here a command and a tick can share a step,
        so the interval is at least one step (else a command stream in phase with the
        ticks would pin the target to the current altitude for good)."""
        if self.altitude_final_m is None:
            return
        height = -k.pos_ned_m[2]
        delta = max(k.time_s - self.altitude_update_s, self.dt_s) * self.altitude_rate_m_s
        self.height_target_m = max(height - delta, min(height + delta, self.altitude_final_m))
        self.altitude_update_s = k.time_s

    # -- inner loop ------------------------------------------------------------------

    def _bank_command(self, k: Kinematics, guard_m_s: float) -> float:
        limit = math.radians(self.roll_limit_deg)
        flies = MODES[self.mode]
        if "roll" in self.forced and flies is Flies.GUIDED:
            return max(-limit, min(limit, self.forced["roll"].value))
        if flies is Flies.LEVEL:
            return 0.0
        gains = inner_loop.lateral_gains(self.emu.nav_period_s, self.emu.nav_damping, guard_m_s)
        if self.heading is not None and flies is Flies.GUIDED:
            a_lat = inner_loop.course_lateral_accel(
                self.heading.course_rad, k.chi_rad, guard_m_s, gains
            )
            return inner_loop.bank_for_lateral_accel(a_lat, min(limit, self.heading.bank_limit_rad))
        pos = (k.pos_ned_m[0], k.pos_ned_m[1])
        path = inner_loop.circle_path(
            self.center_ne_m, self.loiter_radius_m, self.loiter_clockwise, pos, k.chi_rad
        )
        a_lat = inner_loop.path_lateral_accel(path, pos, k.chi_rad, guard_m_s, gains)
        return inner_loop.bank_for_lateral_accel(a_lat, limit)

    def wanted_accel(self, k: Kinematics, cruise_m_s: float, v_min_m_s: float) -> inner_loop.Accel:
        """The paper's inputs the inner loop asks for over the next step (before Eq. 2),
        and the bank after it."""
        guard = max(k.speed_m_s, v_min_m_s)
        dt = self.dt_s
        flies = MODES[self.mode]
        speed_target = self.airspeed_target_m_s if flies is Flies.GUIDED else cruise_m_s
        throttle = self.forced.get("throttle") if flies is Flies.GUIDED else None
        if throttle is not None and self.trim_throttle_pct > 1:
            speed_target = cruise_m_s * throttle.value / self.trim_throttle_pct
        a_x = inner_loop.speed_accel(k.speed_m_s, speed_target, self.tecs, dt)
        pitch = self.forced.get("pitch") if flies is Flies.GUIDED else None
        if pitch is not None:
            gamma_target = max(
                math.radians(self.emu.pitch_min_deg),
                min(math.radians(self.emu.pitch_max_deg), pitch.value),
            )
            a_y = inner_loop.pitch_accel(
                k.gamma_rad, gamma_target, guard, self.tecs.pitch_time_constant_s, dt
            )
        elif flies is Flies.LEVEL:
            a_y = inner_loop.pitch_accel(
                k.gamma_rad, 0.0, guard, self.tecs.pitch_time_constant_s, dt
            )
        else:
            height = -k.pos_ned_m[2]
            a_y = inner_loop.height_accel(
                self.height_target_m, height, k.gamma_rad, guard, self.tecs, dt
            )
        a_z = inner_loop.turn_accel(self.bank.roll_rad)
        target = self._bank_command(k, guard)
        self.bank = inner_loop.bank_step(self.bank, target, self.emu.roll_time_constant_s, dt)
        return (a_x, a_y, a_z)
