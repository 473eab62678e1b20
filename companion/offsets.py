"""Formation offsets that turn with the reference (issue 13): pure math.

``offset_frame: ned`` (the paper's) gives the offset in NED: the slot does not turn
with the reference. ``offset_frame: reference_velocity`` gives it in the frame of
the reference's course: x ahead, y to its right, z down. The frame turns with
the course over the ground only, not with the flight-path angle: a slot beside
or behind the reference stays at its height when the reference climbs or dives
(a frame that pitched with it would lift a slot 3 m behind by 3 sin(gamma) m).
In NED the offset is ``R(chi_f) o``::

    north = o_x cos chi_f - o_y sin chi_f
    east  = o_x sin chi_f + o_y cos chi_f
    down  = o_z

**The course is filtered.** ``chi_f`` follows the reference's course
``chi = atan2(v_e, v_n)`` through a first-order lag of time constant
``course_filter_s`` (default 1 s), discretised exactly for each step:
``chi_f += (1 - exp(-dt / T)) wrap(chi - chi_f)``. Every correction a reference
makes (a 20-degree swerve to close a gap) would otherwise swing its followers'
slots by 20 degrees of arc -- 1.2 m at 3.6 m -- and down a chain each follower
would chase the swerves of all above it; the lag passes the formation's turns
on and smooths the swerves away. The slot's velocity follows from the same
filter, ``d/dt R(chi_f) o = dR/dchi o chi_f_dot`` with ``chi_f_dot = wrap(chi -
chi_f) / T``, and the companion adds it to the reference's velocity in the
outer loop: a slot on the outside of a turn is flown at the speed it needs
rather than chased, with no acceleration estimate needed. The metrics' desired
positions apply the same filter to the reference's true course
(``formation/metrics.py``).

The direction must be known before it turns anything: a new track's velocity is
a guess (``initial_velocity_sigma_m_s``), and a 3.6 m offset turned by a wrong 60
degrees is a 3.6 m error the follower would fly into. So the reference's course
enters the filter only while its velocity estimate is good -- the 1-sigma of the
velocity (sqrt of the covariance's velocity trace) at most
``MAX_DIRECTION_STD_RATIO`` of its ground speed, and that speed at least
``MIN_SPEED_M_S``; otherwise the filter holds. It starts at the first course it
is given; before any, the follower's own course stands in (in formation the two
are the same).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple, TypeVar

Vec3 = tuple[float, float, float]
T = TypeVar("T", float, Any)

MIN_SPEED_M_S = 0.1
"""A reference slower than this over the ground has no course to turn the offset by."""
MAX_DIRECTION_STD_RATIO = 0.25
"""The reference's velocity sets the course only while its 1-sigma is at most this
fraction of its ground speed (about 14 degrees)."""


class RotatedOffset(NamedTuple):
    offset_ned_m: Vec3
    """The offset in NED, m."""
    rate_ned_m_s: Vec3
    """Its time derivative as the reference turns, NED m/s."""


def rotate_by(offset_m: Vec3, cos_chi: T, sin_chi: T) -> tuple[T, T, T]:
    """``R(chi) o`` from the course's cosine and sine: floats, or numpy arrays of them
    for a whole trace (``formation/metrics.py``); z is unchanged (times one, so an
    array stays an array)."""
    o_x, o_y, o_z = offset_m
    return (
        o_x * cos_chi - o_y * sin_chi,
        o_x * sin_chi + o_y * cos_chi,
        o_z + 0.0 * cos_chi,
    )


def rotate_offset(offset_m: Vec3, chi_rad: float) -> Vec3:
    """``R(chi) o``: an offset in a course frame (x ahead, y right, z down) in NED."""
    return rotate_by(offset_m, math.cos(chi_rad), math.sin(chi_rad))


def offset_rate(offset_m: Vec3, chi_rad: float, chi_dot_rad_s: float) -> Vec3:
    """``d/dt R(chi) o`` for the frame turning at ``chi_dot``, NED m/s."""
    o_x, o_y, _ = offset_m
    c, s = math.cos(chi_rad), math.sin(chi_rad)
    return (
        (-o_x * s - o_y * c) * chi_dot_rad_s,
        (o_x * c - o_y * s) * chi_dot_rad_s,
        0.0,
    )


def course_of(vel_ned_m_s: Vec3, vel_std_m_s: float = 0.0) -> float | None:
    """The course of a velocity; None below ``MIN_SPEED_M_S`` over the ground or with a
    1-sigma ``vel_std_m_s`` above ``MAX_DIRECTION_STD_RATIO`` of it (no direction)."""
    v_n, v_e, _ = vel_ned_m_s
    ground = math.hypot(v_n, v_e)
    if ground < MIN_SPEED_M_S or not vel_std_m_s <= MAX_DIRECTION_STD_RATIO * ground:
        return None
    return math.atan2(v_e, v_n)


def course_filter_gain(dt_s: float, course_filter_s: float) -> float:
    """The first-order lag's gain over one step: ``1 - exp(-dt / T)`` (1 for T = 0)."""
    return 1.0 if course_filter_s <= 0.0 else -math.expm1(-dt_s / course_filter_s)


