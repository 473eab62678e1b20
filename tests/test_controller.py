"""The two-layer sliding-mode controller: pieces by hand, then closed loop on Eq. (1)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.controller import (
    ControllerGains,
    ControlOutput,
    FormationController,
    inner_references,
    level_flight_accel,
    outer_loop_u,
    saturate,
    step_leader,
    switching,
)
from companion.trajectory import PAPER_CASE_1, DesiredPath
from mavlink_dialect.telemetry import wrap_pi

Vec3 = tuple[float, float, float]
State = tuple[float, float, float, float, float, float]  # x, y, z, v, chi, gamma

DT = 0.01
V_MIN = 0.5
A_MAX = (5.0, 5.0, 5.0)
SCENARIO = ControllerGains(
    a_m_s=(1.5, 1.5, 1.5),
    rho_per_m=(1.0, 1.0, 1.0),
    k_per_s=(2.0, 2.0, 2.0),
    tau=(0.05, 0.05, 0.05),
    b=(0.5, 0.5, 0.5),
    rho_inner=(5.0, 5.0, 5.0),
    a_max_m_s2=A_MAX,
    v_min_m_s=V_MIN,
    dt_s=DT,
    differentiator_r_per_s=20.0,
)
# Differentiators that start on their first input report a zero derivative on
# the first step, which makes single steps computable by hand.
QUIET = dataclasses.replace(SCENARIO, differentiator_initialise_on_first_input=True)


def kinematics(s: State, a: Vec3) -> State:
    """Eq. (1) with the speed guard of docs/paper-notes.md."""
    _, _, _, v, chi, gamma = s
    guarded = max(v, V_MIN)
    return (
        v * math.cos(gamma) * math.cos(chi),
        v * math.cos(gamma) * math.sin(chi),
        -v * math.sin(gamma),
        a[0],
        a[2] / guarded,
        -a[1] / guarded,
    )


def rk4(s: State, a: Vec3, dt: float) -> State:
    def shifted(k: State, h: float) -> State:
        x, y, z, v, c, g = (si + h * ki for si, ki in zip(s, k, strict=True))
        return (x, y, z, v, c, g)

    k1 = kinematics(s, a)
    k2 = kinematics(shifted(k1, dt / 2), a)
    k3 = kinematics(shifted(k2, dt / 2), a)
    k4 = kinematics(shifted(k3, dt), a)
    x, y, z, v, c, g = (
        si + dt / 6 * (p + 2 * q + 2 * r + w)
        for si, p, q, r, w in zip(s, k1, k2, k3, k4, strict=True)
    )
    return (x, y, z, max(v, 0.0), wrap_pi(c), g)


def fly(
    start: State, reference: DesiredPath, offset: Vec3, duration_s: float, leader: bool
) -> tuple[list[float], list[ControlOutput]]:
    """Close the loop; returns the position error after each step and the outputs."""
    controller = FormationController(SCENARIO)
    s = start
    errors: list[float] = []
    outputs: list[ControlOutput] = []
    for k in range(round(duration_s / DT)):
        t = k * DT
        own = (s[0], s[1], s[2])
        if leader:
            out = step_leader(controller, reference, t, own, s[3], s[4], s[5])
        else:
            point = reference.at(t)
            out = controller.step(own, s[3], s[4], s[5], point.pos_ned_m, point.vel_ned_m_s, offset)
        outputs.append(out)
        s = rk4(s, out.accel_cmd_m_s2, DT)
        target = reference.position_ned_m(t + DT)
        errors.append(
            math.dist((s[0], s[1], s[2]), [p + o for p, o in zip(target, offset, strict=True)])
        )
    return errors, outputs


def assert_converged(errors: list[float], outputs: list[ControlOutput]) -> None:
    steps_per_s = round(1 / DT)
    assert errors[0] > 2.0  # it did start away from the reference
    assert max(errors[6 * steps_per_s :]) < 0.5
    assert max(errors[15 * steps_per_s :]) < 0.01
    for out in outputs:
        assert all(abs(a) <= m for a, m in zip(out.accel_cmd_m_s2, A_MAX, strict=True))
    # Saturation is a start-up matter only: later the law itself stays in bounds.
    assert any(any(o.saturated) for o in outputs[:steps_per_s])
    assert not any(any(o.saturated) for o in outputs[steps_per_s:])
    late = outputs[15 * steps_per_s :]
    assert max(abs(o.s_v_m_s) for o in late) < 0.05
    assert max(abs(o.s_chi_rad) for o in late) < 0.05
    assert max(abs(o.s_gamma_rad) for o in late) < 0.05


def test_leader_flies_onto_the_case_1_path_from_table_2() -> None:
    # UAV 1 of Table 2: (2, -2, 0), v = 0, chi = pi/3, gamma = 0.
    start: State = (2.0, -2.0, 0.0, 0.0, math.pi / 3, 0.0)
    errors, outputs = fly(start, PAPER_CASE_1, (0.0, 0.0, 0.0), 30.0, leader=True)
    assert_converged(errors, outputs)


def test_follower_takes_its_offset_behind_a_reference_on_the_case_1_path() -> None:
    # UAV 3 of Table 2: (2, -1, 0), v = 0, chi = pi/3, gamma = 0 -- 5.3 m from its slot.
    start: State = (2.0, -1.0, 0.0, 0.0, math.pi / 3, 0.0)
    errors, outputs = fly(start, PAPER_CASE_1, (-2.0, 2.0, 0.0), 30.0, leader=False)
    assert_converged(errors, outputs)


def test_outer_loop_pulls_towards_the_reference_on_each_axis() -> None:
    v_ref = (1.0, -2.0, 0.5)
    a, rho = (1.5, 1.0, 2.0), (1.0, 0.5, 3.0)
    # Own position ahead in north, behind in east, at the reference in down.
    error, u = outer_loop_u((3.0, -1.0, 4.0), (1.0, 2.0, 4.5), v_ref, (0.0, -1.0, -0.5), a, rho)
    assert error == pytest.approx((2.0, -2.0, 0.0))
    assert u == pytest.approx((1.0 - 1.5 * math.tanh(2.0), -2.0 + math.tanh(1.0), 0.5))
    assert u[0] < v_ref[0]
    assert u[1] > v_ref[1]


@given(st.floats(-1e6, 1e6), st.floats(0.1, 5.0), st.floats(0.1, 5.0))
def test_outer_loop_speed_stays_within_the_authority(e: float, a: float, rho: float) -> None:
    _, u = outer_loop_u(
        (e, 0.0, 0.0), (0.0, 0.0, 0.0), (3.0, 0.0, 0.0), (0.0, 0.0, 0.0), (a,) * 3, (rho,) * 3
    )
    assert abs(u[0] - 3.0) <= a * (1 + 1e-12)
    assert (u[0] - 3.0) * e <= 0.0


@pytest.mark.parametrize(
    ("u", "chi_d"),
    [
        ((1.0, 1.0, 0.0), math.pi / 4),
        ((-1.0, 1.0, 0.0), 3 * math.pi / 4),
        ((-1.0, -1.0, 0.0), -3 * math.pi / 4),
        ((1.0, -1.0, 0.0), -math.pi / 4),
        ((-2.0, 0.0, 0.0), math.pi),
        ((0.0, 3.0, 0.0), math.pi / 2),
    ],
)
def test_course_reference_is_four_quadrant(u: Vec3, chi_d: float) -> None:
    v_d, chi, gamma = inner_references(u, 9.0, 9.0)
    assert v_d == pytest.approx(math.hypot(u[0], u[1]))
    assert chi == pytest.approx(chi_d)
    assert gamma == 0.0


def test_flight_path_reference_is_positive_climbing() -> None:
    # NED: u3 < 0 is upwards.
    v_d, chi_d, gamma_d = inner_references((3.0, 0.0, -3.0), 0.0, 0.0)
    assert (v_d, chi_d, gamma_d) == pytest.approx((3 * math.sqrt(2), 0.0, math.pi / 4))
    assert inner_references((0.0, -1.0, math.sqrt(3)), 0.0, 0.0)[2] == pytest.approx(-math.pi / 3)


@given(st.floats(-50, 50), st.floats(-50, 50), st.floats(-50, 50))
def test_inner_references_reproduce_u(u1: float, u2: float, u3: float) -> None:
    v_d, chi_d, gamma_d = inner_references((u1, u2, u3), 0.0, 0.0)
    if math.hypot(u1, u2) < 1e-6:
        return
    back = (
        v_d * math.cos(gamma_d) * math.cos(chi_d),
        v_d * math.cos(gamma_d) * math.sin(chi_d),
        -v_d * math.sin(gamma_d),
    )
    assert back == pytest.approx((u1, u2, u3), abs=1e-9)


def test_directionless_u_holds_the_previous_angles() -> None:
    assert inner_references((0.0, 0.0, 0.0), 1.0, -0.2) == (0.0, 1.0, -0.2)
    v_d, chi_d, gamma_d = inner_references((0.0, 0.0, -2.0), 1.0, -0.2)
    assert (v_d, chi_d) == (2.0, 1.0)
    assert gamma_d == pytest.approx(math.pi / 2)


def test_controller_holds_own_angles_then_the_last_direction() -> None:
    c = FormationController(QUIET)
    # At the reference with a still reference: u = 0, nothing was ever held.
    first = c.step((0.0, 0.0, 0.0), 1.0, 0.7, 0.1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0,) * 3)
    assert (first.v_d_m_s, first.chi_d_rad, first.gamma_d_rad) == (0.0, 0.7, 0.1)
    assert (first.s_chi_rad, first.s_gamma_rad) == (0.0, 0.0)
    moving = c.step((0.0, 0.0, 0.0), 1.0, 0.7, 0.1, (0.0, 0.0, 0.0), (0.0, 2.0, 0.0), (0.0,) * 3)
    assert moving.chi_d_rad == pytest.approx(math.pi / 2)
    still = c.step((0.0, 0.0, 0.0), 1.0, 0.7, 0.1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0,) * 3)
    assert (still.chi_d_rad, still.gamma_d_rad) == pytest.approx((math.pi / 2, 0.0))


def test_switching_function() -> None:
    assert [switching(s, None) for s in (-3.0, -1e-12, 0.0, 1e-12, 2.0)] == [-1, -1, 0, 1, 1]
    assert [switching(s, 0.1) for s in (-3.0, -0.05, 0.0, 0.02, 2.0)] == pytest.approx(
        [-1.0, -0.5, 0.0, 0.2, 1.0]
    )


def test_saturation_clips_each_axis_and_flags_it() -> None:
    cmd = saturate((6.0, -2.0, -7.5), (5.0, 1.0, 8.0))
    assert cmd.accel_cmd_m_s2 == (5.0, -1.0, -7.5)
    assert cmd.accel_unsaturated_m_s2 == (6.0, -2.0, -7.5)
    assert cmd.saturated == (True, True, False)


DISTINCT = dataclasses.replace(
    QUIET,
    k_per_s=(1.0, 2.0, 3.0),
    tau=(0.1, 0.2, 0.3),
    b=(0.4, 0.5, 0.6),
    rho_inner=(4.0, 5.0, 6.0),
    a_max_m_s2=(50.0, 50.0, 50.0),
)


@pytest.mark.parametrize("speed", [3.0, 0.2])
def test_one_step_by_hand_with_the_index_convention(speed: float) -> None:
    # Reference overhead-level ahead: u = v_ref = (2, 0, 0) so v_d = 2, chi_d = 0,
    # gamma_d = 0 and (quiet differentiators) zero derivative estimates.
    c = FormationController(DISTINCT)
    chi, gamma = 0.1, -0.05
    out = c.step((0.0, 0.0, 0.0), speed, chi, gamma, (0.0, 0.0, 0.0), (2.0, 0.0, 0.0), (0.0,) * 3)
    assert (out.v_d_m_s, out.chi_d_rad, out.gamma_d_rad) == (2.0, 0.0, 0.0)
    assert (out.v_d_dot_m_s2, out.chi_d_dot_rad_s, out.gamma_d_dot_rad_s) == (0.0, 0.0, 0.0)
    s_v = speed - 2.0
    assert (out.s_v_m_s, out.s_chi_rad, out.s_gamma_rad) == pytest.approx((s_v, chi, gamma))
    guarded = max(speed, V_MIN)
    sgn_v = math.copysign(1.0, s_v)
    expected = (
        -1.0 * s_v - 0.1 * sgn_v - 0.4 * math.tanh(4.0 * s_v),
        -guarded * (-2.0 * gamma + 0.2 - 0.5 * math.tanh(5.0 * gamma)),
        guarded * (-3.0 * chi - 0.3 - 0.6 * math.tanh(6.0 * chi)),
    )
    assert out.accel_unsaturated_m_s2 == pytest.approx(expected)
    assert out.accel_cmd_m_s2 == out.accel_unsaturated_m_s2
    assert out.saturated == (False, False, False)
    # V cancels in Eq. (1): the rates the plant will apply are the sliding dynamics.
    assert out.accel_cmd_m_s2[2] / guarded == pytest.approx(
        -3.0 * chi - 0.3 - 0.6 * math.tanh(6.0 * chi)
    )
    assert -out.accel_cmd_m_s2[1] / guarded == pytest.approx(
        -2.0 * gamma + 0.2 - 0.5 * math.tanh(5.0 * gamma)
    )


def test_course_surface_is_wrapped() -> None:
    c = FormationController(QUIET)
    # Reference course just left of south, own course just right of it.
    out = c.step(
        (0.0, 0.0, 0.0), 2.0, -math.pi + 0.1, 0.0, (0.0, 0.0, 0.0), (-2.0, 0.2, 0.0), (0.0,) * 3
    )
    assert out.s_chi_rad == pytest.approx(wrap_pi(-math.pi + 0.1 - math.atan2(0.2, -2.0)))
    assert abs(out.s_chi_rad) < 0.3
    assert out.accel_cmd_m_s2[2] < 0.0  # turn left, the short way


def test_boundary_layer_softens_the_switching_term() -> None:
    layered = dataclasses.replace(DISTINCT, boundary_layer=(0.1, 0.1, 0.1))
    chi = 0.01
    sign_out = FormationController(DISTINCT).step(
        (0.0, 0.0, 0.0), 2.0, chi, 0.0, (0.0, 0.0, 0.0), (2.0, 0.0, 0.0), (0.0,) * 3
    )
    layer_out = FormationController(layered).step(
        (0.0, 0.0, 0.0), 2.0, chi, 0.0, (0.0, 0.0, 0.0), (2.0, 0.0, 0.0), (0.0,) * 3
    )
    smooth = -3.0 * chi - 0.6 * math.tanh(6.0 * chi)
    assert sign_out.accel_cmd_m_s2[2] == pytest.approx(2.0 * (smooth - 0.3))
    assert layer_out.accel_cmd_m_s2[2] == pytest.approx(2.0 * (smooth - 0.3 * chi / 0.1))


def test_saturated_step_reports_both_commands() -> None:
    c = FormationController(QUIET)
    # From rest, far behind: speed demand saturates a_x.
    out = c.step((-50.0, 0.0, 0.0), 0.0, 0.0, 0.0, (0.0, 0.0, 0.0), (20.0, 0.0, 0.0), (0.0,) * 3)
    assert out.accel_unsaturated_m_s2[0] > A_MAX[0]
    assert out.accel_cmd_m_s2[0] == A_MAX[0]
    assert out.saturated[0]


def test_leader_helper_is_the_step_on_the_path() -> None:
    a, b = FormationController(SCENARIO), FormationController(SCENARIO)
    for k in range(5):
        t = 0.37 + k * DT
        p = PAPER_CASE_1.at(t)
        via_helper = step_leader(a, PAPER_CASE_1, t, (1.0, 2.0, 3.0), 1.2, 0.4, 0.1)
        direct = b.step((1.0, 2.0, 3.0), 1.2, 0.4, 0.1, p.pos_ned_m, p.vel_ned_m_s, (0.0,) * 3)
        assert via_helper == direct


def test_reset_restarts_the_differentiators() -> None:
    c = FormationController(SCENARIO)
    args = ((0.0, 0.0, 0.0), 1.0, 0.2, 0.0, (1.0, 1.0, 0.0), (1.0, 0.0, 0.0), (0.0,) * 3)
    first = c.step(*args)
    c.step(*args)
    c.reset()
    assert c.step(*args) == first


def test_level_flight_commands_by_hand() -> None:
    cmd = level_flight_accel(
        8.0, 0.1, 10.0, (5.0, 5.0, 5.0), V_MIN, k_speed_per_s=0.5, k_gamma_per_s=2.0
    )
    assert cmd.accel_cmd_m_s2 == pytest.approx((1.0, 2.0 * 8.0 * 0.1, 0.0))
    slow = level_flight_accel(0.0, -0.3, 10.0, (5.0, 5.0, 5.0), V_MIN)
    assert slow.accel_unsaturated_m_s2 == pytest.approx((10.0, -0.3 * V_MIN, 0.0))
    assert slow.accel_cmd_m_s2[0] == 5.0
    assert slow.saturated == (True, False, False)


def test_level_flight_settles_at_cruise_on_the_same_course() -> None:
    s: State = (0.0, 0.0, 0.0, 3.0, 2.0, 0.4)
    for _ in range(round(15 / DT)):
        cmd = level_flight_accel(s[3], s[5], 10.0, A_MAX, V_MIN)
        assert all(abs(a) <= m for a, m in zip(cmd.accel_cmd_m_s2, A_MAX, strict=True))
        s = rk4(s, cmd.accel_cmd_m_s2, DT)
    assert s[3] == pytest.approx(10.0, abs=1e-3)
    assert s[4] == pytest.approx(2.0, abs=1e-12)
    assert s[5] == pytest.approx(0.0, abs=1e-3)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("a_m_s", (1.0, -1.0, 1.0)),
        ("tau", (0.0, math.nan, 0.0)),
        ("a_max_m_s2", (5.0, 0.0, 5.0)),
        ("v_min_m_s", 0.0),
        ("boundary_layer", (0.1, 0.0, 0.1)),
    ],
)
def test_gains_are_validated(field: str, value: Any) -> None:
    with pytest.raises(ValueError, match=field):
        dataclasses.replace(SCENARIO, **{field: value})
