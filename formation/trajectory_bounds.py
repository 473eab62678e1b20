"""Can a desired path be flown within the input bounds? (paper Eqs. 19-31, re-derived).

For ``x = f(t)``, ``y = g(x)``, ``z = h(x)`` (NED, z down), with ' = d/dt on
f and d/dx on g and h, ``S = sqrt(1 + g'^2 + h'^2)`` and
``G = sqrt(1 + g'^2)``, the exact inverse kinematics of Eq. (1)
(``v = |p'|``, ``chi = atan2(ydot, xdot)``,
``gamma = -atan2(zdot, hypot(xdot, ydot))``; ``a_x = vdot``,
``a_y = -v gammadot``, ``a_z = v chidot``) give the inputs a UAV needs to fly
the path exactly:

* ``a_x = sgn(f') f'' S + f' |f'| (g' g'' + h' h'') / S``
* ``a_y = f'^2 (h'' (1 + g'^2) - h' g' g'') / (S G)``
* ``a_z = S f' |f'| g'' / (1 + g'^2)``

(for ``f' > 0``, as in all the paper's cases, ``sgn(f') = 1`` and
``f' |f'| = f'^2``).

Differences from the printed Eqs. (21)-(23), which do not follow from
Eqs. (12)-(17) and fail a finite-difference check: over the common ``S``,
(21) has ``f' (g'' + h'')`` and ``f'' (g' + h')`` where
``f'^2 (g' g'' + h' h'')`` and ``f'' (1 + g'^2 + h'^2)`` belong; (22) has
``-f' h' (1 + g'^2 - g' g'')``, i.e. h' where h'' belongs in the first term,
one factor of f' instead of two and a leading minus (the sign above, with
gammadot = -a_y / v, is checked against finite differences in the tests);
(23) has one factor of f' instead of ``f' |f'|``. Eqs. (27)-(29) substitute
the sups into denominators and differences, which does not give upper
bounds, and Eq. (30) is garbled further (``sqrt(a_xmax)``). The sufficient
conditions here use only ``S >= 1`` and ``G >= 1``:

* ``|a_x| <= sup|f''| sqrt(1 + l1^2 + m1^2) + sup f'^2 (l1 l2 + m1 m2)``
* ``|a_y| <= sup f'^2 (m2 (1 + l1^2) + m1 l1 l2)``
* ``|a_z| <= sqrt(1 + l1^2 + m1^2) sup f'^2 l2``

with ``l1 = sup|g'|``, ``l2 = sup|g''|``, ``m1 = sup|h'|``, ``m2 = sup|h''|``
(the paper's lambda and mu, Eqs. 19-20) over the x flown during the check.
They are the plain bounds; tighter ones exist (``G / S <= 1`` turns
``m2 (1 + l1^2)`` into ``m2``), so a failed sufficient condition says only
"not proven": the exact maxima decide.

Every sup is taken over a dense sample of times (analytic derivatives at
each sample), so it can miss a peak narrower than the sampling step; the
default step is far finer than the paths' wavelengths.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.trajectory import DesiredPath

Vec3 = tuple[float, float, float]
Flags3 = tuple[bool, bool, bool]


@dataclass(frozen=True, slots=True)
class TrajectoryBounds:
    """The verdict of the bounds check, with the numbers behind it."""

    duration_s: float
    """Length of the checked part of the path, from t = 0, s."""
    samples: int
    """Number of sampled times."""
    lambda1: float
    """sup |g'| over the x flown (dimensionless)."""
    lambda2: float
    """sup |g''|, 1/m."""
    mu1: float
    """sup |h'| (dimensionless)."""
    mu2: float
    """sup |h''|, 1/m."""
    sup_f_dot_m_s: float
    """sup |f'|, m/s."""
    sup_f_ddot_m_s2: float
    """sup |f''|, m/s^2."""
    a_max_m_s2: Vec3
    """The bounds checked against, (a_x, a_y, a_z), m/s^2."""
    sufficient_bound_m_s2: Vec3
    """Upper bounds on |a_x|, |a_y|, |a_z| from the sups alone, m/s^2."""
    max_required_m_s2: Vec3
    """Largest |a_x|, |a_y|, |a_z| the exact inverse kinematics need, m/s^2."""
    time_of_max_required_s: Vec3
    """When each of those maxima occurs, s."""
    sufficient_within_limits: Flags3
    """Per axis: the sufficient bound is within a_max."""
    required_within_limits: Flags3
    """Per axis: the exact requirement is within a_max."""

    @property
    def sufficient_condition_holds(self) -> bool:
        """The sufficient condition proves the path flyable on every axis."""
        return all(self.sufficient_within_limits)

    @property
    def flyable(self) -> bool:
        """The exact inputs along the path stay within the bounds on every axis."""
        return all(self.required_within_limits)


