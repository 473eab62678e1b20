"""The desired path p_d(t) of the formation leader (paper Eq. 18).

The family is the paper's: ``x_d = f(t)``, ``y_d = g(x_d)``, ``z_d = h(x_d)``
in NED metres (z is down, so a climbing path has a decreasing h). Each of
f, g and h is a :class:`Series` in one variable s (time for f, north distance
for g and h): a polynomial plus sums of sines and cosines.

Every derivative is analytic. A series differentiates term by term, and the
path's time derivatives follow by the chain rule,
``p' = f' (1, g'(x), h'(x))`` and
``p'' = f'' (1, g', h') + f'^2 (0, g'', h'')`` -- no numerical differencing,
so the leader's reference velocity is the exact derivative of its reference
position.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Harmonic:
    """One term ``amplitude * sin(wavenumber * s + phase)`` (or cos)."""

    amplitude: float
    """Amplitude, in the unit of the series' value (m)."""
    wavenumber: float
    """Angular wavenumber, rad per unit of s (rad/s for f, rad/m for g and h)."""
    phase_rad: float = 0.0
    """Phase at s = 0, rad."""


@dataclass(frozen=True, slots=True)
class Series:
    """``c0 + c1 s + c2 s^2 + ... + sum(sin terms) + sum(cos terms)``.

    Sequences given to the constructor are stored as tuples, so a series is
    hashable and cannot change after construction.
    """

    poly: tuple[float, ...] = ()
    """Polynomial coefficients c0, c1, c2, ...; ck in (value unit) / (s unit)^k."""
    sines: tuple[Harmonic, ...] = ()
    """Terms ``amplitude * sin(wavenumber * s + phase)``."""
    cosines: tuple[Harmonic, ...] = ()
    """Terms ``amplitude * cos(wavenumber * s + phase)``."""

    def __post_init__(self) -> None:
        poly = tuple(float(c) for c in self.poly)
        if not all(math.isfinite(c) for c in poly):
            raise ValueError("polynomial coefficients must be finite")
        for term in (*self.sines, *self.cosines):
            if not (
                math.isfinite(term.amplitude)
                and math.isfinite(term.wavenumber)
                and math.isfinite(term.phase_rad)
            ):
                raise ValueError("harmonic terms must be finite")
        object.__setattr__(self, "poly", poly)
        object.__setattr__(self, "sines", tuple(self.sines))
        object.__setattr__(self, "cosines", tuple(self.cosines))

    @classmethod
    def of(
        cls,
        poly: Sequence[float] = (),
        sines: Sequence[tuple[float, float] | tuple[float, float, float]] = (),
        cosines: Sequence[tuple[float, float] | tuple[float, float, float]] = (),
    ) -> Series:
        """Build from plain numbers: terms as ``(amplitude, wavenumber[, phase_rad])``."""
        return cls(
            poly=tuple(poly),
            sines=tuple(Harmonic(*term) for term in sines),
            cosines=tuple(Harmonic(*term) for term in cosines),
        )

    def jet(self, s: float) -> tuple[float, float, float, float]:
        """Value and first, second and third derivatives in s, in one pass."""
        # Horner's scheme carrying the derivatives along (value, d/ds, d2/2, d3/6).
        p0 = p1 = p2 = p3 = 0.0
        for c in reversed(self.poly):
            p3 = p3 * s + p2
            p2 = p2 * s + p1
            p1 = p1 * s + p0
            p0 = p0 * s + c
        d0, d1, d2, d3 = p0, p1, 2.0 * p2, 6.0 * p3
        for term in self.sines:
            k = term.wavenumber
            arg = k * s + term.phase_rad
            a_sin = term.amplitude * math.sin(arg)
            a_cos = term.amplitude * math.cos(arg)
            d0 += a_sin
            d1 += k * a_cos
            d2 -= k * k * a_sin
            d3 -= k * k * k * a_cos
        for term in self.cosines:
            k = term.wavenumber
            arg = k * s + term.phase_rad
            a_sin = term.amplitude * math.sin(arg)
            a_cos = term.amplitude * math.cos(arg)
            d0 += a_cos
            d1 -= k * a_sin
            d2 -= k * k * a_cos
            d3 += k * k * k * a_sin
        return d0, d1, d2, d3

    def value(self, s: float) -> float:
        """The series at s."""
        return self.jet(s)[0]

    def first(self, s: float) -> float:
        """d/ds of the series at s."""
        return self.jet(s)[1]

    def second(self, s: float) -> float:
        """d2/ds2 of the series at s."""
        return self.jet(s)[2]

    def third(self, s: float) -> float:
        """d3/ds3 of the series at s."""
        return self.jet(s)[3]


