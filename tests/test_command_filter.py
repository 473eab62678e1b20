"""The command filter (``controller.command_filter``, issue 12): the inner loop tracks
``x1 + lead lag x2`` of each Eq. (11) differentiator, with the rates optionally clipped
to a share of what the inputs can deliver."""

from __future__ import annotations

import dataclasses
import itertools
import math
import random
from pathlib import Path
from typing import Any

import pytest

from companion.config import CommandFilterConfig, ControllerConfig, DifferentiatorConfig
from companion.controller import ControllerGains, ControlOutput, FormationController
from companion.differentiator import (
    DifferentiatorForm,
    DifferentiatorParams,
    SecondOrderDifferentiator,
)
from formation.config_loading import ConfigError
from formation.scenario import load_scenario
from mavlink_dialect.telemetry import wrap_pi
from tests.test_controller import A_MAX, DT, SCENARIO

GAINS = dataclasses.replace(
    SCENARIO,  # the paper's case 1 gains, with the -ca scenarios' differentiator and layer
    differentiator_r_per_s=15.0,
    differentiator_form=DifferentiatorForm.CRITICAL,
    differentiator_initialise_on_first_input=True,
    boundary_layer=(0.2, 0.2, 0.2),
)


def turning(
    gains: ControllerGains, rate_rad_s: float, steps: int, speed_m_s: float = 2.0
) -> list[ControlOutput]:
    """The UAV sits on its reference (e = 0, so u = v_ref) whose course turns at
    ``rate_rad_s``: chi_d is the ramp ``rate t``. The UAV's own state is held."""
    controller = FormationController(gains)
    out = []
    for k in range(steps):
        chi = rate_rad_s * k * DT
        v_ref = (speed_m_s * math.cos(chi), speed_m_s * math.sin(chi), 0.0)
        out.append(
            controller.step((0.0, 0.0, 0.0), speed_m_s, 0.0, 0.0, (0.0,) * 3, v_ref, (0.0,) * 3)
        )
    return out


@pytest.mark.parametrize("form", list(DifferentiatorForm))
def test_ramp_lag_is_how_far_x1_trails_a_ramp(form: DifferentiatorForm) -> None:
    params = DifferentiatorParams(r_per_s=15.0, dt_s=DT, form=form, initialise_on_first_input=True)
    d = SecondOrderDifferentiator(params)
    slope = 0.7
    for k in range(400):
        d.step(slope * k * DT)
    # The held input is n(t_k) over the step and x1 is the state at t_k + dt: half a
    # step of the ramp between them, on top of the continuous filter's lag.
    lag = slope * 399 * DT - d.x1
    assert lag == pytest.approx(slope * (params.ramp_lag_s - DT / 2), rel=0.02)
    assert d.x1 + params.ramp_lag_s * d.x2 == pytest.approx(
        slope * 399 * DT + slope * DT / 2, abs=1e-3
    )


@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("angle", [False, True])
def test_a_rate_limited_step_holds_x1_and_x2_to_the_rate(angle: bool, sign: float) -> None:
    """A step input of 1 up or down (across +-pi in angle mode): the free filter's x1
    jumps ahead and its rate peaks far above the limit; limited, x1 moves at the limit
    (one ``limit dt`` a step, ``periods`` of them in one call) and x2 never passes it."""
    params = DifferentiatorParams(
        r_per_s=15.0, dt_s=DT, form=DifferentiatorForm.CRITICAL, initialise_on_first_input=True
    )
    start = 3.0 * sign if angle else 0.0
    target = wrap_pi(start + sign) if angle else sign
    free = SecondOrderDifferentiator(params, angle=angle)
    limited = SecondOrderDifferentiator(params, angle=angle)
    free.step(start)
    limited.step_rate_limited(start, 0.5)  # a first input sets x1 there
    assert limited.x1 == start
    xs, rates = [], []
    for _ in range(50):
        free.step(target)
        rates.append(sign * limited.step_rate_limited(target, 0.5))
        xs.append(limited.x1)
    moves = [sign * wrap_pi(b - a) for a, b in zip([start, *xs], xs, strict=False)]
    assert max(moves) == pytest.approx(0.5 * DT, rel=1e-12)  # the limit, a step at a time
    assert min(moves) > 0.0
    assert max(rates) == pytest.approx(0.5, rel=1e-12)
    assert sign * wrap_pi(xs[-1] - start) == pytest.approx(50 * 0.5 * DT, rel=1e-9)
    # Unlimited, the same input moves x1 much faster.
    reference = SecondOrderDifferentiator(params, angle=angle)
    reference.step(start)
    for _ in range(5):
        reference.step(target)
    assert sign * wrap_pi(reference.x1 - start) > 4 * 5 * 0.5 * DT
    # Missed steps: one call of 20 periods moves x1 at most 20 limit dt.
    late = SecondOrderDifferentiator(params, angle=angle)
    late.step_rate_limited(start, 0.5)
    late.step_rate_limited(target, 0.5, periods=20)
    assert sign * wrap_pi(late.x1 - start) == pytest.approx(20 * 0.5 * DT, rel=1e-12)
    # Within the limit it is the plain step.
    slow, plain = SecondOrderDifferentiator(params), SecondOrderDifferentiator(params)
    for k in range(100):
        n = sign * 0.1 * k * DT
        assert slow.step_rate_limited(n, 0.5) == plain.step(n)
        assert slow.x1 == plain.x1


