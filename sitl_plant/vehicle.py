"""One simulated autopilot as a MAVLink endpoint, without I/O.

It takes messages addressed to it (its system id or 0, component 1 or 0)
and puts what it says in its ``outbox`` as ``(link, message)`` pairs
(``link`` None means every link). Time is the simulation time, an argument.

What it does:

* Acceleration setpoints: ``SET_POSITION_TARGET_LOCAL_NED`` with type_mask
  3135 in ``MAV_FRAME_LOCAL_NED`` or ``MAV_FRAME_BODY_NED`` become the active
  setpoint; any other mask or frame, or a non-finite value, is refused and
  counted, and the previous setpoint stays active (never half-applied).
  Setpoints are taken in any mode (a stream must exist before offboard is
  accepted, as on PX4) and applied only in offboard.
* The applied input is the setpoint converted to the paper's velocity frame
  with the attitude at the start of the step, held over the step, and
  clipped to Eq. (2) (counted).
* Commands (``COMMAND_LONG``, ``COMMAND_INT``) always get a ``COMMAND_ACK``.
* The setpoint-loss failsafe runs on simulation time (see ``flight_modes``).

That is the ``generic`` autopilot. An ``ardupilot`` or ``px4`` vehicle
(``VehicleConfig.autopilot``) keeps the addressing, arming, services,
streams and command acknowledgements here and hands what its autopilot does
differently -- HEARTBEAT, modes, setpoints, attitude targets, commands,
failsafes and the inner loop -- to ``sitl_plant.ardupilot`` or
``sitl_plant.px4`` (``AUTOPILOT_IDS`` below). What such an autopilot ignores
is counted in ``ignored``, by message and cause.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field, replace

from mavlink_dialect.codec import MavMessage
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.modes import MainMode, PlaneMode
from mavlink_dialect.ports import AUTOPILOT_COMPONENT_ID
from mavlink_dialect.setpoint import (
    AccelSetpoint,
    SetpointRefusal,
    decode_accel_setpoint,
    ned_to_velocity_frame,
)
from mavlink_dialect.telemetry import attitude_fields
from sitl_plant import ardupilot, flight_modes, services, telemetry_messages
from sitl_plant.ardupilot import ArduPlane
from sitl_plant.config import PlantConfig, VehicleConfig
from sitl_plant.dynamics import clip_accel
from sitl_plant.flight_modes import Conditions, Event, FlightState
from sitl_plant.links import Link
from sitl_plant.parameters import STREAM_PARAM, VehicleParameters
from sitl_plant.px4 import Px4FixedWing
from sitl_plant.streams import STREAM_NAMES, StreamSchedule
from sitl_plant.telemetry_messages import Kinematics

FORCE_DISARM_MAGIC = 21196
HOLD_SPEED_GAIN_1_S = 1.0
"""Position-mode hold: a_x = gain * (cruise - v)."""
HOLD_GAMMA_GAIN_1_S = 2.0
"""Position-mode hold: gammadot = -gain * gamma, i.e. a_y = gain * V * gamma."""
IN_AIR_SPEED_M_S = 0.1
"""An armed vehicle faster than this is in the air (it cannot be disarmed without force)."""
EVERY_STEP_ON_COMPANION_LINK = ("local_position_ned", "attitude")
"""A companion controls at the step rate: these go every step on its link, whatever the rates."""

Accel = tuple[float, float, float]
AUTOPILOT_IDS = {
    "generic": mavlink.MAV_AUTOPILOT_GENERIC,
    "ardupilot": mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
    "px4": mavlink.MAV_AUTOPILOT_PX4,
}
"""HEARTBEAT ``autopilot`` of each kind (MAVProxy and QGroundControl read modes by it)."""


@dataclass
class VehicleCounters:
    setpoints_accepted: int = 0
    setpoints_refused: Counter[str] = field(default_factory=Counter)
    setpoints_clipped: int = 0
    commands: Counter[str] = field(default_factory=Counter)
    failsafes: int = 0
    failsafe_intervals_s: list[list[float | None]] = field(default_factory=list)
    """[start, end] of each setpoint-loss failsafe in simulation time (end None: still on)."""
    lockstep_misses: int = 0
    ignored: Counter[str] = field(default_factory=Counter)
    """Messages and commands the emulated autopilot ignores, as ``message:cause``."""
    attitude_targets_accepted: int = 0
    attitude_target_expiries: Counter[str] = field(default_factory=Counter)
    """ArduPlane: forced axes (roll, pitch, throttle) that timed out."""

    def as_dict(self) -> dict[str, object]:
        return {
            "setpoints_accepted": self.setpoints_accepted,
            "setpoints_refused": dict(sorted(self.setpoints_refused.items())),
            "setpoints_clipped": self.setpoints_clipped,
            "commands": dict(sorted(self.commands.items())),
            "failsafes": self.failsafes,
            "failsafe_intervals_s": [list(span) for span in self.failsafe_intervals_s],
            "lockstep_misses": self.lockstep_misses,
            "ignored": dict(sorted(self.ignored.items())),
            "attitude_targets_accepted": self.attitude_targets_accepted,
            "attitude_target_expiries": dict(sorted(self.attitude_target_expiries.items())),
        }


class Vehicle:
    """Autopilot of the UAV with 0-based ``index``."""

    def __init__(
        self, index: int, config: VehicleConfig, plant: PlantConfig, boot_unix_us: int = 0
    ) -> None:
        self.index = index
        self.boot_unix_us = boot_unix_us
        self.dt_s = plant.dt_s
        self.config = config
        self.sysid = config.sysid
        self.home = plant.home
        self.kind = config.autopilot
        self.counters = VehicleCounters()
        self.ardupilot: ArduPlane | None = None
        self.px4: Px4FixedWing | None = None
        mode: MainMode | PlaneMode
        if self.kind == "ardupilot":
            self.ardupilot = ArduPlane(
                config.ardupilot,
                plant.home,
                plant.dt_s,
                self.counters.ignored,
                self.counters.attitude_target_expiries,
                self._say,
            )
            mode = ardupilot.BOOT_MODE[plant.start.mode]
            x, y, z, v, chi, gamma = config.initial.state
            boot = Kinematics(0.0, (x, y, z), v, chi, gamma, 0.0, 0.0)
            self.ardupilot.enter(mode, boot, config.cruise_speed_m_s)
        else:
            mode = MainMode.OFFBOARD if plant.start.mode == "offboard" else MainMode.POSCTL
            if self.kind == "px4":
                self.px4 = Px4FixedWing(config.px4, plant.dt_s, self.counters.ignored)
        self.heading_rad = config.initial.state[4]
        """The course at the start of the last step (PX4 rotates BODY_NED setpoints by it)."""
        self.flight = FlightState(armed=plant.start.armed, mode=mode)
        self.failsafe = False
        self.setpoint: AccelSetpoint | None = None
        self.setpoint_time_s: float | None = None
        self.offboard_since_s: float | None = 0.0 if self.flight.mode == MainMode.OFFBOARD else None
        """Entering offboard starts the setpoint-loss timer too (a vehicle may boot in it)."""
        self.streams = {
            Link.COMPANION: StreamSchedule(plant.telemetry.companion, plant.dt_s),
            Link.GCS: StreamSchedule(plant.telemetry.gcs, plant.dt_s),
        }
        self.params = VehicleParameters(config, plant.telemetry.gcs, self._param_changed)
        self.outbox: list[tuple[Link | None, MavMessage]] = []

    # -- addressing -------------------------------------------------------

    def addressed(self, target_system: int, target_component: int) -> bool:
        """Whether a message with these targets is for this autopilot."""
        return target_system in (0, self.sysid) and target_component in (
            0,
            AUTOPILOT_COMPONENT_ID,
        )

    # -- inputs -------------------------------------------------------------

    def in_air(self, speed_m_s: float) -> bool:
        return self.flight.armed and speed_m_s > IN_AIR_SPEED_M_S

    def setpoint_fresh(self, now_s: float) -> bool:
        return (
            self.setpoint_time_s is not None
            and now_s - self.setpoint_time_s <= self.params.setpoint_timeout_s
        )

    def take_setpoint(self, msg: MavMessage, now_s: float) -> bool:
        """Handle a SET_POSITION_TARGET_LOCAL_NED addressed to this vehicle."""
        if self.ardupilot is not None:
            taken = self.ardupilot.position_target(msg)
            self.counters.setpoints_accepted += taken
            return taken
        if self.px4 is not None:
            return self._take_path_setpoint(msg, now_s)
        decoded = decode_accel_setpoint(msg)
        if isinstance(decoded, SetpointRefusal):
            self.counters.setpoints_refused[decoded.value] += 1
            return False
        self.setpoint = decoded
        self.setpoint_time_s = now_s
        self.counters.setpoints_accepted += 1
        return True

    def _take_path_setpoint(self, msg: MavMessage, now_s: float) -> bool:
        assert self.px4 is not None
        refusal = self.px4.position_target(msg, self.heading_rad)
        if refusal in ("unsupported_frame", "not_finite"):
            self.counters.setpoints_refused[refusal] += 1
            return False
        self.setpoint_time_s = now_s  # any setpoint keeps PX4's offboard signal alive
        if refusal is None:
            self.counters.setpoints_accepted += 1
        return refusal is None

    def take_attitude_target(self, msg: MavMessage, now_s: float) -> bool:
        """Handle a SET_ATTITUDE_TARGET addressed to this vehicle (only the emulated ArduPlane
        takes it). A real PX4 flies one in offboard (roll and pitch, past TECS and guidance)
        and counts it as offboard signal: not emulated here -- counted as
        ``not_emulated`` on a px4 vehicle, ``unsupported`` on a generic one."""
        if self.ardupilot is None:
            cause = "not_emulated" if self.px4 is not None else "unsupported"
            self.counters.ignored[f"set_attitude_target:{cause}"] += 1
            return False
        taken = self.ardupilot.attitude_target(msg, now_s)
        self.counters.attitude_targets_accepted += taken
        return taken

    def refuse_wrong_target(self) -> None:
        self.counters.setpoints_refused["wrong_target"] += 1

    def input_accel(self, k: Kinematics) -> Accel:
        """The paper's ``(a_x, a_y, a_z)`` applied over the next step, within Eq. (2)."""
        if not self.flight.armed:
            return (0.0, 0.0, 0.0)
        if self.ardupilot is not None or self.px4 is not None:
            return self._emulated_accel(k)
        if self.flight.mode == MainMode.OFFBOARD and self.setpoint is not None:
            ned = self.setpoint.to_ned(k.chi_rad, k.gamma_rad)
            wanted = ned_to_velocity_frame(*ned, k.chi_rad, k.gamma_rad)
            accel, clipped = clip_accel(wanted, self.params.a_max_m_s2)
            self.counters.setpoints_clipped += clipped
            return accel
        return self._hold_level(k)

    def _emulated_accel(self, k: Kinematics) -> Accel:
        cruise, v_min = self.params.cruise_speed_m_s, self.config.v_min_m_s
        if self.ardupilot is not None:
            wanted = self.ardupilot.wanted_accel(k, cruise, v_min)
            in_control = self.ardupilot.guided
        else:
            assert self.px4 is not None
            offboard = self.flight.mode == MainMode.OFFBOARD
            wanted = self.px4.wanted_accel(k, offboard, cruise, v_min)
            in_control = offboard and self.px4.setpoint is not None
        accel, clipped = clip_accel(wanted, self.params.a_max_m_s2)
        self.counters.setpoints_clipped += clipped and in_control
        return accel

    @property
    def bank(self) -> tuple[float, float]:
        """The emulated autopilot's bank angle and its rate (0 for the generic vehicle)."""
        emulation = self.ardupilot or self.px4
        if emulation is None:
            return (0.0, 0.0)
        return (emulation.bank.roll_rad, emulation.bank.roll_rate_rad_s)

    def attitude_fields(self, k: Kinematics) -> tuple[int | float, ...]:
        """ATTITUDE's fields of the state ``k`` with this vehicle's bank."""
        if self.ardupilot is None and self.px4 is None:
            ms = k.time_boot_ms
            return attitude_fields(ms, k.chi_rad, k.gamma_rad, k.chi_rate_rad_s, k.gamma_rate_rad_s)
        return telemetry_messages.attitude_with_roll(k, *self.bank)

    def _hold_level(self, k: Kinematics) -> Accel:
        guard = max(k.speed_m_s, self.config.v_min_m_s)
        wanted = (
            HOLD_SPEED_GAIN_1_S * (self.params.cruise_speed_m_s - k.speed_m_s),
            HOLD_GAMMA_GAIN_1_S * guard * k.gamma_rad,
            0.0,
        )
        return clip_accel(wanted, self.params.a_max_m_s2)[0]

    # -- time -----------------------------------------------------------------

    def tick(self, k: Kinematics) -> None:
        """Run the setpoint-loss failsafe at simulation time ``k.time_s`` (ArduPlane: the
        attitude-target expiry, the airspeed ramp and the altitude slew)."""
        self.heading_rad = k.chi_rad
        if self.ardupilot is not None:
            self.ardupilot.tick(k)
            return
        if self.flight.mode != MainMode.OFFBOARD:
            return
        last = max(self.setpoint_time_s or 0.0, self.offboard_since_s or 0.0)
        if k.time_s - last > self.params.setpoint_timeout_s:
            self.failsafe = True
            self.counters.failsafes += 1
            self.counters.failsafe_intervals_s.append([k.time_s, None])
            self._event(Event.SETPOINT_LOST, k, severity=mavlink.MAV_SEVERITY_CRITICAL)

    def _event(self, event: Event, k: Kinematics, severity: int = mavlink.MAV_SEVERITY_INFO) -> int:
        conditions = Conditions(
            in_air=self.in_air(k.speed_m_s), setpoint_fresh=self.setpoint_fresh(k.time_s)
        )
        before = self.flight.mode
        self.flight, result, text = flight_modes.apply(self.flight, event, conditions)
        if event in (Event.SET_POSCTL, Event.SET_OFFBOARD) and result == flight_modes.ACCEPTED:
            if self.failsafe:  # someone took charge: the failsafe is over
                self.counters.failsafe_intervals_s[-1][1] = k.time_s
            self.failsafe = False
        if self.flight.mode == MainMode.OFFBOARD and before != MainMode.OFFBOARD:
            self.offboard_since_s = k.time_s
        if text is not None:
            self._say(text, severity)
        return result

    def _say(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        self.outbox.append((None, telemetry_messages.statustext(severity, text)))

    # -- services ---------------------------------------------------------------

    def service(self, msg: MavMessage, link: Link, k: Kinematics) -> bool:
        """Parameters, missions, PING, TIMESYNC; False if ``msg`` is none of them."""

        def reply(m: MavMessage) -> None:
            self.outbox.append((link, m))

        return services.handle(msg, self.params, k, reply, reply)

    def _param_changed(self, name: str, value: float) -> None:
        if self.ardupilot is not None and name in ARDUPLANE_PARAMS:
            setattr(self.ardupilot, ARDUPLANE_PARAMS[name], value)
        if self.px4 is not None and name == "FW_R_LIM":
            self.px4.roll_limit_deg = value
        for stream, param in STREAM_PARAM.items():
            if param == name:
                self.streams[Link.GCS].set_rate_hz(stream, value)

    # -- commands ---------------------------------------------------------------

    def command(self, msg: MavMessage, link: Link, k: Kinematics) -> None:
        """Handle a COMMAND_LONG or COMMAND_INT addressed to this vehicle; always ACK."""
        cmd = int(msg.command)
        params = (msg.param1, msg.param2, msg.param3, msg.param4)
        plane = self._plane_command(msg, k) if self.ardupilot is not None else None
        if plane is not None:
            result, follow_up = plane, None
        else:
            result, follow_up = self._command_result(cmd, params, link, k)
        self.counters.commands[f"{cmd}:{result}"] += 1
        ack = telemetry_messages.command_ack(
            cmd, result, msg.get_srcSystem(), msg.get_srcComponent()
        )
        self.outbox.append((link, ack))
        if follow_up is not None:
            self.outbox.append((link, follow_up))

    def _plane_command(self, msg: MavMessage, k: Kinematics) -> int | None:
        """The result of a command only ArduPlane has; None for the others."""
        assert self.ardupilot is not None
        cmd, long = int(msg.command), msg.get_type() == "COMMAND_LONG"
        if cmd in ardupilot.GUIDED_COMMANDS:
            # COMMAND_LONG reaches them through ArduPilot's long-to-int conversion
            frame = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT if long else int(msg.frame)
            z = float(msg.param7 if long else msg.z)
            return self.ardupilot.command(cmd, (msg.param1, msg.param2, msg.param3), frame, z, k)
        if cmd != mavlink.MAV_CMD_DO_REPOSITION:
            return None
        if long:
            return int(mavlink.MAV_RESULT_UNSUPPORTED)  # ArduPlane takes it as COMMAND_INT only
        params = (msg.param1, msg.param2, msg.param3, msg.param4)
        position = (int(msg.frame), int(msg.x), int(msg.y), float(msg.z))
        result = self.ardupilot.reposition(params, *position, k, self.params.cruise_speed_m_s)
        self.flight = replace(self.flight, mode=self.ardupilot.mode)
        return result

    def _command_result(
        self, cmd: int, params: tuple[float, float, float, float], link: Link, k: Kinematics
    ) -> tuple[int, MavMessage | None]:
        """The command's MAV_RESULT and the message it asks for, if any.

        Parameters come from a peer: a NaN or infinity is a value no command
        takes (``_whole`` gives -1 for it), never an exception.
        """
        p1, p2, p3, _ = params
        accepted, unsupported = (
            int(mavlink.MAV_RESULT_ACCEPTED),
            int(mavlink.MAV_RESULT_UNSUPPORTED),
        )
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if p1 == 1:
                return self._event(Event.ARM, k), None
            if p1 == 0:
                forced = _whole(p2) == FORCE_DISARM_MAGIC
                return self._event(Event.FORCE_DISARM if forced else Event.DISARM, k), None
            return int(mavlink.MAV_RESULT_DENIED), None
        if cmd == mavlink.MAV_CMD_DO_SET_MODE and self.ardupilot is not None:
            return self._plane_mode(_whole(p1), _whole(p2), k), None
        if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED and self.px4 is not None:
            self.counters.ignored["do_change_speed:not_applied"] += 1
            return accepted, None  # PX4 acknowledges it; offboard flies at trim
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:
            event = flight_modes.event_for_mode(_whole(p2))
            custom = _whole(p1) > 0 and _whole(p1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            if event is None or not custom or not math.isclose(p3, 0.0):
                return unsupported, None
            return self._event(event, k), None
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            fixed = link is Link.COMPANION and STREAM_NAMES.get(_whole(p1)) in (
                EVERY_STEP_ON_COMPANION_LINK
            )
            valid = math.isfinite(p2)
            if valid and not fixed and self.streams[link].set_interval(_whole(p1), p2):
                if link is Link.GCS:  # the SR_* parameter says the rate in force
                    interval = self.streams[link].interval_us(_whole(p1))
                    rate = 0.0 if interval is None else 1e6 / interval
                    self.params.values[STREAM_PARAM[STREAM_NAMES[_whole(p1)]]] = rate
                return accepted, None
            return int(mavlink.MAV_RESULT_DENIED), None
        if cmd == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            msg_id = _whole(p1)
            if msg_id not in STREAM_NAMES:
                return unsupported, None
            interval = self.streams[link].interval_us(msg_id)
            if link is Link.COMPANION and STREAM_NAMES[msg_id] in EVERY_STEP_ON_COMPANION_LINK:
                interval = round(self.dt_s * 1e6)
            reply = mavlink.MAVLink_message_interval_message(
                msg_id, -1 if interval is None else interval
            )
            return accepted, reply
        if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            message = self.requested_message(_whole(p1), k)
            return (accepted, message) if message is not None else (unsupported, None)
        if cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return accepted, services.autopilot_version(self.sysid)
        return unsupported, None

    def _plane_mode(self, base_mode: int, number: int, k: Kinematics) -> int:
        assert self.ardupilot is not None
        result = self.ardupilot.set_mode(max(base_mode, 0), number, k, self.params.cruise_speed_m_s)
        self.flight = replace(self.flight, mode=self.ardupilot.mode)
        return result

    def set_mode_message(self, msg: MavMessage, link: Link, k: Kinematics) -> bool:
        """SET_MODE: ArduPlane answers it with a COMMAND_ACK of command 11; False for the
        other kinds (they ignore it)."""
        if self.ardupilot is None:
            return False
        result = self._plane_mode(int(msg.base_mode), int(msg.custom_mode), k)
        self.counters.commands[f"{mavlink.MAVLINK_MSG_ID_SET_MODE}:{result}"] += 1
        ack = telemetry_messages.command_ack(
            mavlink.MAVLINK_MSG_ID_SET_MODE, result, msg.get_srcSystem(), msg.get_srcComponent()
        )
        self.outbox.append((link, ack))
        return True

    def requested_message(self, msg_id: int, k: Kinematics) -> MavMessage | None:
        """A message REQUEST_MESSAGE may ask for: AUTOPILOT_VERSION, or any stream."""
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return services.autopilot_version(self.sysid)
        name = STREAM_NAMES.get(msg_id)
        return self.stream_message(name, k, self.boot_unix_us) if name else None

    # -- telemetry --------------------------------------------------------------

    def telemetry(
        self, link: Link, step: int, k: Kinematics, boot_unix_us: int
    ) -> list[MavMessage]:
        """The streams of ``link`` due at ``step`` (on the companion link, without the
        two that the core sends every step)."""
        names = self.streams[link].due(step)
        if link is Link.COMPANION:
            names = [n for n in names if n not in EVERY_STEP_ON_COMPANION_LINK]
        return [self.stream_message(name, k, boot_unix_us) for name in names]

    def stream_message(self, name: str, k: Kinematics, boot_unix_us: int) -> MavMessage:
        tm = telemetry_messages
        if name == "heartbeat":
            return tm.heartbeat(self.flight, self.failsafe, AUTOPILOT_IDS[self.kind])
        if name == "sys_status":
            return tm.sys_status(k)
        if name == "global_position_int":
            return tm.global_position_int(k, self.home)
        if name == "gps_raw_int":
            return tm.gps_raw_int(k, self.home)
        if name == "local_position_ned":
            return tm.local_position_ned(k)
        if name == "attitude":
            return tm.attitude(k, *self.bank)
        if name == "vfr_hud":
            return tm.vfr_hud(k, self.home, 50 if self.flight.armed else 0)
        if name == "extended_sys_state":
            return tm.extended_sys_state(self.in_air(k.speed_m_s))
        if name == "battery_status":
            return tm.battery_status(k)
        if name == "system_time":
            return tm.system_time(k, boot_unix_us)
        if name == "position_target_local_ned":
            return tm.position_target_local_ned(k, self.setpoint)
        if name == "home_position":
            return tm.home_position(k, self.home)
        raise KeyError(name)


ARDUPLANE_PARAMS = {
    "ROLL_LIMIT_DEG": "roll_limit_deg",
    "AIRSPEED_MIN": "airspeed_min_m_s",
    "AIRSPEED_MAX": "airspeed_max_m_s",
    "TRIM_THROTTLE": "trim_throttle_pct",
}
"""ArduPlane parameters and the emulation's attribute each sets."""


def _whole(value: float) -> int:
    """A command parameter as a whole number; -1 for NaN and infinities."""
    return round(value) if math.isfinite(value) else -1
