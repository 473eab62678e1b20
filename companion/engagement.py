"""Taking control of the vehicle: its control mode, then arming, each retried until acknowledged.

As a real offboard client does (MAVSDK's offboard plugin): the setpoint
stream comes first (an autopilot refuses offboard without one), then
``MAV_CMD_DO_SET_MODE`` to the output profile's control mode (``ModeTarget``:
PX4's OFFBOARD for ``generic`` and ``px4``, ArduPlane's GUIDED for
``ardupilot``, each defined next to its profile's wire format), then
``MAV_CMD_COMPONENT_ARM_DISARM``. A request is repeated every ``retry_s``
(with the MAVLink ``confirmation`` counter) until a ``COMMAND_ACK`` says
ACCEPTED, or until the vehicle's HEARTBEAT shows the request already
fulfilled. Once both are done the companion does not take control again by
itself after a ground station's mode change: control returns only when
someone commands it (the pilot wins). After the autopilot's own failsafe --
a HEARTBEAT in another mode with ``MAV_STATE_CRITICAL``, as PX4 and
ArduPlane both report a failsafe -- it asks for its mode again if
``reengage_after_failsafe`` is set.

A companion that needs a telemetry stream the autopilot does not send by
default (GLOBAL_POSITION_INT for ``own_state_source: global``) asks for it
with ``MAV_CMD_SET_MESSAGE_INTERVAL``, retried the same way until ACCEPTED,
whether or not it engages. Before any telemetry there is no vehicle time to
retry on: then the companion's own heartbeats and the autopilot's (1 Hz
each) carry the retry (``before_telemetry``) -- the first one goes with the
companion's first HEARTBEAT, so that a lockstep plant sends the stream from
its first step on.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from mavlink_dialect.codec import MavMessage
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.modes import MainMode, main_mode_of
from mavlink_dialect.ports import AUTOPILOT_COMPONENT_ID


@dataclass(frozen=True, slots=True)
class ModeTarget:
    """The flight mode a profile controls in: how to ask for it, how a HEARTBEAT shows it."""

    name: str
    set_mode_params: tuple[float, float, float]
    """``MAV_CMD_DO_SET_MODE`` param1 (base mode flags), param2, param3."""
    reached: Callable[[MavMessage], bool]
    """The vehicle's HEARTBEAT shows it in this mode."""
    autopilots: tuple[int, ...]
    """HEARTBEAT ``autopilot`` values this mode request is meant for: the same
    ``DO_SET_MODE`` numbers are another mode on another autopilot (PX4's OFFBOARD, 6, is
    ArduPlane's FBWB)."""


def _px4_offboard(heartbeat: MavMessage) -> bool:
    return main_mode_of(int(heartbeat.custom_mode)) == MainMode.OFFBOARD


PX4_OFFBOARD = ModeTarget(
    "OFFBOARD",
    (float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(MainMode.OFFBOARD), 0.0),
    _px4_offboard,
    (int(mavlink.MAV_AUTOPILOT_PX4), int(mavlink.MAV_AUTOPILOT_GENERIC)),
)
"""PX4's OFFBOARD (``custom_mode = 6 << 16``), what MAVSDK asks a generic autopilot for."""


@dataclass
class _Request:
    command: int
    params: tuple[float, ...]
    done: bool = False
    confirmation: int = 0
    last_sent_s: float | None = None


class Engagement:
    def __init__(
        self,
        sysid: int,
        enabled: bool,
        retry_s: float = 1.0,
        reengage_after_failsafe: bool = False,
        mode: ModeTarget = PX4_OFFBOARD,
        message_interval: tuple[int, float] | None = None,
    ) -> None:
        """``message_interval``: (message id, interval s) to ask the autopilot for."""
        self.sysid = sysid
        self.retry_s = retry_s
        self.reengage_after_failsafe = reengage_after_failsafe
        self.mode = mode
        self.reengagements = 0
        self.in_mode = False
        """The latest HEARTBEAT shows the vehicle in ``mode``."""
        self._mode_request = _Request(
            mavlink.MAV_CMD_DO_SET_MODE, mode.set_mode_params, done=not enabled
        )
        self._arm = _Request(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), done=not enabled)
        self._requests = [self._mode_request, self._arm]
        self._stream: _Request | None = None
        if message_interval is not None:
            msg_id, interval_s = message_interval
            self._stream = _Request(
                mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (float(msg_id), round(interval_s * 1e6))
            )
        self.commands_sent = 0
        self.autopilot_matches: bool | None = None
        """Whether the vehicle's HEARTBEAT names an autopilot ``mode`` is meant for (None:
        no HEARTBEAT yet). Mode and arming requests wait for a matching one."""
        self.mismatched_heartbeats = 0

    @property
    def engaged(self) -> bool:
        return all(r.done for r in self._requests)

    @property
    def stream_granted(self) -> bool:
        """The requested message interval is acknowledged (True when none was asked for)."""
        return self._stream is None or self._stream.done

    def on_heartbeat(self, msg: MavMessage) -> None:
        self.autopilot_matches = int(msg.autopilot) in self.mode.autopilots
        if not self.autopilot_matches:
            self.mismatched_heartbeats += 1
            self.in_mode = False
            return
        self.in_mode = self.mode.reached(msg)
        if self.in_mode:
            self._mode_request.done = True
        elif (
            self.reengage_after_failsafe
            and self.engaged
            and msg.system_status == mavlink.MAV_STATE_CRITICAL
        ):
            self._mode_request.done = False
            self.reengagements += 1
        if int(msg.base_mode) & mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
            self._arm.done = True

    def on_ack(self, msg: MavMessage) -> None:
        requests = self._requests if self._stream is None else [self._stream, *self._requests]
        for request in requests:
            if int(msg.command) == request.command and msg.result == mavlink.MAV_RESULT_ACCEPTED:
                request.done = True

    def before_telemetry(self) -> list[MavMessage]:
        """On an autopilot HEARTBEAT before any telemetry: the stream request, if still
        needed (its retry clock starts again with the vehicle's time)."""
        stream = self._stream
        if stream is None or stream.done:
            return []
        message = self._command(stream, 0.0)
        stream.last_sent_s = None
        return [message]

    def due(self, now_s: float) -> list[MavMessage]:
        """The commands to send now (vehicle time): the stream request when due, and the
        first engagement request not done (one at a time, in order)."""
        out = []
        stream = self._stream
        if stream is not None and not stream.done and self._retry_due(stream, now_s):
            out.append(self._command(stream, now_s))
        if not self.autopilot_matches:
            return out  # never a mode number meant for another autopilot
        for request in self._requests:
            if request.done:
                continue
            if self._retry_due(request, now_s):
                out.append(self._command(request, now_s))
            break
        return out

    def _retry_due(self, request: _Request, now_s: float) -> bool:
        return request.last_sent_s is None or now_s - request.last_sent_s >= self.retry_s

    def _command(self, request: _Request, now_s: float) -> MavMessage:
        params = (*request.params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)[:7]
        msg = mavlink.MAVLink_command_long_message(
            self.sysid,
            AUTOPILOT_COMPONENT_ID,
            request.command,
            request.confirmation & 0xFF,
            *params,
        )
        request.last_sent_s = now_s
        request.confirmation += 1
        self.commands_sent += 1
        return msg
