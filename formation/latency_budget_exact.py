"""The exact delay margin of ``xi' = A xi + A_d xi(t - h)`` with A_d of rank one.

Its characteristic quasi-polynomial is ``p(s) + q(s) e^{-sh}`` with
``p(s) = det(sI - A)`` and ``p + q = det(sI - A - A_d)`` (the determinant is
affine in ``e^{-sh}`` when A_d has rank one). A root crosses the imaginary axis at
``s = j w`` only where ``|p(jw)| = |q(jw)|`` -- the real roots of the polynomial
``|p(jw)|^2 - |q(jw)|^2`` -- and then at the delays ``h`` with
``e^{-jwh} = -p(jw) / q(jw)``. Stable at h = 0 (p + q Hurwitz), the system is
stable for every delay below the smallest such h: that is the margin (infinite
when no frequency crosses; zero when unstable without delay). The scalar
``e' = -k e(t - h)`` gives ``w = k``, ``h = pi / (2 k)``.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numpy.polynomial import polynomial as npoly

from formation.latency_budget_model import DelaySystem, FloatArray

_RANK_TOLERANCE = 1e-9
_REAL_ROOT_TOLERANCE = 1e-7
_NEWTON_STEPS = 20
_CROSSING_TOLERANCE = 1e-9
"""|log|p| - log|q|| at an accepted crossing."""


def quasi_polynomial(system: DelaySystem) -> tuple[FloatArray, FloatArray]:
    """``(p, q)`` coefficients, lowest power first."""
    a, a_d = system.a, system.a_d
    singular = np.linalg.svd(a_d, compute_uv=False)
    if len(singular) > 1 and singular[1] > _RANK_TOLERANCE * max(1.0, singular[0]):
        raise ValueError("the exact margin here needs a delayed matrix of rank one")
    p = np.asarray(np.poly(a)[::-1].real, dtype=np.float64)
    q = np.asarray(np.poly(a + a_d)[::-1].real, dtype=np.float64) - p
    scale = float(np.max(np.abs(q))) if len(q) else 0.0
    q[np.abs(q) <= 1e-12 * max(scale, 1.0)] = 0.0
    return p, q


def _on_axis(c: FloatArray) -> npt.NDArray[np.complex128]:
    """Coefficients in w of ``c(jw)``."""
    return c * (1j ** np.arange(len(c)))


def crossing_frequencies_rad_s(p: FloatArray, q: FloatArray) -> list[float]:
    """The w > 0 at which ``|p(jw)| = |q(jw)|``: the polynomial's real roots, each
    polished by Newton steps on ``log|p(jw)| - log|q(jw)|`` and kept only if that
    vanishes there (a root of ill-conditioned coefficients may be no crossing)."""
    pj, qj = _on_axis(p), _on_axis(q)
    diff = npoly.polysub(npoly.polymul(pj, np.conj(pj)), npoly.polymul(qj, np.conj(qj))).real
    nonzero = np.flatnonzero(np.abs(diff) > 1e-12 * float(np.max(np.abs(diff))))
    if len(nonzero) == 0:
        return []
    out: list[float] = []
    for r in npoly.polyroots(diff[: nonzero[-1] + 1]):
        if abs(r.imag) > _REAL_ROOT_TOLERANCE * max(1.0, abs(r)) or r.real <= 0.0:
            continue
        w = _polished(float(r.real), p, q)
        if w is not None and all(abs(w - seen) > 1e-9 * w for seen in out):
            out.append(w)
    return sorted(out)


def _log_ratio(w: float, p: FloatArray, q: FloatArray) -> tuple[float, float]:
    """``log|p(jw)| - log|q(jw)|`` and its derivative in w."""
    s = 1j * w
    pv, qv = npoly.polyval(s, p), npoly.polyval(s, q)
    dp, dq = npoly.polyval(s, npoly.polyder(p)), npoly.polyval(s, npoly.polyder(q))
    value = math.log(abs(pv)) - math.log(abs(qv))
    slope = (1j * dp / pv - 1j * dq / qv).real
    return value, float(slope)


def _polished(w: float, p: FloatArray, q: FloatArray) -> float | None:
    for _ in range(_NEWTON_STEPS):
        value, slope = _log_ratio(w, p, q)
        if abs(value) < _CROSSING_TOLERANCE or slope == 0.0:
            break
        w_next = w - value / slope
        if not (w_next > 0.0 and math.isfinite(w_next)):
            return None
        w = w_next
    value, _ = _log_ratio(w, p, q)
    return w if abs(value) < _CROSSING_TOLERANCE else None


def stable_without_delay(system: DelaySystem) -> bool:
    """``A + A_d`` Hurwitz."""
    return bool(np.all(np.linalg.eigvals(system.a + system.a_d).real < 0.0))


def exact_margin_s(system: DelaySystem) -> float:
    """The largest h such that the system is stable for every delay in [0, h):
    0.0 if it is unstable without delay, ``math.inf`` if no delay destabilises it."""
    if not stable_without_delay(system):
        return 0.0
    p, q = quasi_polynomial(system)
    margin = math.inf
    for w in crossing_frequencies_rad_s(p, q):
        s = 1j * w
        qv = npoly.polyval(s, q)
        if qv == 0:
            continue
        z = -npoly.polyval(s, p) / qv
        h = (-math.atan2(z.imag, z.real)) % (2.0 * math.pi) / w
        margin = min(margin, h)
    return margin