def wrap(angle_rad: float) -> float:
    """Into [-pi, pi)."""
    return (angle_rad + math.pi) % math.tau - math.pi


class ReferenceFrameOffset:
    """One follower's offset in its reference's filtered course frame."""

    __slots__ = ("_chi_f_rad", "_filter_s", "_time_s")

    def __init__(self, course_filter_s: float) -> None:
        self._filter_s = course_filter_s
        self._chi_f_rad: float | None = None
        self._time_s: float | None = None

    def reset(self) -> None:
        """Forget the filtered course: a new reference, or a new track of it (a course
        held from before a loss would turn the offset by where the reference was
        heading then)."""
        self._chi_f_rad = None
        self._time_s = None

    def in_ned(
        self,
        offset_m: Vec3,
        ref_vel_ned_m_s: Vec3,
        vel_std_m_s: float,
        own_chi_rad: float,
        time_s: float,
    ) -> RotatedOffset:
        """Advance the filter to ``time_s`` (by the time since it last took a course) with
        the reference's estimated velocity (its 1-sigma ``vel_std_m_s``); the offset and
        its rate in NED. ``own_chi_rad``, the follower's own course, stands in before
        the reference's is known."""
        chi = course_of(ref_vel_ned_m_s, vel_std_m_s)
        chi_f = self._chi_f_rad
        rate: Vec3 = (0.0, 0.0, 0.0)
        if chi is not None:
            if chi_f is None or self._time_s is None:
                chi_f = chi
            else:
                gap = wrap(chi - chi_f)
                dt_s = max(0.0, time_s - self._time_s)
                chi_f = wrap(chi_f + course_filter_gain(dt_s, self._filter_s) * gap)
                if self._filter_s > 0.0:
                    rate = offset_rate(offset_m, chi_f, wrap(chi - chi_f) / self._filter_s)
            self._chi_f_rad = chi_f
            self._time_s = time_s
        return RotatedOffset(rotate_offset(offset_m, own_chi_rad if chi_f is None else chi_f), rate)


def filtered_courses(
    t_s: Sequence[float], chi_rad: Sequence[float], course_filter_s: float
) -> list[float]:
    """The filter of :class:`ReferenceFrameOffset` over a whole trace of courses (the
    metrics' rule), started at the first."""
    out: list[float] = []
    chi_f = 0.0
    last_t = 0.0
    for k, (t, chi) in enumerate(zip(t_s, chi_rad, strict=True)):
        if k == 0:
            chi_f = wrap(chi)
        else:
            gain = course_filter_gain(t - last_t, course_filter_s)
            chi_f = wrap(chi_f + gain * wrap(chi - chi_f))
        last_t = t
        out.append(chi_f)
    return out
