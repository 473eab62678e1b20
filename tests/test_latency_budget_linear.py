"""The linear latency budget: the exact delay margin against closed forms and a direct
simulation of the delay equation, and the LMI bound below it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from formation.latency_budget_exact import exact_margin_s, quasi_polynomial
from formation.latency_budget_lmi import lmi_bound_s
from formation.latency_budget_model import (
    DelaySystem,
    LoopGains,
    delay_system,
    follower_loops,
)
from formation.scenario import load_scenario

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def scalar(a: float, a_d: float) -> DelaySystem:
    return DelaySystem(np.array([[a]]), np.array([[a_d]]))


def simulate_growth(system: DelaySystem, h_s: float, t_end_s: float = 20.0) -> float:
    """``max |xi|`` over the last quarter of a run from a constant unit history, by
    Euler steps of h / 200 (the delayed state read from the stored trajectory)."""
    lag = 200
    dt = h_s / lag
    n = system.a.shape[0]
    steps = int(t_end_s / dt)
    xs = np.zeros((steps + lag + 1, n))
    xs[: lag + 1] = 1.0
    for k in range(lag, steps + lag):
        xs[k + 1] = xs[k] + dt * (system.a @ xs[k] + system.a_d @ xs[k - lag])
    return float(np.max(np.abs(xs[-steps // 4 :])))


@pytest.mark.parametrize("k_per_s", [0.5, 1.0, 2.0, 7.5])
def test_the_exact_margin_of_a_delayed_integrator_is_pi_over_2k(k_per_s: float) -> None:
    assert exact_margin_s(scalar(0.0, -k_per_s)) == pytest.approx(math.pi / (2 * k_per_s), 1e-9)


def test_the_exact_margin_of_a_scalar_with_instant_damping_is_its_closed_form() -> None:
    # e' = -a e - b e(t - h), b > a > 0: w = sqrt(b^2 - a^2), h = acos(-a / b) / w.
    a, b = 1.0, 2.0
    w = math.sqrt(b * b - a * a)
    assert exact_margin_s(scalar(-a, -b)) == pytest.approx(math.acos(-a / b) / w, 1e-9)
    # b <= a: stable for every delay.
    assert exact_margin_s(scalar(-2.0, -1.0)) == math.inf
    # unstable without delay
    assert exact_margin_s(scalar(1.0, -0.5)) == 0.0


@pytest.mark.parametrize("r_per_s", [None, 20.0])
def test_the_case1_loop_is_stable_just_inside_its_margin_and_not_just_outside(
    r_per_s: float | None,
) -> None:
    system = delay_system(LoopGains(1.5, 4.5, r_per_s))
    h = exact_margin_s(system)
    assert 0.15 < h < 0.3
    assert simulate_growth(system, 0.9 * h) < 0.1
    assert simulate_growth(system, 1.1 * h) > 10.0


def test_a_delayed_matrix_of_higher_rank_is_refused() -> None:
    with pytest.raises(ValueError, match="rank one"):
        quasi_polynomial(DelaySystem(np.zeros((2, 2)), -np.eye(2)))


GAIN_SETS = [
    scalar(0.0, -2.0),
    scalar(-1.0, -2.0),
    delay_system(LoopGains(1.5, 4.5, None)),
    delay_system(LoopGains(1.5, 4.5, 20.0)),
    delay_system(LoopGains(0.5, 2.0, 20.0, "critical")),
    delay_system(LoopGains(4.0, 7.0, 10.0)),
    delay_system(LoopGains(1.3, 3.0, 20.0, "critical", 0.9)),
    delay_system(LoopGains(1.5, 4.5, 15.0, "critical", 0.0)),
]


@pytest.mark.parametrize("system", GAIN_SETS)
def test_the_lmi_bound_is_below_the_exact_margin_and_not_trivial(system: DelaySystem) -> None:
    exact = exact_margin_s(system)
    bound = lmi_bound_s(system)
    assert bound <= exact
    assert bound > 0.5 * exact  # a bound that said 0 (or nothing) would pass the first


def test_the_lmi_proves_nothing_for_a_loop_unstable_without_delay() -> None:
    assert lmi_bound_s(scalar(1.0, -0.5)) == 0.0


def test_the_loops_of_case1_carry_the_scenario_gains_and_delays() -> None:
    loops = follower_loops(load_scenario(CONFIGS / "case1.yaml"))
    assert [loop.sysid for loop in loops] == [2, 3, 4]
    assert [loop.reference_sysid for loop in loops] == [1, 1, 3]
    (gains,) = loops[0].axis_gains
    assert gains.outer_gain_per_s == pytest.approx(1.5)  # a rho
    assert gains.inner_rate_per_s == pytest.approx(2.0 + 0.5 * 5.0)  # k + b rho_inner
    assert gains.differentiator_r_per_s == 20.0
    assert loops[0].base_loop_delay_s == pytest.approx(0.005)  # the hold of a 10 ms step
    assert loops[0].reference_delay_s == pytest.approx(0.004)


def test_link_delays_in_the_scenario_count_in_the_loop_and_the_reference() -> None:
    loops = follower_loops(load_scenario(CONFIGS / "impaired-links.yaml"))
    # 0.03 s on the downlink and on the uplink, delivered on the third step each.
    assert loops[0].base_loop_delay_s == pytest.approx(0.005 + 0.03 + 0.03)
    assert loops[0].reference_delay_s == pytest.approx(0.004 + 0.03)


def test_the_command_filter_enters_the_loop_as_the_tracked_reference() -> None:
    """With the command filter the inner loop tracks ``x1 + L x2``: its row of A_d reads
    ``lambda`` on x1 and ``1 + lambda L`` on x2 instead of ``-lambda K`` on e. Lead 0
    tracks the low-passed x1, which takes gain off the loop above the filter's bandwidth:
    a larger margin than tracking u itself; with lead 1, ``x1 + lag x2`` is u to the
    first order in frequency, and so is the margin."""
    plain = delay_system(LoopGains(1.5, 4.5, 15.0, "critical"))
    lag_s = 2.0 / 15.0
    for lead in (0.0, 0.5, 1.0):
        system = delay_system(LoopGains(1.5, 4.5, 15.0, "critical", lead))
        assert system.a_d[1] == pytest.approx([0.0, -4.5, 4.5, 1.0 + 4.5 * lead * lag_s])
        assert np.array_equal(system.a, plain.a)
        # stable without delay: every eigenvalue of A + A_d in the left half-plane
        assert max(np.linalg.eigvals(system.a + system.a_d).real) < 0.0
        h = exact_margin_s(system)
        assert simulate_growth(system, 0.9 * h) < 0.1
        assert simulate_growth(system, 1.1 * h) > 10.0
    margins = [exact_margin_s(delay_system(LoopGains(1.5, 4.5, 15.0, "critical", x)))
               for x in (0.0, 0.5, 1.0)]  # fmt: skip
    assert margins[0] > margins[1] > margins[2]
    assert margins[0] > 1.1 * exact_margin_s(plain)
    assert margins[2] == pytest.approx(exact_margin_s(plain), rel=0.03)


def test_a_scenario_with_the_command_filter_gives_its_lead_to_every_loop(tmp_path: Path) -> None:
    path = tmp_path / "s.yaml"
    path.write_text(
        f"base: {CONFIGS / 'case3-ca.yaml'}\ncontroller: {{command_filter: {{lead: 0.7}}}}\n"
    )
    loops = follower_loops(load_scenario(path))
    assert loops and all(g.command_filter_lead == 0.7 for loop in loops for g in loop.axis_gains)
    plain = follower_loops(load_scenario(CONFIGS / "case3.yaml"))
    assert all(g.command_filter_lead is None for loop in plain for g in loop.axis_gains)


def test_the_outer_gain_sweep_keeps_the_command_filter() -> None:
    from formation.latency_budget import scaled_outer

    (scaled,) = scaled_outer([LoopGains(1.5, 4.5, 15.0, "critical", 0.9)], 2.0)
    assert scaled == LoopGains(3.0, 4.5, 15.0, "critical", 0.9)
