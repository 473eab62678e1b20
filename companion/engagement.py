"""Taking control of the vehicle: offboard mode, then arming, each retried until acknowledged.

As a real offboard client does (MAVSDK's offboard plugin): the setpoint
stream comes first (an autopilot refuses offboard without one), then
``MAV_CMD_DO_SET_MODE`` to offboard, then ``MAV_CMD_COMPONENT_ARM_DISARM``.
A request is repeated every ``retry_s`` (with the MAVLink ``confirmation``
counter) until a ``COMMAND_ACK`` says ACCEPTED, or until the vehicle's
HEARTBEAT shows the request already fulfilled. Once both are done the
companion does not take control again by itself after a ground station's
mode change: control returns only when someone commands it (the pilot
wins). After the autopilot's own setpoint-loss failsafe -- a HEARTBEAT in
another mode with ``MAV_STATE_CRITICAL``, as PX4 reports a failsafe -- it
asks for offboard again if ``reengage_after_failsafe`` is set.
"""

from __future__ import annotations

from dataclasses import dataclass

from mavlink_dialect.codec import MavMessage
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.modes import MainMode, main_mode_of
from mavlink_dialect.ports import AUTOPILOT_COMPONENT_ID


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
    ) -> None:
        self.sysid = sysid
        self.retry_s = retry_s
        self.reengage_after_failsafe = reengage_after_failsafe
        self.reengagements = 0
        offboard = _Request(
            mavlink.MAV_CMD_DO_SET_MODE,
            (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, float(MainMode.OFFBOARD), 0.0),
            done=not enabled,
        )
        arm = _Request(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), done=not enabled)
        self._requests = [offboard, arm]
        self.commands_sent = 0

    @property
    def engaged(self) -> bool:
        return all(r.done for r in self._requests)

    def on_heartbeat(self, msg: MavMessage) -> None:
        offboard, arm = self._requests
        if main_mode_of(int(msg.custom_mode)) == MainMode.OFFBOARD:
            offboard.done = True
        elif (
            self.reengage_after_failsafe
            and self.engaged
            and msg.system_status == mavlink.MAV_STATE_CRITICAL
        ):
            offboard.done = False
            self.reengagements += 1
        if int(msg.base_mode) & mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
            arm.done = True

    def on_ack(self, msg: MavMessage) -> None:
        for request in self._requests:
            if int(msg.command) == request.command and msg.result == mavlink.MAV_RESULT_ACCEPTED:
                request.done = True

    def due(self, now_s: float) -> list[MavMessage]:
        """The command to send now, if any (one at a time, in order)."""
        for request in self._requests:
            if request.done:
                continue
            if request.last_sent_s is not None and now_s - request.last_sent_s < self.retry_s:
                return []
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
            return [msg]
        return []
