"""The emulated autopilots' inner loop: pure math from targets to the inputs of Eq. (1).

Shared by the ArduPlane (``sitl_plant/ardupilot.py``) and PX4
(``sitl_plant/px4.py``) emulations. No state is kept here: the caller holds
the bank angle and passes time (``dt_s``) in.

* First-order lags are discretised exactly over the step: over ``dt`` a lag of
  time constant ``tau`` closes ``1 - exp(-dt / tau)`` of its error, whatever
  ``dt`` (``lag``). A rate held over the step (zero-order hold, as every input
  of Eq. 1) that closes exactly that fraction is ``lag_rate``.
* Coordinated turn: in level flight a bank ``phi`` turns at
  ``chidot = g tan(phi) / V``, so the paper's ``a_z = V chidot = g tan(phi)``
  (``V = max(v, v_min)``, Eq. 1's guard).
* TECS-like speed and height: the speed follows its target through a
  first-order lag (``a_x``); the climb rate asked for is the height error over
  a time constant, clipped to the climb and sink limits; the flight-path angle
  follows ``asin(climb / V)``, within the pitch limits, through a first-order lag
  (``a_y = -V gammadot``): a slow aircraft far below its target climbs at its
  pitch limit, not vertically.
* Lateral path following (NPFG-like look-ahead): for a path through a point
  with a course and a curvature, the desired course is the path's course plus
  ``atan(-e / L)`` (``e`` the cross-track error, positive right of the path)
  and the lateral acceleration is the curvature feed-forward ``kappa V^2`` plus
  ``V (chi_d - chi) / T``. Linearised (small angles, no roll lag) the
  cross-track error obeys ``e'' + e' / T + V e / (L T) = 0``, a second-order
  loop of natural period ``P`` and damping ``zeta`` with
  ``T = P / (4 pi zeta)`` and ``L = zeta V P / pi`` (``lateral_gains``).
* Bank from a lateral acceleration in level flight: ``phi = atan(a_lat / g)``,
  clamped to the roll limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from mavlink_dialect.telemetry import wrap_pi

G_M_S2 = 9.80665
Accel = tuple[float, float, float]
"""The paper's ``(a_x, a_y, a_z)`` of Eq. (1)."""
LOOK_AHEAD_MIN_M = 0.1
"""The look-ahead distance never shrinks below this (a vehicle at rest has no course)."""


def lag_fraction(dt_s: float, tau_s: float) -> float:
    """The part of its error a first-order lag of time constant ``tau_s`` closes in ``dt_s``."""
    return -math.expm1(-dt_s / tau_s)


def lag(value: float, target: float, tau_s: float, dt_s: float) -> float:
    """``value`` after ``dt_s`` of a first-order lag towards a constant ``target``."""
    return value + (target - value) * lag_fraction(dt_s, tau_s)


def lag_rate(value: float, target: float, tau_s: float, dt_s: float) -> float:
    """The rate which, held over ``dt_s``, moves ``value`` exactly as ``lag`` does."""
    return (target - value) * lag_fraction(dt_s, tau_s) / dt_s


def bank_for_lateral_accel(a_lat_m_s2: float, limit_rad: float) -> float:
    """The bank of a level turn with this lateral acceleration, within ``+-limit_rad``."""
    return max(-limit_rad, min(limit_rad, math.atan(a_lat_m_s2 / G_M_S2)))


def climb_rate_m_s(
    height_target_m: float,
    height_m: float,
    tau_s: float,
    climb_max_m_s: float,
    sink_max_m_s: float,
) -> float:
    """TECS: the climb rate asked for, positive up."""
    return max(-sink_max_m_s, min(climb_max_m_s, (height_target_m - height_m) / tau_s))


def gamma_for_climb(climb_m_s: float, speed_m_s: float) -> float:
    """The flight-path angle that climbs at ``climb_m_s`` at ``speed_m_s`` (> 0)."""
    return math.asin(max(-1.0, min(1.0, climb_m_s / speed_m_s)))


@dataclass(frozen=True, slots=True)
class LateralGains:
    course_time_constant_s: float
    """T: the course error closes at 1/T."""
    look_ahead_m: float
    """L: the cross-track error is closed at a look-ahead distance of L."""


def lateral_gains(period_s: float, damping: float, speed_m_s: float) -> LateralGains:
    """T and L of the path-following law for a natural period and damping (module doc)."""
    return LateralGains(
        course_time_constant_s=period_s / (4.0 * math.pi * damping),
        look_ahead_m=max(LOOK_AHEAD_MIN_M, damping * speed_m_s * period_s / math.pi),
    )


@dataclass(frozen=True, slots=True)
class Path:
    """A horizontal path to follow: a point on it, its course there and its curvature."""

    point_ne_m: tuple[float, float]
    course_rad: float
    curvature_1_m: float = 0.0
    """Positive: the path turns right (clockwise seen from above)."""