def test_a_filter_started_at_zero_is_limited_from_its_first_step() -> None:
    """Without ``initialise_on_first_input`` x1 starts at 0 and the first step is limited
    like any other; a limit below zero (or NaN) is refused."""
    params = DifferentiatorParams(r_per_s=15.0, dt_s=DT, form=DifferentiatorForm.CRITICAL)
    d = SecondOrderDifferentiator(params)
    d.step_rate_limited(10.0, 1.0)
    assert d.x1 == pytest.approx(1.0 * DT, rel=1e-12)
    for bad in (-0.1, math.nan):
        with pytest.raises(ValueError, match="rate limit"):
            SecondOrderDifferentiator(params).step_rate_limited(1.0, bad)


def test_with_lead_one_the_references_follow_a_turn_without_lag() -> None:
    rate = 0.8
    raw = turning(GAINS, rate, 300)
    lead_one = turning(dataclasses.replace(GAINS, command_filter_lead=1.0), rate, 300)
    lead_zero = turning(dataclasses.replace(GAINS, command_filter_lead=0.0), rate, 300)
    chi_now = rate * 299 * DT
    assert raw[-1].chi_d_rad == pytest.approx(chi_now, abs=1e-9)  # the raw reference
    # Lead 1: the ramp's lag put back (to the half step the zero-order hold delays).
    assert wrap_pi(lead_one[-1].chi_d_rad - chi_now) == pytest.approx(rate * DT / 2, abs=2e-3)
    # Lead 0: x1, the input low-passed, trails by the filter's ramp lag 2 / R.
    lag = dataclasses.replace(GAINS).differentiator_params().ramp_lag_s
    assert wrap_pi(chi_now - lead_zero[-1].chi_d_rad) == pytest.approx(
        rate * (lag - DT / 2), rel=0.02
    )
    # The surface is against the reference the status reports.
    for out in (lead_one[-1], lead_zero[-1]):
        assert out.s_chi_rad == pytest.approx(wrap_pi(0.0 - out.chi_d_rad))
        # The rate's sampling bias, 1 - (R dt)^2 / 12 (companion/differentiator.py).
        assert out.chi_d_dot_rad_s == pytest.approx(rate * (1 - (15.0 * DT) ** 2 / 12), rel=1e-3)


def test_the_rate_limit_bounds_each_reference_rate_by_what_its_input_can_deliver() -> None:
    eta, speed = 0.6, 2.0
    limited = dataclasses.replace(GAINS, command_filter_lead=1.0, command_filter_rate_limit=eta)
    # A turn faster than the course channel can fly: 3 rad/s against a_max / V = 2.5,
    # for 0.6 s (the limited reference falls behind by less than pi).
    free = turning(dataclasses.replace(GAINS, command_filter_lead=1.0), 3.0, 60, speed)
    clipped = turning(limited, 3.0, 60, speed)
    bound = eta * A_MAX[2] / speed
    assert max(abs(o.chi_d_dot_rad_s) for o in free) > 2.9
    assert max(abs(o.chi_d_dot_rad_s) for o in clipped) == pytest.approx(bound, rel=1e-12)
    # The reference the surface tracks moves no faster either: x1 at the bound, and
    # ``lead lag x2`` on top adds at most ``lead lag bound`` (x2 from 0 to the bound).
    lag = GAINS.differentiator_params().ramp_lag_s
    travel = sum(wrap_pi(b.chi_d_rad - a.chi_d_rad) for a, b in itertools.pairwise(clipped))
    assert travel <= bound * 59 * DT + lag * bound + 1e-9, travel
    late = [wrap_pi(b.chi_d_rad - a.chi_d_rad) / DT for a, b in itertools.pairwise(clipped[30:])]
    assert max(late) == pytest.approx(bound, rel=1e-9)  # once x2 sits at the bound
    free_travel = sum(wrap_pi(b.chi_d_rad - a.chi_d_rad) for a, b in itertools.pairwise(free))
    assert free_travel > 1.5 * travel
    # Speed: a jump in |u| asks v_d's rate for more than eta a_max_x without the limit.
    for gains, expect_above in ((GAINS, True), (limited, False)):
        controller = FormationController(gains)
        v_ref = (1.0, 0.0, 0.0)
        controller.step((0.0,) * 3, 1.0, 0.0, 0.0, (0.0,) * 3, v_ref, (0.0,) * 3)
        rates = [
            controller.step(
                (0.0,) * 3, 1.0, 0.0, 0.0, (0.0,) * 3, (4.0, 0.0, 0.0), (0.0,) * 3
            ).v_d_dot_m_s2
            for _ in range(30)
        ]
        assert (max(rates) > eta * A_MAX[0] + 0.1) is expect_above, rates
        if not expect_above:
            assert max(rates) == pytest.approx(eta * A_MAX[0], rel=1e-12)


