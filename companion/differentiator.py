"""Second-order linear differentiator of paper Eq. (11), exactly discretised.

Continuous form, input n(t), state (x1, x2), output x2 ~ dn/dt:

* paper (Eq. 11 as printed, "x_x" read as x2):
  ``x1dot = x2``, ``x2dot = -2 R^2 (x1 - n) - R x2``
  (natural frequency sqrt(2) R, damping ratio 1 / (2 sqrt 2) ~ 0.35);
* critically damped: ``x2dot = -R^2 (x1 - n) - 2 R x2`` (natural frequency R).

Either way ``x2 / n = s wn^2 / (s^2 + 2 zeta wn s + wn^2)``.

The step holds n constant over dt (zero-order hold) and is exact for that
input: the dynamics depend on n only through ``e = x1 - n``, so over one step
``(e, x2)`` evolves by ``Ad = expm(A dt)`` with ``A = [[0, 1], [-c0, -c1]]``,
i.e. ``Bd = (1 - Ad[0][0], -Ad[1][0])``. Ad is computed once; a step is a few
float multiplications.

Ad is the closed form of the 2 x 2 exponential (it was ``scipy.linalg.expm``; a
companion runs on small computers and importing ``scipy.linalg`` cost it about 0.25 s
and 30 MB, issue 11). It differs from scipy's in the last bits, which left every figure
of the paper cases and the autopilot profiles unchanged to the six digits
``metrics.json`` gives (tests pin them); tests/test_differentiator.py checks it against
scipy to 1e-12.

The returned x2 is the state at the end of the step. Against the samples of
a smooth input it behaves like the continuous filter half a step ahead (the
hold delays by dt/2, the step advances by dt), scaled by about
``1 - (wn dt)^2 / 12`` at low frequency: the held input's ripple aliases onto
the samples. For R = 20 and dt = 0.01 (paper form) a ramp's slope comes out
0.67 % low; ``(x1[k+1] - x1[k]) / dt``, the mean of x2 over the step, has no
such bias.

In angle mode (for a course angle) x1 is shifted to ``n + wrap_pi(x1 - n)``
before each step and kept in (-pi, pi], so an input jumping from +pi to -pi is
seen as the small change it is.
"""

from __future__ import annotations

import enum
import functools
import math
from dataclasses import dataclass

from mavlink_dialect.telemetry import wrap_pi


class DifferentiatorForm(enum.Enum):
    """Which second-order dynamics the differentiator has."""

    PAPER = "paper"
    """Eq. (11) as printed: ``x2dot = -2 R^2 (x1 - n) - R x2``."""
    CRITICAL = "critical"
    """Critically damped: ``x2dot = -R^2 (x1 - n) - 2 R x2``."""


@dataclass(frozen=True, slots=True)
class DifferentiatorParams:
    """Tuning of one differentiator."""

    r_per_s: float
    """R of Eq. (11), 1/s."""
    dt_s: float
    """Fixed step, s."""
    form: DifferentiatorForm = DifferentiatorForm.PAPER
    """Paper form or critically damped."""
    initialise_on_first_input: bool = False
    """False: ``x1(0) = x2(0) = 0`` as the paper says; True: x1 starts at the first input."""

    def __post_init__(self) -> None:
        if not (self.r_per_s > 0.0 and math.isfinite(self.r_per_s)):
            raise ValueError("r_per_s must be positive and finite")
        if not (self.dt_s > 0.0 and math.isfinite(self.dt_s)):
            raise ValueError("dt_s must be positive and finite")

    @property
    def natural_frequency_rad_s(self) -> float:
        """wn of the continuous transfer function, rad/s."""
        r = self.r_per_s
        return math.sqrt(2.0) * r if self.form is DifferentiatorForm.PAPER else r

    @property
    def ramp_lag_s(self) -> float:
        """How far x1 trails a ramp input in steady state: ``c1 / c0`` of ``x2dot = -c0 (x1 -
        n) - c1 x2`` (paper form ``1 / (2 R)``, critical ``2 / R``), s. So ``x1 + lag x2``
        follows a ramp without lag."""
        r = self.r_per_s
        return 1.0 / (2.0 * r) if self.form is DifferentiatorForm.PAPER else 2.0 / r

    @property
    def damping_ratio(self) -> float:
        """zeta of the continuous transfer function."""
        return 1.0 / (2.0 * math.sqrt(2.0)) if self.form is DifferentiatorForm.PAPER else 1.0


Mat2 = tuple[tuple[float, float], tuple[float, float]]


