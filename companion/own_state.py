"""The companion's own vehicle, from its position telemetry and ATTITUDE only.

A state is formed from the latest position and the latest ATTITUDE (the
simulated autopilot stamps both with the same ``time_boot_ms``; a real one
may not, and then the state takes the position's stamp). The position is
LOCAL_POSITION_NED, or with ``own_state_source: global`` GLOBAL_POSITION_INT
(lat/lon 1e-7 deg, alt mm AMSL, vx/vy/vz cm/s NED) converted to NED around
the formation's home (``mavlink_dialect.geodesy``): separate autopilots have
separate local origins, but one globe. Its resolution is ~1 cm in position
and 1 cm/s in velocity. An autopilot without a position yet sends lat = lon
= 0 (ArduPilot's GCS_Common send_global_position_int sends whatever
location it has); such a position is refused.

Telemetry is ordered by its ``time_boot_ms``, not by arrival: a datagram a
link delivers late is still a sample of the past and goes into the history in
its place (``late_used``; with its ATTITUDE of the same stamp), while the
latest state only moves forward; one that repeats a stamp already taken is a
duplicate (``duplicates``). A short history
gives the vehicle's pose at a camera image's time: positions by cubic
Hermite interpolation through the velocities, angles linearly (course
unwrapped); past the newest state, positions are extrapolated with its
velocity and the angles with the body rates of its ATTITUDE
(``chidot = r cos g - p sin g``, ``gammadot = q`` for a body frame without
bank), or -- :func:`extrapolated_pose` -- with the companion's own commands
since then, and the variance that adds. Poses are the body frame's
(ATTITUDE's yaw and pitch): the camera's.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass
from typing import NamedTuple

from mavlink_dialect.codec import MavMessage
from mavlink_dialect.geodesy import geodetic_to_ned
from mavlink_dialect.telemetry import OwnState, own_state, wrap_pi

Vec3 = tuple[float, float, float]
_MAX_LATE_HALVES = 16
"""Late positions or attitudes kept waiting for their other half."""


@dataclass(frozen=True, slots=True)
class GlobalAsLocal:
    """A GLOBAL_POSITION_INT in the formation's NED frame, with LOCAL_POSITION_NED's
    field names (what ``own_state`` reads)."""

    time_boot_ms: int
    x: float
    y: float
    z: float
    vx: float
    vy: float
    vz: float


def global_to_local(msg: MavMessage, home: tuple[float, float, float]) -> GlobalAsLocal:
    """A GLOBAL_POSITION_INT around ``home`` (lat deg, lon deg, alt m AMSL)."""
    north, east, down = geodetic_to_ned(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3, *home)
    return GlobalAsLocal(
        int(msg.time_boot_ms), north, east, down, msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01
    )


class Pose(NamedTuple):
    """Where the vehicle was and how its body frame (the camera's) was turned."""

    pos_ned_m: Vec3
    chi_rad: float
    """Yaw of the body frame."""
    gamma_rad: float
    """Pitch of the body frame."""


class OwnStateTracker:
    def __init__(self, history: int = 32, home: tuple[float, float, float] | None = None) -> None:
        """``home``: (lat deg, lon deg, alt m AMSL) of NED's origin, for GLOBAL_POSITION_INT."""
        self.home = home
        self._position: MavMessage | GlobalAsLocal | None = None
        self._attitude: MavMessage | None = None
        self._history: deque[tuple[float, OwnState]] = deque(maxlen=history)
        self._late: dict[int, list[MavMessage | GlobalAsLocal | None]] = {}
        """Late halves by stamp: [position, attitude], each waiting for the other."""
        self.latest: OwnState | None = None
        self.refused = 0
        self.out_of_order = 0
        """Late telemetry that could not be used: older than the history, or a half whose
        other half never came."""
        self.late_used = 0
        """Late states (position and attitude of one stamp) put into the history."""
        self.duplicates = 0
        """Telemetry repeating a stamp already taken (a link that duplicates)."""

    def on_local_position(self, msg: MavMessage) -> OwnState | None:
        """Take a LOCAL_POSITION_NED; one with a non-finite field is refused (None, and
        ``refused`` counts it): a NaN would otherwise reach every later setpoint."""
        if not _finite(msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz):
            self.refused += 1
            return None
        return self._take_position(msg)

    def on_global_position(self, msg: MavMessage) -> OwnState | None:
        """Take a GLOBAL_POSITION_INT (needs ``home``); lat = lon = 0 is no position yet
        (refused, and counted like a non-finite LOCAL_POSITION_NED)."""
        assert self.home is not None, "GLOBAL_POSITION_INT needs a home"
        if msg.lat == 0 and msg.lon == 0:
            self.refused += 1
            return None
        latest = self._position
        if latest is not None and int(msg.time_boot_ms) <= int(latest.time_boot_ms):
            return self._take_position(msg)  # duplicate or late: converted only if used
        return self._take_position(global_to_local(msg, self.home))

    def _take_position(self, msg: MavMessage | GlobalAsLocal) -> OwnState | None:
        latest = self._position
        if latest is not None and int(msg.time_boot_ms) <= int(latest.time_boot_ms):
            self._take_late(msg, 0)
            return None
        self._position = msg
        return self._refresh()

    def on_attitude(self, msg: MavMessage) -> OwnState | None:
        """Take an ATTITUDE (refused like a bad LOCAL_POSITION_NED)."""
        if not _finite(msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed, msg.yawspeed):
            self.refused += 1
            return None
        latest = self._attitude
        if latest is not None and int(msg.time_boot_ms) <= int(latest.time_boot_ms):
            self._take_late(msg, 1)
            return None
        self._attitude = msg
        return self._refresh()

    def _take_late(self, msg: MavMessage | GlobalAsLocal, half: int) -> None:
        """A position (``half`` 0) or attitude (1) stamped at or before the latest."""
        stamp = int(msg.time_boot_ms)
        t = stamp / 1000.0
        times = [entry[0] for entry in self._history]
        at = bisect.bisect_left(times, t)
        if at < len(times) and times[at] == t:
            self.duplicates += 1
            return
        if not times or t < times[0]:
            self.out_of_order += 1
            return
        halves = self._late.setdefault(stamp, [None, None])
        if halves[half] is not None:
            self.duplicates += 1
            return
        halves[half] = msg
        position, attitude = halves
        if position is None or attitude is None:
            if len(self._late) > _MAX_LATE_HALVES:
                oldest = min(self._late)
                del self._late[oldest]
                self.out_of_order += 1
            return
        del self._late[stamp]
        if isinstance(position, GlobalAsLocal) or self.home is None:
            local = position
        else:
            local = global_to_local(position, self.home)
        history = self._history
        if len(history) == history.maxlen:
            history.popleft()
            at -= 1
            if at < 0:
                self.out_of_order += 1
                return
        history.insert(at, (t, own_state(local, attitude)))
        self.late_used += 1

    def complete_stamp_ms(self) -> int | None:
        """``time_boot_ms`` shared by the latest position and attitude, if they share one."""
        if self._position is None or self._attitude is None:
            return None
        stamp = int(self._position.time_boot_ms)
        return stamp if stamp == int(self._attitude.time_boot_ms) else None

    def newest_time_s(self) -> float | None:
        """The time up to which poses are interpolated, not extrapolated (None: no state)."""
        return self._history[-1][0] if self._history else None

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
            (x, y, z), (vx, vy, vz) = last.pos_ned_m, last.vel_ned_m_s
            chi_rate, gamma_rate = self._angle_rates()
            return Pose(
                (x + vx * dt, y + vy * dt, z + vz * dt),
                last.body_yaw_rad + chi_rate * dt,
                last.body_pitch_rad + gamma_rate * dt,
            )
        t_first, first = self._history[0]
        if time_s <= t_first:
            return Pose(first.pos_ned_m, first.body_yaw_rad, first.body_pitch_rad)
        history = self._history
        # Camera images are a step or less old: search from the newest end for the last
        # state strictly before time_s (the times increase strictly), which pairs a time
        # on a state with the interval that ends there, as a search from the oldest does.
        for i in range(len(history) - 2, -1, -1):
            older = history[i]
            if older[0] < time_s:
                return _interpolate(older, history[i + 1], time_s)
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


def _finite(a: float, b: float, c: float, d: float, e: float, f: float) -> bool:
    isfinite = math.isfinite
    return (
        isfinite(a) and isfinite(b) and isfinite(c) and isfinite(d) and isfinite(e) and isfinite(f)
    )


def hermite_position(
    t0_s: float, p0: Vec3, v0: Vec3, t1_s: float, p1: Vec3, v1: Vec3, time_s: float
) -> tuple[Vec3, float]:
    """The cubic Hermite position at ``time_s`` between two states with velocities (NED),
    and the fraction ``u`` of the interval (for what is interpolated linearly)."""
    h = t1_s - t0_s
    u = (time_s - t0_s) / h
    u2, u3 = u * u, u * u * u
    h00, h10, h01, h11 = 2 * u3 - 3 * u2 + 1, u3 - 2 * u2 + u, -2 * u3 + 3 * u2, u3 - u2
    (a0, a1, a2), (va0, va1, va2), (b0, b1, b2), (vb0, vb1, vb2) = p0, v0, p1, v1
    pos = (
        h00 * a0 + h10 * h * va0 + h01 * b0 + h11 * h * vb0,
        h00 * a1 + h10 * h * va1 + h01 * b1 + h11 * h * vb1,
        h00 * a2 + h10 * h * va2 + h01 * b2 + h11 * h * vb2,
    )
    return pos, u


def _interpolate(a: tuple[float, OwnState], b: tuple[float, OwnState], time_s: float) -> Pose:
    (t0, s0), (t1, s1) = a, b
    pos, u = hermite_position(
        t0, s0.pos_ned_m, s0.vel_ned_m_s, t1, s1.pos_ned_m, s1.vel_ned_m_s, time_s
    )
    chi = s0.body_yaw_rad + u * wrap_pi(s1.body_yaw_rad - s0.body_yaw_rad)
    gamma = s0.body_pitch_rad + u * (s1.body_pitch_rad - s0.body_pitch_rad)
    return Pose(pos, chi, gamma)


class PoseGuess(NamedTuple):
    """A pose extrapolated past the newest telemetry, and how uncertain that makes it."""

    pose: Pose
    position_var_m2: float
    """Variance of each position component, m^2."""
    angle_var_rad2: float
    """Variance of the yaw and of the pitch, rad^2."""


class CommandHistory:
    """The accelerations this companion commanded (velocity frame: a_x along, a_y pitching,
    a_z turning, Eq. 1), by the vehicle time of the step each answered."""

    def __init__(self, length: int = 64) -> None:
        self._times: deque[float] = deque(maxlen=length)
        self._accels: deque[Vec3] = deque(maxlen=length)

    def record(self, time_s: float, accel_m_s2: Vec3) -> None:
        """The command answering the step at ``time_s`` (a step repeated replaces it)."""
        if self._times and time_s <= self._times[-1]:
            if time_s < self._times[-1]:
                return
            self._accels[-1] = accel_m_s2
            return
        self._times.append(time_s)
        self._accels.append(accel_m_s2)

    def segments(self, t0_s: float, t1_s: float) -> list[tuple[float, float, Vec3]]:
        """(start, end, command) pieces covering [t0, t1], each the command in force then
        (none before the first: zero)."""
        times, accels = self._times, self._accels
        i = bisect.bisect_right(times, t0_s) - 1
        out: list[tuple[float, float, Vec3]] = []
        start = t0_s
        while start < t1_s:
            nxt = times[i + 1] if i + 1 < len(times) else math.inf
            end = min(t1_s, nxt)
            out.append((start, end, accels[i] if i >= 0 else (0.0, 0.0, 0.0)))
            start, i = end, i + 1
        return out


EXTRAPOLATION_STEP_S = 0.005
"""Integration step of :func:`extrapolated_pose`."""


def fly_commands(
    state: OwnState, time_s: float, commands: CommandHistory, v_min_m_s: float
) -> tuple[Vec3, float, float, float]:
    """Position, speed, course and flight-path angle at ``time_s`` after ``state``, flown
    with the commands in force (Eq. 1: ``vdot = a_x``, ``chidot = a_z / v``,
    ``gammadot = -a_y / v``, v guarded by ``v_min_m_s``)."""
    t0 = state.time_boot_ms / 1000.0
    x, y, z = state.pos_ned_m
    v, chi, gamma = state.speed_m_s, state.chi_rad, state.gamma_rad
    for start, end, (a_x, a_y, a_z) in commands.segments(t0, time_s):
        t = start
        while t < end - 1e-12:
            h = min(EXTRAPOLATION_STEP_S, end - t)
            speed = max(v, v_min_m_s)
            horizontal = v * math.cos(gamma)
            x += horizontal * math.cos(chi) * h
            y += horizontal * math.sin(chi) * h
            z -= v * math.sin(gamma) * h
            v = max(0.0, v + a_x * h)
            chi += a_z / speed * h
            gamma -= a_y / speed * h
            t += h
    return (x, y, z), v, chi, gamma


def extrapolated_pose(
    state: OwnState,
    time_s: float,
    commands: CommandHistory,
    v_min_m_s: float,
    accel_sigma_m_s2: float,
) -> PoseGuess:
    """The pose at ``time_s`` after ``state`` (:func:`fly_commands`; the body frame turns
    with the course), and its variance if the vehicle flew anything within
    ``accel_sigma_m_s2`` of the commands: ``(a dt^2 / 2)^2`` in position, ``(a dt / v)^2``
    in angle."""
    pos, _, chi, gamma = fly_commands(state, time_s, commands, v_min_m_s)
    dt = max(0.0, time_s - state.time_boot_ms / 1000.0)
    position_sigma = 0.5 * accel_sigma_m_s2 * dt * dt
    angle_sigma = accel_sigma_m_s2 * dt / max(state.speed_m_s, v_min_m_s)
    return PoseGuess(
        Pose(
            pos,
            state.body_yaw_rad + chi - state.chi_rad,
            state.body_pitch_rad + gamma - state.gamma_rad,
        ),
        position_sigma**2,
        angle_sigma**2,
    )
