"""What the companion sends its autopilot each control step: one module per autopilot.

The controller's output is the same for every autopilot -- the paper's
velocity-frame accelerations -- but no two autopilots accept the same
messages for it. An output profile turns one control step (``OutputStep``)
into that autopilot's messages, the first of which is the step's answer (in
lockstep: stamped with the step's ``time_boot_ms``), and says which flight
mode it controls in (``ModeTarget``, for ``companion/engagement.py``):

* ``generic`` (``generic.py``): this project's acceleration setpoint;
* ``ardupilot`` (``ardupilot.py``): ArduPlane GUIDED, a bank angle plus
  speed and altitude commands;
* ``px4`` (``px4.py``): PX4 fixed-wing offboard, a position + velocity +
  acceleration setpoint on the predicted own path.

FORMATION_STATUS is the core's, the same for every profile.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol

from companion.config import CompanionConfig
from companion.engagement import ModeTarget
from mavlink_dialect.codec import MavCodec, MavMessage
from mavlink_dialect.telemetry import OwnState

Vec3 = tuple[float, float, float]


class OutputStep(NamedTuple):
    """Everything a profile may need of one control step (a tuple: made every step, and
    a frozen dataclass costs 1.6 us to build against 0.3 us)."""

    stamp_ms: int
    """``time_boot_ms`` of the step (the answer's stamp)."""
    time_s: float
    """Vehicle time of the step."""
    own: OwnState
    """The vehicle's state the step was computed from."""
    accel_cmd_m_s2: Vec3
    """The paper's inputs (a_x, a_y, a_z), velocity frame, after the Eq. (2) bounds."""
    accel_ned_m_s2: Vec3
    """The same as the vehicle's NED acceleration."""
    desired_pos_ned_m: Vec3 | None
    """Where the UAV should be: the estimated reference plus the offset (follower), the
    path point (leader); None without a reference (not yet seen, or lost)."""
    desired_vel_ned_m_s: Vec3 | None
    """The desired position's velocity; None with it."""
    in_mode: bool
    """The latest HEARTBEAT shows the vehicle in the profile's control mode."""


class OutputProfile(Protocol):
    """One autopilot's wire format."""

    name: str
    mode: ModeTarget
    """The flight mode it controls in."""

    def step_frames(self, step: OutputStep, link: MavCodec) -> list[bytes]:
        """The step's frames; the first is its answer."""
        ...

    def on_ack(self, msg: MavMessage) -> None:
        """A COMMAND_ACK from the autopilot (those of other commands are ignored)."""
        ...

    def on_param_value(self, msg: MavMessage) -> bool:
        """A PARAM_VALUE from the autopilot; False if the profile has no use for it."""
        ...

    def counters(self) -> dict[str, object]:
        """What it sent and how the autopilot answered (empty when nothing to tell)."""
        ...


def make_profile(config: CompanionConfig) -> OutputProfile:
    """The profile ``config.autopilot`` names."""
    if config.autopilot == "ardupilot":
        from companion.outputs.ardupilot import ArduPlaneOutput

        return ArduPlaneOutput(config)
    if config.autopilot == "px4":
        from companion.outputs.px4 import Px4Output

        return Px4Output(config)
    from companion.outputs.generic import GenericOutput

    return GenericOutput(config)
