"""The linearised follower loop of the latency budget: ``xi' = A xi + A_d xi(t - h)``.

One follower, one NED axis, linearised about its slot (docs/latency-budget.md):

* outer loop, Eq. (33): ``u = v_ref - a tanh(rho e)``, slope ``K = a rho`` at e = 0;
* inner loops, Eqs. (35)-(38): with V cancelling (docs/paper-notes.md), every sliding
  surface obeys ``s' = v_d' - k s - tau sgn(s) - b tanh(rho_i s)``; linearised, the
  velocity follows u as a first-order loop of rate ``lambda = k + b rho_i`` (plus
  ``tau / phi`` inside a boundary layer phi; the paper's sign() is a relay of height
  tau that the linear model leaves out), with ``v_d'`` from the Eq. (11)
  differentiator of u;
* the loop delay h: the own state (telemetry) the companion controls with, and the
  command it sends, arrive late by h in all (downlink + uplink + the zero-order hold
  of the step, dt / 2). The neighbour's delayed estimate is only the reference:
  its camera images are stamped and the EKF predicts them to the control time, so
  for the error dynamics it is an input, not a feedback (the chain has no loops).

State ``xi = (e, e', x1, x2)``: position and velocity error, the differentiator's
state. With the delay lumped at the actuator (one loop: the same characteristic
quasi-polynomial wherever it sits),

    e''(t) = x2(t - h) - lambda e'(t - h) - lambda K e(t - h)
    x1' = x2,   x2' = -c0 R^2 (x1 + K e) - c1 R x2

(paper form c0 = 2, c1 = 1; critically damped c0 = 1, c1 = 2). A_d has rank one.

With the command filter (``controller.command_filter``, issue 12) the inner loop
tracks ``x1 + L x2`` (``L = lead * lag``, the lag ``c1 / (c0 R)``) instead of u, so

    e''(t) = x2(t - h) - lambda (e'(t - h) - x1(t - h) - L x2(t - h)).

Its rate limit is left out: it acts only when a reference's rate nears what the
input can deliver, not about the slot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from formation.scenario import Scenario

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class LoopGains:
    """The linear gains of one follower axis."""

    outer_gain_per_s: float
    """K = a rho of Eq. (33), 1/s."""
    inner_rate_per_s: float
    """lambda = k + b rho_inner (+ tau / phi in a boundary layer), 1/s."""
    differentiator_r_per_s: float | None
    """R of Eq. (11), 1/s; None: an ideal derivative (no differentiator state)."""
    differentiator_form: str = "paper"
    """``paper`` (c0 = 2, c1 = 1) or ``critical`` (c0 = 1, c1 = 2)."""
    command_filter_lead: float | None = None
    """None: the inner loop tracks u; else it tracks ``x1 + lead lag x2`` (the command
    filter's lead, ``controller.command_filter.lead``)."""


@dataclass(frozen=True)
class DelaySystem:
    """``xi' = a xi + a_d xi(t - h)``."""

    a: FloatArray
    a_d: FloatArray


def delay_system(gains: LoopGains) -> DelaySystem:
    """The loop's matrices (module docstring)."""
    k, lam = gains.outer_gain_per_s, gains.inner_rate_per_s
    if gains.differentiator_r_per_s is None:
        # Ideal feed-forward: v_d' = u' = -K e'(t - h) enters with the delayed terms.
        a = np.array([[0.0, 1.0], [0.0, 0.0]])
        a_d = np.array([[0.0, 0.0], [-lam * k, -(lam + k)]])
        return DelaySystem(a, a_d)
    r = gains.differentiator_r_per_s
    c0, c1 = (2.0, 1.0) if gains.differentiator_form == "paper" else (1.0, 2.0)
    w2 = c0 * r * r
    a = np.array(
        [
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
            [-w2 * k, 0.0, -w2, -c1 * r],
        ]
    )
    a_d = np.zeros((4, 4))
    if gains.command_filter_lead is None:
        a_d[1] = (-lam * k, -lam, 0.0, 1.0)
    else:
        lead_s = gains.command_filter_lead * c1 / (c0 * r)
        a_d[1] = (0.0, -lam, lam, 1.0 + lam * lead_s)
    return DelaySystem(a, a_d)


@dataclass(frozen=True)
class FollowerLoop:
    """One follower of a scenario, as the latency budget sees it."""

    sysid: int
    reference_sysid: int
    axis_gains: tuple[LoopGains, ...]
    """The distinct (outer axis, inner channel) pairs of its gains: a NED axis's error
    may be served by any inner channel, so the budget takes the worst pair."""
    base_loop_delay_s: float
    """Delay already in its loop: dt / 2 (hold) + its downlink and uplink ``delay_s``
    (each rounded up to whole steps, as the lockstep plant delivers)."""
    reference_delay_s: float
    """Camera latency + camera link delay of its reference's images (not in the loop)."""


def _steps_up(delay_s: float, dt_s: float) -> float:
    return math.ceil(delay_s / dt_s - 1e-9) * dt_s


def inner_rates_per_s(scenario: Scenario) -> tuple[float, float, float]:
    """lambda of each inner channel (s_v, s_gamma, s_chi)."""
    inner = scenario.controller.inner
    phi = inner.boundary_layer
    return tuple(  # type: ignore[return-value]
        k + b * rho + (0.0 if phi is None else tau / phi)
        for k, b, rho, tau in zip(inner.k, inner.b, inner.rho, inner.tau, strict=True)
    )


def follower_loops(scenario: Scenario) -> list[FollowerLoop]:
    """Every follower's loop, in the order of ``vehicles``."""
    outer = scenario.controller.outer
    diff = scenario.controller.differentiator
    pairs = sorted(
        {
            (a * rho, lam)
            for a, rho in zip(outer.a, outer.rho, strict=True)
            for lam in inner_rates_per_s(scenario)
        }
    )
    command_filter = scenario.controller.command_filter
    lead = None if command_filter is None else command_filter.lead
    gains = tuple(LoopGains(k, lam, diff.R, diff.form, lead) for k, lam in pairs)
    loops = []
    for v in scenario.vehicles:
        if v.role != "follower" or v.reference_sysid is None:
            continue
        links = v.links
        base = (
            0.5 * scenario.dt_s
            + _steps_up(links.downlink.delay_s, scenario.dt_s)
            + _steps_up(links.uplink.delay_s, scenario.dt_s)
        )
        loops.append(
            FollowerLoop(
                sysid=v.sysid,
                reference_sysid=v.reference_sysid,
                axis_gains=gains,
                base_loop_delay_s=base,
                reference_delay_s=scenario.camera.latency_s + links.camera.delay_s,
            )
        )
    return loops
