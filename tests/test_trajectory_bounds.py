"""The trajectory-bounds check: exact inverse kinematics, sufficient bounds, verdicts."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.trajectory import PAPER_CASE_1, PAPER_CASE_2, DesiredPath, Harmonic, Series
from formation.trajectory_bounds import check_trajectory_bounds, required_accel_m_s2

Vec3 = tuple[float, float, float]
A_MAX = (5.0, 5.0, 5.0)


def flight_state(path: DesiredPath, t: float) -> tuple[float, float, float]:
    """Eq. (1) read backwards: ``(v, chi, gamma)`` of the path velocity (Eqs. 12-14)."""
    vx, vy, vz = path.velocity_ned_m_s(t)
    return (
        math.sqrt(vx * vx + vy * vy + vz * vz),
        math.atan2(vy, vx),
        -math.atan2(vz, math.hypot(vx, vy)),
    )


def finite_difference_inputs(path: DesiredPath, t: float, h: float = 1e-5) -> Vec3:
    """``a_x = vdot``, ``a_y = -v gammadot``, ``a_z = v chidot`` by central differences."""
    v, _, _ = flight_state(path, t)
    v_a, chi_a, gamma_a = flight_state(path, t + h)
    v_b, chi_b, gamma_b = flight_state(path, t - h)
    chi_dot = math.remainder(chi_a - chi_b, 2 * math.pi) / (2 * h)
    return ((v_a - v_b) / (2 * h), -v * (gamma_a - gamma_b) / (2 * h), v * chi_dot)


harmonic = st.builds(Harmonic, st.floats(-3.0, 3.0), st.floats(-1.5, 1.5), st.floats(-3.0, 3.0))
shape = st.builds(
    Series,
    poly=st.lists(st.floats(-1.0, 1.0), max_size=3).map(tuple),
    sines=st.lists(harmonic, max_size=2).map(tuple),
    cosines=st.lists(harmonic, max_size=2).map(tuple),
)
# Time laws whose speed never passes through zero: f' = c1 + small wiggle, c1 != 0.
time_law = st.builds(
    lambda c1, amp, k: Series.of(poly=(0.0, c1), sines=[(amp, k)]),
    st.one_of(st.floats(0.5, 4.0), st.floats(-4.0, -0.5)),
    st.floats(-0.2, 0.2),
    st.floats(0.1, 1.0),
)
paths = st.builds(DesiredPath, time_law, shape, shape)


@given(paths, st.floats(0.0, 10.0))
def test_exact_inputs_match_finite_differences_of_the_kinematics(
    path: DesiredPath, t: float
) -> None:
    exact = required_accel_m_s2(path, t)
    fd = finite_difference_inputs(path, t)
    scale = 1.0 + max(abs(a) for a in fd)
    assert exact == pytest.approx(fd, abs=1e-4 * scale)


def test_signs_by_hand_on_a_level_right_turn_and_a_pull_up() -> None:
    # Flying north at 2 m/s along y = 0.1 x^2: curving east, a right turn.
    turn = DesiredPath(Series.of(poly=(0.0, 2.0)), Series.of(poly=(0.0, 0.0, 0.1)), Series())
    a_x, a_y, a_z = required_accel_m_s2(turn, 0.0)
    assert (a_x, a_y) == pytest.approx((0.0, 0.0))
    assert a_z == pytest.approx(2.0**2 * 0.2)  # v^2 kappa, positive = right
    # Along z = -0.1 x^2 (down is positive): climbing ever more steeply, a
    # pull-up; gammadot > 0 needs a_y < 0 since gammadot = -a_y / v.
    pull_up = DesiredPath(Series.of(poly=(0.0, 2.0)), Series(), Series.of(poly=(0.0, 0.0, -0.1)))
    a_x, a_y, a_z = required_accel_m_s2(pull_up, 0.0)
    assert (a_x, a_z) == pytest.approx((0.0, 0.0))
    assert a_y == pytest.approx(-(2.0**2) * 0.2)


def test_speeding_up_on_a_straight_line_is_pure_a_x() -> None:
    # x = t^2 along the diagonal y = x, z = -x: |p'| = 2 t sqrt(3).
    line = DesiredPath(
        Series.of(poly=(0.0, 0.0, 1.0)), Series.of(poly=(0.0, 1.0)), Series.of(poly=(0.0, -1.0))
    )
    assert required_accel_m_s2(line, 1.3) == pytest.approx((2 * math.sqrt(3), 0.0, 0.0))


def test_case_1_numbers_and_verdict() -> None:
    result = check_trajectory_bounds(PAPER_CASE_1, 30.0, A_MAX)
    # g' = 0.5 cos(0.5 x) + 0.5, g'' = -0.25 sin(0.5 x); h' = 1, h'' = 0; f' = 1.
    assert result.lambda1 == pytest.approx(1.0)
    assert result.lambda2 == pytest.approx(0.25, rel=1e-4)
    assert (result.mu1, result.mu2) == pytest.approx((1.0, 0.0))
    assert (result.sup_f_dot_m_s, result.sup_f_ddot_m_s2) == pytest.approx((1.0, 0.0))
    assert result.sufficient_bound_m_s2 == pytest.approx(
        (0.25, 0.25, math.sqrt(3) * 0.25), rel=1e-4
    )
    assert result.sufficient_condition_holds
    assert result.flyable
    for bound, need in zip(result.sufficient_bound_m_s2, result.max_required_m_s2, strict=True):
        assert need <= bound


def test_case_2_is_flyable_though_the_sufficient_condition_fails() -> None:
    result = check_trajectory_bounds(PAPER_CASE_2, 30.0, A_MAX)
    # g' = 2.5 cos, g'' = -1.25 sin; h' = -2.5 sin + 0.5, h'' = -1.25 cos.
    assert (result.lambda1, result.lambda2) == pytest.approx((2.5, 1.25), rel=1e-4)
    assert (result.mu1, result.mu2) == pytest.approx((3.0, 1.25), rel=1e-4)
    assert result.flyable
    assert all(need < 5.0 for need in result.max_required_m_s2)
    assert not result.sufficient_condition_holds
    assert result.sufficient_within_limits == (False, False, False)
    for bound, need in zip(result.sufficient_bound_m_s2, result.max_required_m_s2, strict=True):
        assert need <= bound


def test_an_aggressive_path_is_not_flyable() -> None:
    # 3 m/s along a 20 m amplitude weave of 3 m wavelength: lateral ~ v^2 A k^2 ~ 790 m/s^2.
    weave = DesiredPath(
        Series.of(poly=(0.0, 3.0)), Series.of(sines=[(20.0, 2.0)]), Series.of(poly=(0.0, 0.1))
    )
    result = check_trajectory_bounds(weave, 10.0, A_MAX)
    assert not result.flyable
    assert not result.required_within_limits[2]
    assert result.max_required_m_s2[2] > 5.0
    assert not result.sufficient_condition_holds


def test_the_maximum_is_found_where_it_is() -> None:
    # f = t: a_z = S g'' / (1 + g'^2) with g = sin x peaks at |g''| = 1, g' = 0: x = pi/2.
    path = DesiredPath(Series.of(poly=(0.0, 1.0)), Series.of(sines=[(1.0, 1.0)]), Series())
    result = check_trajectory_bounds(path, 3.0, A_MAX, step_s=1e-3)
    assert result.max_required_m_s2[2] == pytest.approx(1.0, rel=1e-6)
    assert result.time_of_max_required_s[2] == pytest.approx(math.pi / 2, abs=2e-3)


@settings(max_examples=40, deadline=None)
@given(paths, st.floats(1.0, 8.0))
def test_sufficient_bounds_dominate_the_exact_requirement(
    path: DesiredPath, duration: float
) -> None:
    result = check_trajectory_bounds(path, duration, A_MAX, step_s=0.02)
    for bound, need in zip(result.sufficient_bound_m_s2, result.max_required_m_s2, strict=True):
        assert need <= bound * (1 + 1e-9) + 1e-12
    if result.sufficient_condition_holds:
        assert result.flyable


@pytest.mark.parametrize(
    ("duration", "a_max", "step", "match"),
    [
        (0.0, A_MAX, 0.01, "duration"),
        (1.0, (5.0, 0.0, 5.0), 0.01, "a_max"),
        (1.0, A_MAX, 0.0, "step"),
    ],
)
def test_arguments_are_validated(duration: float, a_max: Vec3, step: float, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        check_trajectory_bounds(PAPER_CASE_1, duration, a_max, step_s=step)
