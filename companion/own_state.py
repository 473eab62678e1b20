"""The companion's own vehicle, from LOCAL_POSITION_NED and ATTITUDE only.

A state is formed from the latest LOCAL_POSITION_NED and the latest ATTITUDE
(the simulated autopilot stamps both with the same ``time_boot_ms``; a real
one may not, and then the state takes the position's stamp). A short history
gives the vehicle's pose at a camera image's time: positions by cubic
Hermite interpolation through the velocities, angles linearly (course
unwrapped); past the newest state, positions are extrapolated with its
velocity and the angles with the body rates of its ATTITUDE
(``chidot = r cos g - p sin g``, ``gammadot = q`` for a body frame without
bank). Poses are the body frame's (ATTITUDE's yaw and pitch): the camera's.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from dataclasses import dataclass

from mavlink_dialect.codec import MavMessage
from mavlink_dialect.telemetry import OwnState, own_state, wrap_pi

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Pose:
    """Where the vehicle was and how its body frame (the camera's) was turned."""

    pos_ned_m: Vec3
    chi_rad: float
    """Yaw of the body frame."""
    gamma_rad: float
    """Pitch of the body frame."""


class OwnStateTracker:
    def __init__(self, history: int = 32) -> None:
        self._position: MavMessage | None = None
        self._attitude: MavMessage | None = None
        self._history: deque[tuple[float, OwnState]] = deque(maxlen=history)
        self.latest: OwnState | None = None
        self.refused = 0
        self.out_of_order = 0
        """Telemetry older than what was already taken (a link that reorders): dropped, a
        stale sample being worse than none."""

    def on_local_position(self, msg: MavMessage) -> OwnState | None:
        """Take a LOCAL_POSITION_NED; one with a non-finite field is refused (None, and
        ``refused`` counts it): a NaN would otherwise reach every later setpoint."""
        if not _finite(msg, ("x", "y", "z", "vx", "vy", "vz")):
            self.refused += 1
            return None
        if _older(msg, self._position):
            self.out_of_order += 1
            return None
        self._position = msg
        return self._refresh()

    def on_attitude(self, msg: MavMessage) -> OwnState | None:
        """Take an ATTITUDE (refused like a bad LOCAL_POSITION_NED)."""
        fields = ("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed")
        if not _finite(msg, fields):
            self.refused += 1
            return None
        if _older(msg, self._attitude):
            self.out_of_order += 1
            return None
        self._attitude = msg
        return self._refresh()

    def complete_stamp_ms(self) -> int | None:
        """``time_boot_ms`` shared by the latest position and attitude, if they share one."""
        if self._position is None or self._attitude is None:
            return None
        stamp = int(self._position.time_boot_ms)
        return stamp if stamp == int(self._attitude.time_boot_ms) else None

    def _refresh(self) -> OwnState | None:
        if self._position is None or self._attitude is None:
            return None
        state = own_state(self._position, self._attitude)
        self.latest = state
        t = state.time_boot_ms / 1000.0
        if self._history and self._history[-1][0] == t:
            self._history[-1] = (t, state)
        elif not self._history or t > self._history[-1][0]:
            self._history.append((t, state))
        return state

    def pose_at(self, time_s: float) -> Pose | None:
        """The vehicle's pose at ``time_s`` (vehicle time), None before any state."""
        if not self._history:
            return None
        t_last, last = self._history[-1]
        if time_s >= t_last:
            dt = time_s - t_last
            pos = tuple(p + v * dt for p, v in zip(last.pos_ned_m, last.vel_ned_m_s, strict=True))
            chi_rate, gamma_rate = self._angle_rates()
            return Pose(
                (pos[0], pos[1], pos[2]),
                last.body_yaw_rad + chi_rate * dt,
                last.body_pitch_rad + gamma_rate * dt,
            )
        t_first, first = self._history[0]
        if time_s <= t_first:
            return Pose(first.pos_ned_m, first.body_yaw_rad, first.body_pitch_rad)
        for older, newer in itertools.pairwise(self._history):
            if older[0] <= time_s <= newer[0]:
                return _interpolate(older, newer, time_s)
        raise AssertionError("history is ordered")

    def _angle_rates(self) -> tuple[float, float]:
        att = self._attitude
        if att is None:
            return 0.0, 0.0
        g = float(att.pitch)
        return (
            float(att.yawspeed) * math.cos(g) - float(att.rollspeed) * math.sin(g),
            float(att.pitchspeed),
        )


def _older(msg: MavMessage, latest: MavMessage | None) -> bool:
    """``msg`` is stamped before ``latest`` (an autopilot restart, whose stamps start
    again from zero, is the caller's to detect first)."""
    return latest is not None and int(msg.time_boot_ms) < int(latest.time_boot_ms)


def _finite(msg: MavMessage, fields: tuple[str, ...]) -> bool:
    return all(math.isfinite(getattr(msg, name)) for name in fields)


def _interpolate(a: tuple[float, OwnState], b: tuple[float, OwnState], time_s: float) -> Pose:
    (t0, s0), (t1, s1) = a, b
    h = t1 - t0
    u = (time_s - t0) / h
    u2, u3 = u * u, u * u * u
    h00, h10, h01, h11 = 2 * u3 - 3 * u2 + 1, u3 - 2 * u2 + u, -2 * u3 + 3 * u2, u3 - u2
    pos = tuple(
        h00 * p0 + h10 * h * v0 + h01 * p1 + h11 * h * v1
        for p0, v0, p1, v1 in zip(
            s0.pos_ned_m, s0.vel_ned_m_s, s1.pos_ned_m, s1.vel_ned_m_s, strict=True
        )
    )
    chi = s0.body_yaw_rad + u * wrap_pi(s1.body_yaw_rad - s0.body_yaw_rad)
    gamma = s0.body_pitch_rad + u * (s1.body_pitch_rad - s0.body_pitch_rad)
    return Pose((pos[0], pos[1], pos[2]), chi, gamma)
