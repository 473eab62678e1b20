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

Ad was ``scipy.linalg.expm``; a companion runs on small computers and importing
``scipy.linalg`` cost it about 0.25 s and 30 MB (issue 11), so :func:`expm_2x2`
does in plain Python floats what scipy's expm does for a 2 x 2, operation for
operation, including how its BLAS/LAPACK calls round (fused multiply-adds), and
gives the same doubles: the closed form of the 2 x 2 exponential does not (it
differs in the last bits, and the formation's figures and its networked vs
in-memory truth are compared exactly). tests/test_differentiator.py checks it
against scipy on every Pade order and scaling.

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
from fractions import Fraction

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
    def damping_ratio(self) -> float:
        """zeta of the continuous transfer function."""
        return 1.0 / (2.0 * math.sqrt(2.0)) if self.form is DifferentiatorForm.PAPER else 1.0


Mat2 = tuple[tuple[float, float], tuple[float, float]]


@functools.lru_cache(maxsize=64)
def transition_matrix(params: DifferentiatorParams) -> Mat2:
    """Ad = expm(A dt) of the error state ``(x1 - n, x2)``, the doubles scipy's expm gives
    (about 0.4 ms, hence cached: every controller builds several differentiators)."""
    r = params.r_per_s
    if params.form is DifferentiatorForm.PAPER:
        c0, c1 = 2.0 * r * r, r
    else:
        c0, c1 = r * r, 2.0 * r
    dt = params.dt_s
    return expm_2x2(((0.0 * dt, 1.0 * dt), (-c0 * dt, -c1 * dt)))


# --- scipy.linalg.expm of a 2 x 2, operation for operation ---------------------------
#
# scipy (1.17, scipy/linalg/src/_matfuncs_expm.c) picks a Pade order m and a scaling s
# from norms of powers of A (Al-Mohy & Higham 2009), forms U and V, solves
# (V - U) X = U by LU and returns (I + 2 X) squared s times. Its products are OpenBLAS
# dgemm/dgemv and its solve dgetrf/dgetrs('T'), which on 2 x 2 round as below (fused
# multiply-adds where the kernels use them); the rest is plain C double arithmetic.
# tests/test_differentiator.py checks the result against scipy bit for bit.

_THETA = (
    1.495585217958292e-002,
    2.539398330063230e-001,
    9.504178996162932e-001,
    2.097847961257068e000,
    4.250000000000000e000,
)
_COEFF = (
    1.1191048088221578e-11,
    1.1167770708198077e-06,
    4.9826124310493469e-01,
    6.5662862500000000e05,
    1.2573361865339437e19,
)


def _fma(a: float, b: float, c: float) -> float:
    """``a * b + c`` rounded once (math.fma from Python 3.13)."""
    exact = Fraction(a) * Fraction(b) + Fraction(c)
    return float(exact) if exact else a * b + c


def _mm(x: Mat2, y: Mat2) -> Mat2:
    """``x @ y`` as OpenBLAS's dgemm rounds it: the k = 1 term fused onto the k = 0 one."""
    (x00, x01), (x10, x11) = x
    (y00, y01), (y10, y11) = y
    return (
        (_fma(x01, y10, x00 * y00), _fma(x01, y11, x00 * y01)),
        (_fma(x11, y10, x10 * y00), _fma(x11, y11, x10 * y01)),
    )


def _norm1(x: Mat2) -> float:
    (x00, x01), (x10, x11) = x
    return max(0.0, abs(x00) + abs(x10), abs(x01) + abs(x11))


def _spin(abs_a: Mat2, v: tuple[float, float], times: int) -> tuple[float, float]:
    """``v <- |A|^T v`` (dgemv of the C array), ``times`` times."""
    (a00, a01), (a10, a11) = abs_a
    v0, v1 = v
    for _ in range(times):
        v0, v1 = _fma(a10, v1, a00 * v0), _fma(a11, v1, a01 * v0)
    return v0, v1


_DEGREES = (6, 10, 14, 18, 26.0)


