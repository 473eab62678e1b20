"""A sufficient delay bound from a Lyapunov-Krasovskii LMI (what the paper's Theorem 2 intends).

The paper's Gamma(h) cannot be used as printed (docs/paper-notes.md). This is the
standard Jensen-inequality condition for ``x' = A x + A_d x(t - h)`` (E. Fridman,
"Tutorial on Lyapunov-based methods for time-delay systems", European Journal of
Control 20 (2014), Section 3; K. Gu, V. Kharitonov, J. Chen, "Stability of
Time-Delay Systems", 2003): with

    V = x' P x + int_{t-h}^t x' S x + h int_{-h}^0 int_{t+th}^t xdot' R xdot,

``V' <= 0`` for every delay in [0, h] if P, S, R > 0 and

    [[P A + A' P + S - R,  P A_d + R,   h A' R  ],
     [        *,           -(S + R),   h A_d' R ],
     [        *,               *,         -R    ]]  < 0.

Feasible for some h > 0 when ``A + A_d`` is Hurwitz; the bound is the largest such
h, found by doubling then bisection. Each feasibility problem is solved with
cvxpy (Clarabel, an open interior-point solver; SCS if Clarabel is missing), and a
solution is believed only when its matrices check out in numpy: definite, with the
LMI's largest eigenvalue below zero. cvxpy is imported here only, on first use.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import scipy.linalg

from formation.latency_budget_exact import stable_without_delay
from formation.latency_budget_model import DelaySystem, FloatArray

MARGIN = 1e-6
"""The strictness of the LMI: ``LMI <= -MARGIN I``, ``S, R >= MARGIN I``, ``P >= I``."""
RELATIVE_TOLERANCE = 1e-3
"""The bisection stops when the bracket is this narrow relative to the bound."""
MAX_DELAY_S = 100.0
"""Feasible beyond this: reported as this (a bound, so never an overstatement)."""
MIN_DELAY_S = 1e-6
"""Infeasible down to this: no bound (0.0)."""


def balanced(system: DelaySystem) -> DelaySystem:
    """The same system in diagonally scaled coordinates (``T^-1 A T``): the LMI's
    feasibility does not change, its conditioning does (R^2 of the differentiator
    against 1 of the position)."""
    _, (scale, _) = scipy.linalg.matrix_balance(
        np.abs(system.a) + np.abs(system.a_d), permute=False, separate=True
    )
    t = np.diag(scale)
    t_inv = np.diag(1.0 / scale)
    return DelaySystem(t_inv @ system.a @ t, t_inv @ system.a_d @ t)


def _solver(cp: Any) -> str:
    installed = cp.installed_solvers()
    return "CLARABEL" if "CLARABEL" in installed else "SCS"


def lmi_matrix(
    system: DelaySystem, h_s: float, p: FloatArray, s: FloatArray, r: FloatArray
) -> FloatArray:
    """The LMI's matrix for given P, S, R (what a solution is checked against)."""
    a, a_d = system.a, system.a_d
    out: FloatArray = np.block(
        [
            [p @ a + a.T @ p + s - r, p @ a_d + r, h_s * a.T @ r],
            [(p @ a_d + r).T, -(s + r), h_s * a_d.T @ r],
            [h_s * r @ a, h_s * r @ a_d, -r],
        ]
    )
    return out


class JensenLmi:
    """The LMI of one system, built once with the delay as a cvxpy parameter (each
    solve then skips cvxpy's compilation)."""

    def __init__(self, system: DelaySystem) -> None:
        import cvxpy as cp

        self.system = system
        n = system.a.shape[0]
        a, a_d = system.a, system.a_d
        self._h = cp.Parameter(nonneg=True)
        self._p = cp.Variable((n, n), symmetric=True)
        self._s = cp.Variable((n, n), symmetric=True)
        self._r = cp.Variable((n, n), symmetric=True)
        p, s, r, h = self._p, self._s, self._r, self._h
        block = cp.bmat(  # type: ignore[attr-defined]
            [
                [p @ a + a.T @ p + s - r, p @ a_d + r, h * (a.T @ r)],
                [a_d.T @ p + r, -(s + r), h * (a_d.T @ r)],
                [h * (r @ a), h * (r @ a_d), -r],
            ]
        )
        eye = np.eye(n)
        constraints = [
            0.5 * (block + block.T) << -MARGIN * np.eye(3 * n),
            p >> eye,
            s >> MARGIN * eye,
            r >> MARGIN * eye,
        ]
        self._problem = cp.Problem(cp.Minimize(0), constraints)
        self._solver = _solver(cp)
        self._solver_error = cp.error.SolverError

    def feasible(self, h_s: float) -> bool:
        """The LMI has a checked solution at delay ``h_s``."""
        self._h.value = h_s
        try:
            with warnings.catch_warnings():
                # "may be inaccurate": the numpy check below decides, not the solver's status.
                warnings.simplefilter("ignore", UserWarning)
                self._problem.solve(solver=self._solver)  # type: ignore[no-untyped-call]
        except self._solver_error:
            return False
        values = (self._p.value, self._s.value, self._r.value)
        if self._problem.status not in ("optimal", "optimal_inaccurate") or any(
            v is None for v in values
        ):
            return False
        p, s, r = (np.asarray(v, dtype=np.float64) for v in values)
        return _checks_out(self.system, h_s, p, s, r)


def feasible(system: DelaySystem, h_s: float) -> bool:
    """The LMI has a checked solution at delay ``h_s``."""
    return JensenLmi(system).feasible(h_s)


def _checks_out(
    system: DelaySystem, h_s: float, p: FloatArray, s: FloatArray, r: FloatArray
) -> bool:
    p, s, r = (0.5 * (m + m.T) for m in (p, s, r))
    definite = all(np.linalg.eigvalsh(m)[0] > 0.0 for m in (p, s, r))
    return definite and float(np.linalg.eigvalsh(lmi_matrix(system, h_s, p, s, r))[-1]) < 0.0


def lmi_bound_s(
    system: DelaySystem,
    relative_tolerance: float = RELATIVE_TOLERANCE,
    first_try_s: float = 0.01,
) -> float:
    """The largest delay the LMI proves stable for (0.0 if none), to
    ``relative_tolerance``: doubling from ``first_try_s`` (a guess, e.g. the exact
    margin, saves solves; it bounds nothing), then bisection."""
    if not stable_without_delay(system):
        return 0.0
    lmi = JensenLmi(balanced(system))
    lo, hi = 0.0, first_try_s
    while lmi.feasible(hi):
        lo, hi = hi, 2.0 * hi
        if hi > MAX_DELAY_S:
            return MAX_DELAY_S
    while lo == 0.0:
        hi /= 2.0
        if hi < MIN_DELAY_S:
            return 0.0
        if lmi.feasible(hi):
            lo, hi = hi, 2.0 * hi
    while hi - lo > relative_tolerance * lo:
        mid = 0.5 * (lo + hi)
        if lmi.feasible(mid):
            lo = mid
        else:
            hi = mid
    return lo