def required_accel_m_s2(path: DesiredPath, time_s: float) -> Vec3:
    """The exact ``(a_x, a_y, a_z)`` of Eq. (1) that flies the path at ``time_s``."""
    x, f1, f2, _ = path.x_of_t.jet(time_s)
    _, g1, g2, _ = path.y_of_x.jet(x)
    _, h1, h2, _ = path.z_of_x.jet(x)
    one_g = 1.0 + g1 * g1
    big_g = math.sqrt(one_g)
    big_s = math.sqrt(one_g + h1 * h1)
    f_sq_signed = f1 * abs(f1)
    sign_f = -1.0 if f1 < 0.0 else 1.0
    return (
        sign_f * f2 * big_s + f_sq_signed * (g1 * g2 + h1 * h2) / big_s,
        f1 * f1 * (h2 * one_g - h1 * g1 * g2) / (big_s * big_g),
        big_s * f_sq_signed * g2 / one_g,
    )


def check_trajectory_bounds(
    path: DesiredPath, duration_s: float, a_max_m_s2: Vec3, step_s: float = 0.005
) -> TrajectoryBounds:
    """Sample ``[0, duration_s]`` every ``step_s`` (or finer) and check the bounds."""
    if not (duration_s > 0.0 and math.isfinite(duration_s)):
        raise ValueError("duration_s must be positive and finite")
    if not step_s > 0.0:
        raise ValueError("step_s must be positive")
    if any(not a > 0.0 for a in a_max_m_s2):
        raise ValueError("a_max_m_s2 must be positive")
    samples = max(2, math.ceil(duration_s / step_s)) + 1
    l1 = l2 = m1 = m2 = sup_f1 = sup_f2 = 0.0
    peak = [0.0, 0.0, 0.0]
    peak_time = [0.0, 0.0, 0.0]
    for k in range(samples):
        t = duration_s * k / (samples - 1)
        x, f1, f2, _ = path.x_of_t.jet(t)
        _, g1, g2, _ = path.y_of_x.jet(x)
        _, h1, h2, _ = path.z_of_x.jet(x)
        l1, l2 = max(l1, abs(g1)), max(l2, abs(g2))
        m1, m2 = max(m1, abs(h1)), max(m2, abs(h2))
        sup_f1, sup_f2 = max(sup_f1, abs(f1)), max(sup_f2, abs(f2))
        for axis, a in enumerate(required_accel_m_s2(path, t)):
            if abs(a) > peak[axis]:
                peak[axis] = abs(a)
                peak_time[axis] = t
    sup_f1_sq = sup_f1 * sup_f1
    root = math.sqrt(1.0 + l1 * l1 + m1 * m1)
    bound = (
        sup_f2 * root + sup_f1_sq * (l1 * l2 + m1 * m2),
        sup_f1_sq * (m2 * (1.0 + l1 * l1) + m1 * l1 * l2),
        root * sup_f1_sq * l2,
    )
    required = (peak[0], peak[1], peak[2])
    return TrajectoryBounds(
        duration_s=duration_s,
        samples=samples,
        lambda1=l1,
        lambda2=l2,
        mu1=m1,
        mu2=m2,
        sup_f_dot_m_s=sup_f1,
        sup_f_ddot_m_s2=sup_f2,
        a_max_m_s2=a_max_m_s2,
        sufficient_bound_m_s2=bound,
        max_required_m_s2=required,
        time_of_max_required_s=(peak_time[0], peak_time[1], peak_time[2]),
        sufficient_within_limits=(
            bound[0] <= a_max_m_s2[0],
            bound[1] <= a_max_m_s2[1],
            bound[2] <= a_max_m_s2[2],
        ),
        required_within_limits=(
            required[0] <= a_max_m_s2[0],
            required[1] <= a_max_m_s2[1],
            required[2] <= a_max_m_s2[2],
        ),
    )