def _lm(v: tuple[float, float], norm_a: float, k: int) -> int:
    """scipy's ``lm`` from the 1-norm estimate of |A|^(2 m_k + 1) in ``v``."""
    return max(math.ceil(math.log2(max(0.0, *v) / norm_a / _COEFF[k]) / _DEGREES[k]), 0)


def _combine(terms: tuple[tuple[float, Mat2], ...], diagonal: float | None) -> Mat2:
    """``sum_k b_k X_k`` left to right (a b of 1.0 is no multiplication), plus a diagonal."""

    def entry(i: int, j: int) -> float:
        total = 0.0
        for k, (b, x) in enumerate(terms):
            term = x[i][j] if b == 1.0 else b * x[i][j]
            total = term if k == 0 else total + term
        if diagonal is not None and i == j:
            total += diagonal
        return total

    return ((entry(0, 0), entry(0, 1)), (entry(1, 0), entry(1, 1)))


def _scale(x: Mat2, f: float) -> Mat2:
    return ((x[0][0] * f, x[0][1] * f), (x[1][0] * f, x[1][1] * f))


Powers = tuple[Mat2, Mat2, Mat2, Mat2, Mat2]
"""A, A^2, A^4, A^6 and A^8 (A^8 only for m = 9, else A^6 again)."""


def _pade_order_and_scaling(a: Mat2) -> tuple[int, int, Powers]:
    """scipy's pick_pade_structure: the order m, the scaling s and the scaled powers."""
    abs_a = ((abs(a[0][0]), abs(a[0][1])), (abs(a[1][0]), abs(a[1][1])))
    v = _spin(abs_a, (1.0, 1.0), 1)
    norm_a = max(0.0, *v)
    a2 = _mm(a, a)
    a4 = _mm(a2, a2)
    a6 = _mm(a2, a4)
    d4 = _norm1(a4) ** 0.25
    d6 = _norm1(a6) ** (1.0 / 6.0)
    eta0 = max(d4, d6)
    v = _spin(abs_a, v, 6)
    if eta0 < _THETA[0] and _lm(v, norm_a, 0) == 0:
        return 3, 0, (a, a2, a4, a6, a6)
    v = _spin(abs_a, v, 4)
    if eta0 < _THETA[1] and _lm(v, norm_a, 1) == 0:
        return 5, 0, (a, a2, a4, a6, a6)
    a8 = _mm(a4, a4)
    d8 = _norm1(a8) ** 0.125
    eta2 = max(d6, d8)
    v = _spin(abs_a, v, 4)
    if eta2 < _THETA[2] and _lm(v, norm_a, 2) == 0:
        return 7, 0, (a, a2, a4, a6, a6)
    v = _spin(abs_a, v, 4)
    if eta2 < _THETA[3] and _lm(v, norm_a, 3) == 0:
        return 9, 0, (a, a2, a4, a6, a8)
    a10 = _mm(a4, a6)
    d10 = _norm1(a10) ** 0.1
    eta4 = min(eta2, max(d8, d10))
    s = max(math.ceil(math.log2(eta4 / _THETA[4])), 0)
    if s != 0:
        abs_a = _scale(abs_a, 2.0 ** (-s))
        f = 2.0 ** (-19.0 * s)
        v = (v[0] * f, v[1] * f)
        norm_a *= 2.0 ** (-s)
    v = _spin(abs_a, v, 8)
    s += _lm(v, norm_a, 4)
    if s != 0:
        a, a2 = _scale(a, 2.0 ** (-s)), _scale(a2, 4.0 ** (-s))
        a4, a6 = _scale(a4, 16.0 ** (-s)), _scale(a6, 64.0 ** (-s))
    return 13, s, (a, a2, a4, a6, a6)


def _mm_add(x: Mat2, y: Mat2, c: Mat2) -> Mat2:
    """``x @ y + c`` as dgemm with beta = 1 rounds it."""
    p = _mm(x, y)
    return ((p[0][0] + c[0][0], p[0][1] + c[0][1]), (p[1][0] + c[1][0], p[1][1] + c[1][1]))


