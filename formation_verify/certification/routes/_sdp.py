"""The decay-rate SDP shared by the constant (a) and polytopic (b) routes (float stage, cvxpy + Clarabel).

Soundness of this stage is irrelevant (the exact check decides); the bisection tolerance and
the final back-off :data:`~formation_verify.defaults.RATE_BACKOFF` trade tightness for an
exact-check margin: the solver's P at ``lambda_f`` satisfies the LMI at ``lambda_f (1 - backoff)``
with slack ``2 backoff lambda_f P >= 2 backoff lambda_f I``.  Only the status ``"optimal"``
counts (:data:`~formation_verify.defaults.SOLVER_OK`): ``optimal_inaccurate`` never does.
"""
from __future__ import annotations

import warnings
from typing import Sequence

import numpy as np

from formation_verify.defaults import P_CAP, RATE_BACKOFF, SOLVER_OK

__all__ = ["DecayProblem", "maximize_rate"]


class DecayProblem:
    """A parametrized decay-rate SDP: one P, the LMIs ``A^T P + P A + 2 lambda P <= 0``, lambda a Parameter.

    ``P >= I``, ``P <= t I`` with ``t <= P_CAP`` minimized (a conditioning bound).
    """

    def __init__(self, n: int, matrices: Sequence[np.ndarray]):
        import cvxpy as cp  # third-party, imported when a solve is needed (fast CLI start-up)

        self._cp = cp
        self.P = cp.Variable((n, n), symmetric=True)
        self.lam = cp.Parameter(nonneg=True)
        self.t = cp.Variable()
        eye = np.eye(n)
        cons = [self.P >> eye, self.P << self.t * eye]
        for A in matrices:
            body = A.T @ self.P + self.P @ A + 2 * self.lam * self.P
            cons.append(0.5 * (body + body.T) << 0)
        cons.append(self.t <= P_CAP)
        self.problem = cp.Problem(cp.Minimize(self.t), cons)

    def solve(self, lam: float) -> np.ndarray | None:
        """P at rate ``lam``, or None unless the solver reports ``optimal``."""
        self.lam.value = lam
        try:
            with warnings.catch_warnings():
                # cvxpy warns "Solution may be inaccurate" on optimal_inaccurate: that status is refused just
                # below, so the warning only alarmed users of sweeps and tuning (seen in a 40 x 40 sweep)
                warnings.filterwarnings("ignore", message="Solution may be inaccurate", category=UserWarning)
                self.problem.solve(solver=self._cp.CLARABEL)
        except self._cp.error.SolverError:
            return None
        if self.problem.status not in SOLVER_OK:
            return None
        return np.array(self.P.value, dtype=float)


def maximize_rate(problem: DecayProblem, upper: float, tol: float) -> tuple[float, np.ndarray | None, int]:
    """Largest lambda in (0, upper] found feasible (first just below ``upper``, then bisection), backed off.

    Returns ``(rate, P, solves)``; ``P`` None when no positive rate was found.
    """
    solves = 1
    first = upper * (1 - 2 * tol)
    P = problem.solve(first)
    if P is not None:
        return first * (1 - RATE_BACKOFF), P, solves
    lo, hi, best = 0.0, first, None
    while hi - lo > tol * upper:
        mid = 0.5 * (lo + hi)
        got = problem.solve(mid)
        solves += 1
        if got is None:
            hi = mid
        else:
            lo, best = mid, got
    if best is None or lo <= 0:
        return 0.0, None, solves
    return lo * (1 - RATE_BACKOFF), best, solves
