"""The Eq. (11) differentiator: exact discretisation, frequency response, angle mode."""

from __future__ import annotations

import cmath
import math

import numpy as np
import pytest
import scipy.linalg

from companion.differentiator import (
    DifferentiatorForm,
    DifferentiatorParams,
    SecondOrderDifferentiator,
    transition_matrix,
)

DT = 0.01


def test_paper_form_has_the_printed_natural_frequency_and_damping() -> None:
    p = DifferentiatorParams(r_per_s=20.0, dt_s=DT)
    # s^2 + R s + 2 R^2: wn^2 = 2 R^2, 2 zeta wn = R.
    assert p.natural_frequency_rad_s**2 == pytest.approx(2 * 20.0**2)
    assert 2 * p.damping_ratio * p.natural_frequency_rad_s == pytest.approx(20.0)
    c = DifferentiatorParams(r_per_s=20.0, dt_s=DT, form=DifferentiatorForm.CRITICAL)
    assert (c.natural_frequency_rad_s, c.damping_ratio) == (20.0, 1.0)


def test_critical_transition_matrix_matches_the_closed_form() -> None:
    r, t = 7.0, 0.03
    ad = transition_matrix(
        DifferentiatorParams(r_per_s=r, dt_s=t, form=DifferentiatorForm.CRITICAL)
    )
    # Double pole at -R: e^{At} = e^{-Rt} [[1 + Rt, t], [-R^2 t, 1 - Rt]].
    decay = math.exp(-r * t)
    expected = ((decay * (1 + r * t), decay * t), (-decay * r * r * t, decay * (1 - r * t)))
    assert np.allclose(ad, expected, rtol=1e-12, atol=1e-15)


