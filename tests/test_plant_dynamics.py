"""Eq. (1) kinematics and RK4: closed forms, an independent integrator, both implementations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from sitl_plant.dynamics import clip_accel, rk4_step, rk4_step_array, rk4_step_one

DT = 0.01


def integrate(
    state: list[float], accel: tuple[float, float, float], seconds: float, v_min: float = 0.5
) -> list[float]:
    for _ in range(round(seconds / DT)):
        state = rk4_step_one(state, accel, v_min, DT)
    return state


def eq1(v_min: float, accel: tuple[float, float, float]):  # type: ignore[no-untyped-def]
    a_x, a_y, a_z = accel

    def f(_t: float, s: np.ndarray) -> list[float]:
        v = max(s[3], 0.0)
        guard = max(s[3], v_min)
        return [
            v * math.cos(s[5]) * math.cos(s[4]),
            v * math.cos(s[5]) * math.sin(s[4]),
            -v * math.sin(s[5]),
            a_x,
            a_z / guard,
            -a_y / guard,
        ]

    return f


def test_straight_acceleration_is_exact() -> None:
    x, y, z, v, chi, g = integrate([1.0, 2.0, 3.0, 2.0, 0.0, 0.0], (0.5, 0.0, 0.0), 4.0)
    assert v == pytest.approx(4.0, abs=1e-12)
    assert x == pytest.approx(1.0 + 2.0 * 4.0 + 0.25 * 16.0, abs=1e-10)
    assert (y, z, chi, g) == pytest.approx((2.0, 3.0, 0.0, 0.0), abs=1e-12)


def test_level_turn_is_a_circle() -> None:
    v, a_z, seconds = 3.0, 1.5, 5.0
    omega = a_z / v
    x, y, z, speed, chi, g = integrate([0.0, 0.0, -10.0, v, 0.0, 0.0], (0.0, 0.0, a_z), seconds)
    assert chi == pytest.approx(omega * seconds, abs=1e-12)
    assert x == pytest.approx(v / omega * math.sin(chi), abs=1e-9)
    assert y == pytest.approx(v / omega * (1.0 - math.cos(chi)), abs=1e-9)
    assert (z, speed, g) == pytest.approx((-10.0, v, 0.0), abs=1e-12)


def test_climb_angle_grows_with_negative_a_y() -> None:
    # gammadot = -a_y / v: a negative a_y pitches up, and the UAV climbs (z decreases).
    _x, _y, z, _v, _chi, g = integrate([0.0, 0.0, 0.0, 2.0, 0.0, 0.0], (0.0, -0.2, 0.0), 1.0)
    assert g == pytest.approx(0.1, abs=1e-12)
    assert z < 0.0


def test_guard_at_zero_speed_and_speed_never_negative() -> None:
    state = integrate([0.0, 0.0, 0.0, 0.0, 0.0, 0.0], (0.0, 0.0, 1.0), 0.5, v_min=0.5)
    assert state[4] == pytest.approx(1.0, abs=1e-12)  # chidot = a_z / v_min
    assert state[0:3] == [0.0, 0.0, 0.0]
    braking = integrate([0.0, 0.0, 0.0, 0.3, 0.0, 0.0], (-5.0, 0.0, 0.0), 1.0)
    assert braking[3] == 0.0
    assert braking[0] >= 0.0


@settings(max_examples=25, deadline=None)
@given(
    st.floats(0.0, 20.0),
    st.floats(-math.pi, math.pi),
    st.floats(-0.6, 0.6),
    st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-5, 5)),
)
def test_matches_an_independent_adaptive_integrator(
    v: float, chi: float, g: float, accel: tuple[float, float, float]
) -> None:
    seconds = 1.0
    assume(min(v, v + accel[0] * seconds) > 0.6)  # away from the kinks at v = 0 and v_min
    start = [1.0, -2.0, 0.5, v, chi, g]
    ours = integrate(start, accel, seconds)
    ref = solve_ivp(eq1(0.5, accel), (0, seconds), start, rtol=1e-11, atol=1e-12)
    assert ours == pytest.approx(list(ref.y[:, -1]), abs=1e-7)


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 30), st.integers(0, 2**32 - 1))
def test_python_and_numpy_implementations_agree(n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    state = np.column_stack(
        [
            rng.uniform(-50, 50, (n, 3)),
            rng.uniform(0, 10, n),
            rng.uniform(-4, 4, n),
            rng.uniform(-1, 1, n),
        ]
    )
    accel = rng.uniform(-5, 5, (n, 3))
    v_min = np.full(n, 0.5)
    python = np.array(
        [rk4_step_one(list(s), tuple(a), 0.5, DT) for s, a in zip(state, accel, strict=True)]
    )
    assert np.allclose(rk4_step_array(state, accel, v_min, DT), python, rtol=0, atol=1e-12)
    assert np.allclose(rk4_step(state, accel, v_min, DT), python, rtol=0, atol=1e-12)


def test_clip_accel_bounds_each_axis_and_says_so() -> None:
    assert clip_accel((6.0, -7.0, 1.0), (5.0, 5.0, 5.0)) == ((5.0, -5.0, 1.0), True)
    assert clip_accel((1.0, 2.0, 3.0), (5.0, 5.0, 5.0)) == ((1.0, 2.0, 3.0), False)