class PathPoint(NamedTuple):
    """The desired path at one time, all NED."""

    time_s: float
    """Time on the path, s."""
    pos_ned_m: Vec3
    """Position p_d(t), m."""
    vel_ned_m_s: Vec3
    """Exact time derivative p_d'(t), m/s."""
    accel_ned_m_s2: Vec3
    """Exact second time derivative p_d''(t), m/s^2."""


@dataclass(frozen=True, slots=True)
class DesiredPath:
    """``p_d(t) = (f(t), g(f(t)), h(f(t)))`` in NED metres (paper Eq. 18)."""

    x_of_t: Series
    """f: north position (m) as a function of time (s)."""
    y_of_x: Series
    """g: east position (m) as a function of north position (m)."""
    z_of_x: Series
    """h: down position (m) as a function of north position (m)."""

    def position_ned_m(self, time_s: float) -> Vec3:
        """p_d(t), m."""
        x = self.x_of_t.value(time_s)
        return (x, self.y_of_x.value(x), self.z_of_x.value(x))

    def velocity_ned_m_s(self, time_s: float) -> Vec3:
        """p_d'(t) by the chain rule: ``(f', g'(x) f', h'(x) f')``, m/s."""
        x, f1, _, _ = self.x_of_t.jet(time_s)
        return (f1, self.y_of_x.first(x) * f1, self.z_of_x.first(x) * f1)

    def acceleration_ned_m_s2(self, time_s: float) -> Vec3:
        """p_d''(t): ``f'' (1, g', h') + f'^2 (0, g'', h'')``, m/s^2."""
        return self.at(time_s).accel_ned_m_s2

    def at(self, time_s: float) -> PathPoint:
        """Position, velocity and acceleration at one time, in one evaluation."""
        x, f1, f2, _ = self.x_of_t.jet(time_s)
        y, g1, g2, _ = self.y_of_x.jet(x)
        z, h1, h2, _ = self.z_of_x.jet(x)
        f1_sq = f1 * f1
        return PathPoint(
            time_s,
            (x, y, z),
            (f1, g1 * f1, h1 * f1),
            (f2, f2 * g1 + f1_sq * g2, f2 * h1 + f1_sq * h2),
        )


PAPER_CASE_1 = DesiredPath(
    x_of_t=Series.of(poly=(0.0, 1.0)),
    y_of_x=Series.of(poly=(0.5, 0.5), sines=[(1.0, 0.5)]),
    z_of_x=Series.of(poly=(0.0, 1.0)),
)
"""Case 1 (Section 4.1): ``[t, sin(0.5 x) + 0.5 x + 0.5, x]``."""

PAPER_CASE_2 = DesiredPath(
    x_of_t=Series.of(poly=(0.0, 1.0)),
    y_of_x=Series.of(sines=[(5.0, 0.5)]),
    z_of_x=Series.of(poly=(0.0, 0.5), cosines=[(5.0, 0.5)]),
)
"""Cases 2 and 3 (Sections 4.2, 4.3): ``[t, 5 sin(0.5 x), 5 cos(0.5 x) + 0.5 x]``."""
