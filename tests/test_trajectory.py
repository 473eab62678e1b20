"""The desired path: series derivatives, the chain rule, the paper's cases."""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.trajectory import PAPER_CASE_1, PAPER_CASE_2, DesiredPath, Harmonic, Series

coefficient = st.floats(-3.0, 3.0)
harmonic = st.builds(Harmonic, st.floats(-5.0, 5.0), st.floats(-2.0, 2.0), st.floats(-4.0, 4.0))
series = st.builds(
    Series,
    poly=st.lists(coefficient, max_size=5).map(tuple),
    sines=st.lists(harmonic, max_size=3).map(tuple),
    cosines=st.lists(harmonic, max_size=3).map(tuple),
)
paths = st.builds(DesiredPath, series, series, series)
point = st.floats(-3.0, 3.0)


def central(fn: Callable[[float], float], s: float, h: float = 1e-5) -> float:
    return (fn(s + h) - fn(s - h)) / (2.0 * h)


def test_polynomial_and_its_derivatives_by_hand() -> None:
    p = Series.of(poly=(1.0, -2.0, 3.0, 0.5))  # 1 - 2s + 3s^2 + 0.5s^3
    s = 2.0
    assert p.jet(s) == pytest.approx((1 - 4 + 12 + 4, -2 + 12 + 6, 6 + 6, 3))


def test_harmonics_by_hand() -> None:
    s = 0.7
    sine = Series.of(sines=[(2.0, 3.0, 0.25)])
    arg = 3.0 * s + 0.25
    assert sine.jet(s) == pytest.approx(
        (2 * math.sin(arg), 6 * math.cos(arg), -18 * math.sin(arg), -54 * math.cos(arg))
    )
    cosine = Series.of(cosines=[(2.0, 3.0, 0.25)])
    assert cosine.jet(s) == pytest.approx(
        (2 * math.cos(arg), -6 * math.sin(arg), -18 * math.cos(arg), 54 * math.sin(arg))
    )


def test_empty_series_is_zero() -> None:
    assert Series().jet(1.3) == (0.0, 0.0, 0.0, 0.0)


def test_series_is_immutable_and_hashable() -> None:
    a = Series(poly=[1.0, 2.0], sines=[Harmonic(1.0, 0.5)])  # type: ignore[arg-type]
    assert a.poly == (1.0, 2.0)
    assert hash(a) == hash(Series.of(poly=(1.0, 2.0), sines=[(1.0, 0.5)]))


def test_non_finite_coefficients_are_refused() -> None:
    with pytest.raises(ValueError, match="finite"):
        Series.of(poly=(1.0, math.nan))
    with pytest.raises(ValueError, match="finite"):
        Series.of(sines=[(1.0, math.inf)])


@given(series, point)
def test_series_derivatives_match_finite_differences(f: Series, s: float) -> None:
    assert f.first(s) == pytest.approx(central(f.value, s), abs=1e-5)
    assert f.second(s) == pytest.approx(central(f.first, s), abs=1e-5)
    assert f.third(s) == pytest.approx(central(f.second, s), abs=1e-5)


@given(paths, point)
def test_path_velocity_and_acceleration_are_the_time_derivatives(
    path: DesiredPath, t: float
) -> None:
    h = 1e-5
    ahead, behind = path.position_ned_m(t + h), path.position_ned_m(t - h)
    fd_vel = tuple((a - b) / (2 * h) for a, b in zip(ahead, behind, strict=True))
    scale = 1.0 + max(abs(v) for v in fd_vel)
    assert path.velocity_ned_m_s(t) == pytest.approx(fd_vel, abs=1e-4 * scale)
    v_ahead, v_behind = path.velocity_ned_m_s(t + h), path.velocity_ned_m_s(t - h)
    fd_acc = tuple((a - b) / (2 * h) for a, b in zip(v_ahead, v_behind, strict=True))
    scale = 1.0 + max(abs(a) for a in fd_acc)
    assert path.acceleration_ned_m_s2(t) == pytest.approx(fd_acc, abs=1e-4 * scale)


@given(paths, point)
def test_at_agrees_with_the_single_queries(path: DesiredPath, t: float) -> None:
    p = path.at(t)
    assert p.time_s == t
    assert p.pos_ned_m == pytest.approx(path.position_ned_m(t))
    assert p.vel_ned_m_s == pytest.approx(path.velocity_ned_m_s(t))
    assert p.accel_ned_m_s2 == pytest.approx(path.acceleration_ned_m_s2(t))


@pytest.mark.parametrize("t", [0.0, 1.0, math.pi, 7.5])
def test_paper_case_1_by_hand(t: float) -> None:
    # [t, sin(0.5x) + 0.5x + 0.5, x] with x = t.
    p = PAPER_CASE_1.at(t)
    assert p.pos_ned_m == pytest.approx((t, math.sin(0.5 * t) + 0.5 * t + 0.5, t))
    assert p.vel_ned_m_s == pytest.approx((1.0, 0.5 * math.cos(0.5 * t) + 0.5, 1.0))
    assert p.accel_ned_m_s2 == pytest.approx((0.0, -0.25 * math.sin(0.5 * t), 0.0), abs=1e-12)


@pytest.mark.parametrize("t", [0.0, 1.0, math.pi, 7.5])
def test_paper_case_2_by_hand(t: float) -> None:
    # [t, 5 sin(0.5x), 5 cos(0.5x) + 0.5x] with x = t.
    p = PAPER_CASE_2.at(t)
    c, s = math.cos(0.5 * t), math.sin(0.5 * t)
    assert p.pos_ned_m == pytest.approx((t, 5 * s, 5 * c + 0.5 * t))
    assert p.vel_ned_m_s == pytest.approx((1.0, 2.5 * c, -2.5 * s + 0.5))
    assert p.accel_ned_m_s2 == pytest.approx((0.0, -1.25 * s, -1.25 * c), abs=1e-12)


def test_chain_rule_with_a_non_uniform_time_law() -> None:
    # f = t^2: x'' = 2, so y'' = f'' g' + f'^2 g'' is not just g''.
    path = DesiredPath(
        x_of_t=Series.of(poly=(0.0, 0.0, 1.0)),
        y_of_x=Series.of(poly=(0.0, 0.0, 1.0)),
        z_of_x=Series.of(poly=(0.0, 3.0)),
    )
    t = 1.5
    # y = t^4, z = 3 t^2.
    assert path.position_ned_m(t) == pytest.approx((t**2, t**4, 3 * t**2))
    assert path.velocity_ned_m_s(t) == pytest.approx((2 * t, 4 * t**3, 6 * t))
    assert path.acceleration_ned_m_s2(t) == pytest.approx((2.0, 12 * t**2, 6.0))