def cross_track_m(path: Path, pos_ne_m: tuple[float, float]) -> float:
    """Signed distance of ``pos_ne_m`` from the path's tangent line, positive to its right."""
    dn = pos_ne_m[0] - path.point_ne_m[0]
    de = pos_ne_m[1] - path.point_ne_m[1]
    return -dn * math.sin(path.course_rad) + de * math.cos(path.course_rad)


def path_lateral_accel(
    path: Path,
    pos_ne_m: tuple[float, float],
    chi_rad: float,
    speed_m_s: float,
    gains: LateralGains,
) -> float:
    """The lateral acceleration (positive right) that follows ``path``."""
    e = cross_track_m(path, pos_ne_m)
    chi_desired = path.course_rad + math.atan(-e / gains.look_ahead_m)
    feed_forward = path.curvature_1_m * speed_m_s * speed_m_s
    return feed_forward + speed_m_s * wrap_pi(chi_desired - chi_rad) / gains.course_time_constant_s


def course_lateral_accel(
    course_rad: float, chi_rad: float, speed_m_s: float, gains: LateralGains
) -> float:
    """The lateral acceleration that turns onto ``course_rad`` (a heading hold)."""
    return speed_m_s * wrap_pi(course_rad - chi_rad) / gains.course_time_constant_s


def circle_path(
    center_ne_m: tuple[float, float],
    radius_m: float,
    clockwise: bool,
    pos_ne_m: tuple[float, float],
    chi_rad: float,
) -> Path:
    """The circle's tangent at the point nearest to ``pos_ne_m`` (from the centre itself:
    the point straight ahead)."""
    dn = pos_ne_m[0] - center_ne_m[0]
    de = pos_ne_m[1] - center_ne_m[1]
    r = math.hypot(dn, de)
    bearing = math.atan2(de, dn) if r > 1e-9 else chi_rad
    sign = 1.0 if clockwise else -1.0
    point = (
        center_ne_m[0] + radius_m * math.cos(bearing),
        center_ne_m[1] + radius_m * math.sin(bearing),
    )
    return Path(point, bearing + sign * math.pi / 2.0, sign / radius_m)


class Longitudinal(Protocol):
    """TECS-like settings of one emulated autopilot (``ArduPlaneEmulation`` and
    ``Px4Emulation`` are both)."""

    @property
    def speed_time_constant_s(self) -> float: ...
    @property
    def height_time_constant_s(self) -> float: ...
    @property
    def pitch_time_constant_s(self) -> float: ...
    @property
    def climb_rate_max_m_s(self) -> float: ...
    @property
    def sink_rate_max_m_s(self) -> float: ...
    @property
    def pitch_min_deg(self) -> float: ...
    @property
    def pitch_max_deg(self) -> float: ...


def speed_accel(v_m_s: float, target_m_s: float, tecs: Longitudinal, dt_s: float) -> float:
    """a_x: the speed follows its target through the speed lag."""
    return lag_rate(v_m_s, target_m_s, tecs.speed_time_constant_s, dt_s)


def pitch_accel(
    gamma_rad: float, gamma_target_rad: float, guard_m_s: float, tau_s: float, dt_s: float
) -> float:
    """a_y = -V gammadot: the flight-path angle follows its target through a lag."""
    return -guard_m_s * lag_rate(gamma_rad, gamma_target_rad, tau_s, dt_s)


def height_accel(
    height_target_m: float,
    height_m: float,
    gamma_rad: float,
    guard_m_s: float,
    tecs: Longitudinal,
    dt_s: float,
) -> float:
    """a_y of TECS holding ``height_target_m``: climb rate, then flight-path angle."""
    climb = climb_rate_m_s(
        height_target_m,
        height_m,
        tecs.height_time_constant_s,
        tecs.climb_rate_max_m_s,
        tecs.sink_rate_max_m_s,
    )
    gamma_target = max(
        math.radians(tecs.pitch_min_deg),
        min(math.radians(tecs.pitch_max_deg), gamma_for_climb(climb, guard_m_s)),
    )
    return pitch_accel(gamma_rad, gamma_target, guard_m_s, tecs.pitch_time_constant_s, dt_s)


@dataclass(frozen=True, slots=True)
class Bank:
    """The bank angle an emulated autopilot holds, and its rate over the last step."""

    roll_rad: float = 0.0
    roll_rate_rad_s: float = 0.0


def bank_step(bank: Bank, target_rad: float, tau_s: float, dt_s: float) -> Bank:
    """The bank after one step of the roll lag towards ``target_rad``."""
    new = lag(bank.roll_rad, target_rad, tau_s, dt_s)
    return Bank(new, (new - bank.roll_rad) / dt_s)


def turn_accel(bank_rad: float) -> float:
    """a_z of a coordinated level turn: ``V chidot = g tan(phi)``."""
    return G_M_S2 * math.tan(bank_rad)
