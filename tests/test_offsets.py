"""Issue 13: offsets in the reference's course frame (companion/offsets.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.offsets import (
    MAX_DIRECTION_STD_RATIO,
    ReferenceFrameOffset,
    course_filter_gain,
    course_of,
    filtered_courses,
    offset_rate,
    rotate_by,
    rotate_offset,
)

BEHIND_RIGHT = (-2.0, 3.0, -1.0)  # 2 m behind, 3 m right, 1 m above


def test_the_offset_turns_with_the_course_x_ahead_y_right_z_down() -> None:
    assert rotate_offset(BEHIND_RIGHT, 0.0) == pytest.approx((-2.0, 3.0, -1.0))
    # Flying east: ahead is east, right is south.
    assert rotate_offset(BEHIND_RIGHT, math.pi / 2) == pytest.approx((-3.0, -2.0, -1.0))
    # Flying south-west: behind is north-east, right is north-west.
    n, e, d = rotate_offset((-1.0, 1.0, 0.0), -3 * math.pi / 4)
    assert (n, e, d) == pytest.approx((math.sqrt(2.0), 0.0, 0.0), abs=1e-12)
    # Lengths are kept; the height never changes.
    for chi in np.linspace(-3, 3, 13):
        out = rotate_offset(BEHIND_RIGHT, float(chi))
        assert math.hypot(*out) == pytest.approx(math.hypot(*BEHIND_RIGHT))
        assert out[2] == -1.0


def test_arrays_turn_as_floats_do() -> None:
    chi = np.array([0.1, 1.0, -2.5])
    n, e, d = rotate_by(BEHIND_RIGHT, np.cos(chi), np.sin(chi))
    for k, c in enumerate(chi.tolist()):
        assert (n[k], e[k], d[k]) == pytest.approx(rotate_offset(BEHIND_RIGHT, c))
    assert np.shape(d) == (3,)


@pytest.mark.parametrize("chi", [0.0, 0.7, -2.0, 3.1])
def test_the_rate_is_the_derivative_of_the_turned_offset(chi: float) -> None:
    chi_dot, h = 0.4, 1e-6
    ahead = rotate_offset(BEHIND_RIGHT, chi + chi_dot * h)
    back = rotate_offset(BEHIND_RIGHT, chi - chi_dot * h)
    numeric = tuple((a - b) / (2 * h) for a, b in zip(ahead, back, strict=True))
    assert offset_rate(BEHIND_RIGHT, chi, chi_dot) == pytest.approx(numeric, abs=1e-7)


def test_a_course_only_from_a_velocity_whose_direction_is_known() -> None:
    assert course_of((1.0, 1.0, 5.0)) == pytest.approx(math.pi / 4)  # a dive turns nothing
    assert course_of((0.05, 0.0, 2.0)) is None  # no ground speed
    ground = math.hypot(1.2, 0.9)
    assert course_of((1.2, 0.9, 0.0), MAX_DIRECTION_STD_RATIO * ground) is not None
    assert course_of((1.2, 0.9, 0.0), MAX_DIRECTION_STD_RATIO * ground * 1.01) is None
    assert course_of((1.2, 0.9, 0.0), math.nan) is None


def test_the_filter_lags_the_course_and_its_rate_is_the_lag_over_the_time_constant() -> None:
    frame = ReferenceFrameOffset(course_filter_s=1.0)
    # No trusted velocity yet: the follower's own course turns the offset, no rate.
    first = frame.in_ned(BEHIND_RIGHT, (1.0, 0.0, 0.0), 5.0, 0.3, 0.0)
    assert first.offset_ned_m == pytest.approx(rotate_offset(BEHIND_RIGHT, 0.3))
    assert first.rate_ned_m_s == (0.0, 0.0, 0.0)
    # The first trusted course is taken as it is.
    at_north = frame.in_ned(BEHIND_RIGHT, (1.5, 0.0, 0.0), 0.01, 0.3, 0.0)
    assert at_north.offset_ned_m == pytest.approx(rotate_offset(BEHIND_RIGHT, 0.0))
    # A step to east, 0.1 s later: it moves the filter by 1 - exp(-0.1) of the gap.
    turned = frame.in_ned(BEHIND_RIGHT, (0.0, 1.5, 0.0), 0.01, 0.3, 0.1)
    chi_f = (1.0 - math.exp(-0.1)) * math.pi / 2
    assert turned.offset_ned_m == pytest.approx(rotate_offset(BEHIND_RIGHT, chi_f))
    assert turned.rate_ned_m_s == pytest.approx(
        offset_rate(BEHIND_RIGHT, chi_f, (math.pi / 2 - chi_f) / 1.0)
    )
    # Without a trusted velocity it holds the filtered course.
    held = frame.in_ned(BEHIND_RIGHT, (0.0, 1.5, 0.0), 10.0, 2.0, 0.2)
    assert held.offset_ned_m == pytest.approx(rotate_offset(BEHIND_RIGHT, chi_f))
    # After holding 0.5 s it moves by the whole time since the course it last took.
    later = frame.in_ned(BEHIND_RIGHT, (0.0, 1.5, 0.0), 0.01, 2.0, 0.7)
    chi_later = chi_f + (1.0 - math.exp(-0.6)) * (math.pi / 2 - chi_f)
    assert later.offset_ned_m == pytest.approx(rotate_offset(BEHIND_RIGHT, chi_later))
    frame.reset()
    assert frame.in_ned(BEHIND_RIGHT, (0.0, 0.0, 0.0), 0.0, -1.0, 0.01).offset_ned_m == (
        pytest.approx(rotate_offset(BEHIND_RIGHT, -1.0))
    )


def test_the_filter_takes_the_short_way_across_south() -> None:
    """From 170 deg to -170 deg is 20 degrees through 180, not 340 back through 0."""
    courses = filtered_courses([0.0, 10.0], [math.radians(170), math.radians(-170)], 1.0)
    assert abs(courses[1]) > math.radians(170)
    assert course_filter_gain(0.01, 0.0) == 1.0
    assert course_filter_gain(0.01, 1.0) == pytest.approx(1.0 - math.exp(-0.01))


def test_the_metrics_filter_is_the_companions() -> None:
    t = [k * 0.01 for k in range(300)]
    chi = [math.atan2(math.sin(0.8 * s), math.cos(0.8 * s)) for s in t]  # a full turn
    frame = ReferenceFrameOffset(course_filter_s=0.7)
    companion = []
    for k, c in enumerate(chi):
        vel = (math.cos(c), math.sin(c), 0.0)
        turned = frame.in_ned((1.0, 0.0, 0.0), vel, 0.0, 0.0, t[k])
        companion.append(math.atan2(turned.offset_ned_m[1], turned.offset_ned_m[0]))
    assert companion == pytest.approx(filtered_courses(t, chi, 0.7), abs=1e-12)