def _pade_uv(m: int, powers: Powers) -> tuple[Mat2, Mat2]:
    """scipy's U and V of the order-m Pade approximant."""
    a, a2, a4, a6, a8 = powers
    if m == 3:
        # dgemm with beta = 60: the product, then 60 A fused onto it.
        p = _mm(a, a2)
        u = (
            (_fma(60.0, a[0][0], p[0][0]), _fma(60.0, a[0][1], p[0][1])),
            (_fma(60.0, a[1][0], p[1][0]), _fma(60.0, a[1][1], p[1][1])),
        )
        return u, _combine(((12.0, a2),), 120.0)
    if m == 5:
        w = _combine(((1.0, a4), (420.0, a2)), 15120.0)
        v = _combine(((30.0, a4), (3360.0, a2)), 30240.0)
        return _mm(a, w), v
    if m == 7:
        w = _combine(((1.0, a6), (1512.0, a4), (277200.0, a2)), 8648640.0)
        v = _combine(((56.0, a6), (25200.0, a4), (1995840.0, a2)), 17297280.0)
        return _mm(a, w), v
    if m == 9:
        w = _combine(((1.0, a8), (3960.0, a6), (2162160.0, a4), (302702400.0, a2)), 8821612800.0)
        v = _combine(
            ((90.0, a8), (110880.0, a6), (30270240.0, a4), (2075673600.0, a2)), 17643225600.0
        )
        return _mm(a, w), v
    b = (
        64764752532480000.0,
        32382376266240000.0,
        7771770303897600.0,
        1187353796428800.0,
        129060195264000.0,
        10559470521600.0,
        670442572800.0,
        33522128640.0,
        1323241920.0,
        40840800.0,
        960960.0,
        16380.0,
        182.0,
    )
    n = _combine(((b[7], a6), (b[5], a4), (b[3], a2)), b[1])
    q = _combine(((b[12], a6), (b[10], a4), (b[8], a2)), None)
    r = _combine(((b[6], a6), (b[4], a4), (b[2], a2)), b[0])
    k = _combine(((1.0, a6), (b[11], a4), (b[9], a2)), None)
    # scipy's last dgemm has beta = 1 onto A^6 (its scratch): A^6 is added to U (next to
    # b1 A, about 3e16 A, it is negligible; reproduced for the same doubles).
    return _mm_add(a, _mm_add(a6, k, n), a6), _mm_add(a6, q, r)


def expm_2x2(a: Mat2) -> Mat2:
    """``scipy.linalg.expm`` of a 2 x 2 whose off-diagonal entries are both non-zero."""
    if a[0][1] == 0.0 or a[1][0] == 0.0:
        raise ValueError("expm_2x2 reproduces scipy's general path only")
    m, s, powers = _pade_order_and_scaling(a)
    u, v = _pade_uv(m, powers)
    # (V - U) X = U by dgetrf/dgetrs('T') of the transpose (the C array read as Fortran).
    (f00, f10), (f01, f11) = (
        (v[0][0] - u[0][0], v[0][1] - u[0][1]),
        (v[1][0] - u[1][0], v[1][1] - u[1][1]),
    )
    pivot = abs(f10) > abs(f00)
    if pivot:
        f00, f01, f10, f11 = f10, f11, f00, f01
    lower = f10 * (1.0 / f00)
    u11 = f11 - lower * f01
    x: list[list[float]] = [[0.0, 0.0], [0.0, 0.0]]
    for j in range(2):
        y0 = u[0][j] * (1.0 / f00)
        y1 = _fma(-f01, y0, u[1][j]) * (1.0 / u11)
        w0 = _fma(-lower, y1, y0)
        x[0][j], x[1][j] = (y1, w0) if pivot else (w0, y1)
    e: Mat2 = ((x[0][0] * 2.0 + 1.0, x[0][1] * 2.0), (x[1][0] * 2.0, x[1][1] * 2.0 + 1.0))
    for _ in range(s):
        e = _mm(e, e)
    return e


class SecondOrderDifferentiator:
    """Stateful Eq. (11) differentiator stepped at its fixed dt."""

    __slots__ = (
        "_a11",
        "_a12",
        "_a21",
        "_a22",
        "_angle",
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