def test_paper_transition_matrix_matches_the_closed_form() -> None:
    r, t = 5.0, 0.04
    ad = transition_matrix(DifferentiatorParams(r_per_s=r, dt_s=t))
    # Poles -R/2 +- j w with w = R sqrt(7) / 2 (from s^2 + R s + 2 R^2).
    sigma, w = r / 2, r * math.sqrt(7) / 2
    decay, c, s = math.exp(-sigma * t), math.cos(w * t), math.sin(w * t)
    expected = (
        (decay * (c + sigma / w * s), decay * s / w),
        (-decay * 2 * r * r * s / w, decay * (c - sigma / w * s)),
    )
    assert np.allclose(ad, expected, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("form", list(DifferentiatorForm))
def test_implied_input_matrix_is_the_zero_order_hold_one(form: DifferentiatorForm) -> None:
    # One step from rest with n = 1 held must equal the ZOH input matrix Bd,
    # computed independently from the augmented matrix exponential.
    params = DifferentiatorParams(r_per_s=20.0, dt_s=DT, form=form)
    c0, c1 = (800.0, 20.0) if form is DifferentiatorForm.PAPER else (400.0, 40.0)
    augmented = np.zeros((3, 3))
    augmented[:2, :2] = [[0.0, 1.0], [-c0, -c1]]
    augmented[:2, 2] = [0.0, c0]
    bd = scipy.linalg.expm(augmented * DT)[:2, 2]
    d = SecondOrderDifferentiator(params)
    x2 = d.step(1.0)
    assert (d.x1, x2) == pytest.approx(tuple(bd), rel=1e-12)


def steady_state_gain(params: DifferentiatorParams, omega: float) -> complex:
    """Complex gain from sin(omega t) to the returned x2, fitted after the transient."""
    d = SecondOrderDifferentiator(params)
    settle = round(3.0 / DT)
    periods = 4
    fit = round(periods * 2 * math.pi / omega / DT)
    t = np.arange(settle + fit) * DT
    out = np.array([d.step(math.sin(omega * tk)) for tk in t])
    basis = np.column_stack([np.sin(omega * t[settle:]), np.cos(omega * t[settle:])])
    (a, b), *_ = np.linalg.lstsq(basis, out[settle:], rcond=None)
    # a sin + b cos = Im((a + j b) e^{j omega t}).
    return complex(a, b)


def continuous_gain(wn: float, zeta: float, omega: float) -> complex:
    s = 1j * omega
    return s * wn**2 / (s**2 + 2 * zeta * wn * s + wn**2)


def sampled_gain(wn: float, zeta: float, omega: float) -> complex:
    """What the continuous filter gives when sampled as the step returns it.

    The returned x2 ends the step whose held input is the sample: the hold
    lags by dt/2, the step leads by dt, so the net shift is half a step
    ahead. The held input's ripple aliases back onto the samples; summing
    those aliases (high-frequency gain wn^2 / w, sum of 1/k^2 = pi^2/6 each
    side) takes ``j omega (wn dt)^2 / 12`` off, for omega << wn.
    """
    alias = 1j * omega * (wn * DT) ** 2 / 12
    return (continuous_gain(wn, zeta, omega) - alias) * cmath.exp(1j * omega * DT / 2)


@pytest.mark.parametrize(
    ("form", "r", "omega"),
    [
        (DifferentiatorForm.PAPER, 20.0, 5.0),
        (DifferentiatorForm.PAPER, 20.0, 1.0),
        (DifferentiatorForm.PAPER, 10.0, 3.0),
        (DifferentiatorForm.CRITICAL, 20.0, 5.0),
    ],
)
def test_sinusoid_response_matches_the_transfer_function(
    form: DifferentiatorForm, r: float, omega: float
) -> None:
    params = DifferentiatorParams(r_per_s=r, dt_s=DT, form=form)
    measured = steady_state_gain(params, omega)
    wn, zeta = params.natural_frequency_rad_s, params.damping_ratio
    expected = sampled_gain(wn, zeta, omega)
    assert abs(measured) == pytest.approx(abs(expected), rel=5e-4)
    assert cmath.phase(measured) == pytest.approx(cmath.phase(expected), abs=5e-4)
    # The tolerances separate the neighbours: the other form, R off by 10 %,
    # no half-step shift, no alias term -- each misses by more.
    other = DifferentiatorForm.CRITICAL if form is DifferentiatorForm.PAPER else form.PAPER
    wrong_form = DifferentiatorParams(r_per_s=r, dt_s=DT, form=other)
    wrong_r = DifferentiatorParams(r_per_s=1.1 * r, dt_s=DT, form=form)
    neighbours = [
        sampled_gain(p.natural_frequency_rad_s, p.damping_ratio, omega)
        for p in (wrong_form, wrong_r)
    ]
    neighbours.append(continuous_gain(wn, zeta, omega) * cmath.exp(1j * omega * DT / 2))
    neighbours.append(sampled_gain(wn, zeta, omega) * cmath.exp(-1j * omega * DT / 2))
    for g in neighbours:
        assert abs(g / measured - 1) > 1e-3


def test_tracks_a_ramp_with_the_sampling_bias_only() -> None:
    params = DifferentiatorParams(r_per_s=20.0, dt_s=DT)
    d = SecondOrderDifferentiator(params)
    for k in range(400):
        x2 = d.step(0.3 * k * DT - 2.0)
    bias = 1 - (params.natural_frequency_rad_s * DT) ** 2 / 12
    assert x2 == pytest.approx(0.3 * bias, rel=1e-5)
    # x1 lags the held ramp by a constant; its step-to-step change is exact.
    x1_before = d.x1
    d.step(0.3 * 400 * DT - 2.0)
    assert (d.x1 - x1_before) / DT == pytest.approx(0.3, rel=1e-9)


def test_paper_initial_state_is_zero_and_first_input_option_starts_on_it() -> None:
    params = DifferentiatorParams(r_per_s=20.0, dt_s=DT)
    paper = SecondOrderDifferentiator(params)
    # From x1 = 0, a constant input of 2 looks like a step: a large transient.
    assert paper.step(2.0) > 1.0
    initialised = SecondOrderDifferentiator(
        DifferentiatorParams(r_per_s=20.0, dt_s=DT, initialise_on_first_input=True)
    )
    assert initialised.step(2.0) == 0.0
    assert initialised.x1 == 2.0
    assert initialised.step(2.0) == 0.0


def test_reset_forgets_the_state() -> None:
    d = SecondOrderDifferentiator(DifferentiatorParams(r_per_s=20.0, dt_s=DT))
    first = d.step(1.0)
    d.step(5.0)
    d.reset()
    assert (d.x1, d.x2) == (0.0, 0.0)
    assert d.step(1.0) == first


def test_angle_mode_sees_a_ramp_through_pi_as_a_ramp() -> None:
    rate = 0.8
    params = DifferentiatorParams(r_per_s=20.0, dt_s=DT, initialise_on_first_input=True)
    angle = SecondOrderDifferentiator(params, angle=True)
    wrapped_plain = SecondOrderDifferentiator(params)
    unwrapped = SecondOrderDifferentiator(params)
    start = math.pi - 1.0
    worst_angle = worst_plain = 0.0
    crossed = False
    for k in range(300):
        ramp = start + rate * k * DT
        # Wrapped like a course from atan2: jumps from +pi to -pi at t = 1.25 s.
        n = math.remainder(ramp, 2 * math.pi)
        crossed = crossed or n < 0.0
        da, dp, du = angle.step(n), wrapped_plain.step(n), unwrapped.step(ramp)
        assert -math.pi < angle.x1 <= math.pi
        assert math.remainder(angle.x1 - unwrapped.x1, 2 * math.pi) == pytest.approx(0, abs=1e-9)
        worst_angle = max(worst_angle, abs(da - du))
        if k * DT > 0.6:
            worst_plain = max(worst_plain, abs(dp - rate))
    assert crossed
    assert worst_angle < 1e-9
    assert unwrapped.x2 == pytest.approx(rate, rel=1e-2)
    assert worst_plain > 10.0  # without angle mode the jump is a spike


def test_parameters_are_validated() -> None:
    with pytest.raises(ValueError, match="r_per_s"):
        DifferentiatorParams(r_per_s=0.0, dt_s=DT)
    with pytest.raises(ValueError, match="dt_s"):
        DifferentiatorParams(r_per_s=1.0, dt_s=-1.0)


@pytest.mark.parametrize("form", list(DifferentiatorForm))
@pytest.mark.parametrize("r", [0.1, 1.0, 5.0, 10.0, 20.0, 50.0, 400.0])
@pytest.mark.parametrize("dt", [1e-4, 0.001, 0.01, 0.02, 0.1])
def test_the_closed_form_transition_matrix_is_scipys_expm(
    r: float, dt: float, form: DifferentiatorForm
) -> None:
    c0, c1 = (2.0 * r * r, r) if form is DifferentiatorForm.PAPER else (r * r, 2.0 * r)
    ad = np.array(transition_matrix(DifferentiatorParams(r_per_s=r, dt_s=dt, form=form)))
    expected = scipy.linalg.expm(np.array([[0.0, 1.0], [-c0, -c1]]) * dt)
    assert ad == pytest.approx(expected, rel=1e-12, abs=1e-15)