def test_the_filtered_references_carry_less_of_the_estimates_noise() -> None:
    """A reference velocity with white noise (0.05 m/s per axis, 1 m/s across the
    course: the steep dives of case 3): the course reference's RMS deviation from the
    noise-free one, raw against filtered."""

    def deviation(gains: ControllerGains) -> float:
        rng = random.Random(3)
        noisy, clean = FormationController(gains), FormationController(gains)
        total = 0.0
        for k in range(1000):
            chi = 0.5 * k * DT
            v_ref = (math.cos(chi), math.sin(chi), 3.0)
            jitter = tuple(v + rng.gauss(0.0, 0.05) for v in v_ref)
            args = ((0.0,) * 3, 3.16, 0.0, 0.0, (0.0,) * 3)
            a = noisy.step(*args, (jitter[0], jitter[1], jitter[2]), (0.0,) * 3)
            b = clean.step(*args, v_ref, (0.0,) * 3)
            if k >= 100:
                total += wrap_pi(a.chi_d_rad - b.chi_d_rad) ** 2
        return math.sqrt(total / 900)

    raw = deviation(GAINS)
    filtered = deviation(dataclasses.replace(GAINS, command_filter_lead=1.0))
    assert raw > 0.03  # the noise is there
    assert filtered < 0.6 * raw, (raw, filtered)


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"command_filter_lead": 2.5}, "command_filter_lead"),
        ({"command_filter_lead": -0.1}, "command_filter_lead"),
        ({"command_filter_rate_limit": 0.5}, "with a lead"),
        ({"command_filter_lead": 1.0, "command_filter_rate_limit": 0.0}, "rate_limit"),
        ({"command_filter_lead": 1.0, "command_filter_rate_limit": 1.5}, "rate_limit"),
        (
            {"command_filter_lead": 1.0, "differentiator_initialise_on_first_input": False},
            "first input",
        ),
    ],
)
def test_command_filter_gains_are_validated(changes: dict[str, Any], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        dataclasses.replace(GAINS, **changes)


def test_the_configuration_refuses_a_command_filter_with_the_feedforward(tmp_path: Path) -> None:
    started = DifferentiatorConfig(initial="first_input")
    on = ControllerConfig(command_filter=CommandFilterConfig(), differentiator=started)
    assert on.command_filter is not None
    with pytest.raises(ValueError, match="choose one"):
        ControllerConfig(
            feedforward="acceleration", command_filter=CommandFilterConfig(), differentiator=started
        )
    with pytest.raises(ValueError, match="first_input"):
        ControllerConfig(command_filter=CommandFilterConfig())  # x1 would start at zero
    path = tmp_path / "s.yaml"
    path.write_text(
        "base: " + str(Path("configs/case3-ca.yaml").resolve()) + "\n"
        "controller: {feedforward: acceleration, command_filter: {lead: 1.0}}\n"
    )
    with pytest.raises(ConfigError, match=r"controller: command_filter .* choose one"):
        load_scenario(path)
    path.write_text(
        "base: " + str(Path("configs/case3.yaml").resolve()) + "\n"
        "controller: {command_filter: {lead: 1.0}, differentiator: {initial: zero}}\n"
    )
    with pytest.raises(ConfigError, match=r"command_filter needs differentiator\.initial"):
        load_scenario(path)
    path.write_text(
        "base: " + str(Path("configs/case3-ca.yaml").resolve()) + "\n"
        "controller: {command_filter: {lead: 1.0, rate_limit: 1.2}}\n"
    )
    with pytest.raises(ConfigError, match="rate_limit"):
        load_scenario(path)