@functools.lru_cache(maxsize=64)
def transition_matrix(params: DifferentiatorParams) -> Mat2:
    """Ad = expm(A dt) of the error state ``(x1 - n, x2)`` with ``A = [[0, 1], [-c0, -c1]]``,
    in closed form: eigenvalues ``lambda = -c1/2 +- sqrt(c1^2/4 - c0)``; the paper form's
    are complex (``alpha +- i omega``): ``e^(alpha t) (cos(omega t) I + sin(omega t) / omega
    (A - alpha I))``; the critical form's repeated (``lambda``): ``e^(lambda t) ((1 - lambda
    t) I + t A)``."""
    r = params.r_per_s
    if params.form is DifferentiatorForm.PAPER:
        c0, c1 = 2.0 * r * r, r
    else:
        c0, c1 = r * r, 2.0 * r
    t = params.dt_s
    alpha = -0.5 * c1
    disc = alpha * alpha - c0
    if disc < 0.0:
        omega = math.sqrt(-disc)
        decay = math.exp(alpha * t)
        cos_wt = math.cos(omega * t)
        sin_w = math.sin(omega * t) / omega
        return (
            (decay * (cos_wt - alpha * sin_w), decay * sin_w),
            (decay * (-c0 * sin_w), decay * (cos_wt + (-c1 - alpha) * sin_w)),
        )
    if disc == 0.0:
        decay = math.exp(alpha * t)
        return (
            (decay * (1.0 - alpha * t), decay * t),
            (decay * (-c0 * t), decay * (1.0 - alpha * t - c1 * t)),
        )
    root = math.sqrt(disc)  # overdamped: real, distinct (not a form of this module)
    l1, l2 = alpha + root, alpha - root
    e1, e2 = math.exp(l1 * t), math.exp(l2 * t)
    k = 1.0 / (l1 - l2)
    return (
        (k * (e2 * l1 - e1 * l2), k * (e1 - e2)),
        (k * (-c0) * (e1 - e2), k * (e1 * l1 - e2 * l2)),
    )


class SecondOrderDifferentiator:
    """Stateful Eq. (11) differentiator stepped at its fixed dt."""

    __slots__ = (
        "_a11",
        "_a12",
        "_a21",
        "_a22",
        "_angle",
        "_dt_s",
        "_fresh",
        "_init_first",
        "_powers",
        "_x1",
        "_x2",
    )

    def __init__(self, params: DifferentiatorParams, *, angle: bool = False) -> None:
        (self._a11, self._a12), (self._a21, self._a22) = transition_matrix(params)
        self._powers: dict[int, tuple[float, float, float, float]] = {
            1: (self._a11, self._a12, self._a21, self._a22)
        }
        self._angle = angle
        self._dt_s = params.dt_s
        self._init_first = params.initialise_on_first_input
        self._x1 = 0.0
        self._x2 = 0.0
        self._fresh = True

    @property
    def x1(self) -> float:
        """Tracked signal (wrapped into (-pi, pi] in angle mode)."""
        return self._x1

    @property
    def x2(self) -> float:
        """Derivative estimate, input unit per second."""
        return self._x2

    def _power(self, periods: int) -> tuple[float, float, float, float]:
        if periods < 1:
            raise ValueError("periods must be at least 1")
        powers = self._powers  # Ad ** 1 .. Ad ** len(powers), filled as needed
        a11, a12, a21, a22 = powers[1]
        while periods not in powers:
            b11, b12, b21, b22 = powers[len(powers)]
            powers[len(powers) + 1] = (
                b11 * a11 + b12 * a21,
                b11 * a12 + b12 * a22,
                b21 * a11 + b22 * a21,
                b21 * a12 + b22 * a22,
            )
        return powers[periods]

    def step_rate_limited(self, n: float, limit: float, periods: int = 1) -> float:
        """:meth:`step`, then the result held to a rate of ``limit`` (input unit per second):
        x1 moves by at most ``limit * periods * dt`` from where it was (wrapped in angle
        mode) and x2 is clipped to ``[-limit, limit]``, and the next step starts from
        there -- a rate-limited command filter. Returns x2."""
        if not limit >= 0.0:  # NaN too
            raise ValueError(f"a rate limit must be >= 0, got {limit}")
        before = self._x1
        started_on_input = self._fresh and self._init_first
        self.step(n, periods)
        if not started_on_input:  # a first input that sets x1 sets it where it is
            cap = limit * periods * self._dt_s
            moved = self._x1 - before
            if self._angle:
                moved = wrap_pi(moved)
            if moved > cap or moved < -cap:
                x1 = before + (cap if moved > 0.0 else -cap)
                self._x1 = wrap_pi(x1) if self._angle else x1
        x2 = self._x2
        if x2 > limit:
            x2 = self._x2 = limit
        elif x2 < -limit:
            x2 = self._x2 = -limit
        return x2

    def reset(self) -> None:
        """Back to the initial state, as if no input had been seen."""
        self._x1 = 0.0
        self._x2 = 0.0
        self._fresh = True

    def step(self, n: float, periods: int = 1) -> float:
        """Advance ``periods`` dt (a controller that missed steps) with the input n held;
        returns the derivative estimate x2. Exact for the held input: the error state
        evolves by ``Ad ** periods``."""
        if self._fresh:
            self._fresh = False
            if self._init_first:
                self._x1 = n
        e = self._x1 - n
        if self._angle:
            e = wrap_pi(e)
        x2 = self._x2
        if periods == 1:
            a11, a12, a21, a22 = self._a11, self._a12, self._a21, self._a22
        else:
            a11, a12, a21, a22 = self._power(periods)
        x1 = n + a11 * e + a12 * x2
        self._x2 = a21 * e + a22 * x2
        self._x1 = wrap_pi(x1) if self._angle else x1
        return self._x2
