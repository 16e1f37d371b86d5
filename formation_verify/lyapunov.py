"""Hypothesis A1 of Theorem 6.1 for quadratic Lyapunov functions, eqs. (21), (33), (36), (37).

For V = 1/2 x^T D x with D = diag(d) > 0, M = max d, m = min d:
sup_x |dV/dx| |x| / V = (M + m)/sqrt(M m)   (attained at x_M = sqrt(m), x_m = sqrt(M)),
sup_{|x| <= eta} |dV/dx| = M eta          (attained at x = eta e_M).
So (36) holds with c1 iff c1 >= (M + m)/sqrt(M m), and (37) with c2 iff c2 >= M eta;
a refutation shows the attaining point.
"""
from __future__ import annotations

from typing import Sequence

import sympy as sp

from formation_verify.claims import INCONCLUSIVE, REFUTED, VERIFIED, Check

__all__ = ["quadratic_constants", "quadratic_diagonal", "derivative_along"]


def derivative_along(V: sp.Expr, state: Sequence[sp.Symbol], rhs: Sequence[sp.Expr]) -> sp.Expr:
    """V' = dV/dx f (V has no explicit time dependence here)."""
    return sp.expand(sum(sp.diff(V, x) * f for x, f in zip(state, rhs)))


def quadratic_diagonal(V: sp.Expr, state: Sequence[sp.Symbol]) -> list[sp.Expr]:
    """d with V = 1/2 x^T diag(d) x, read off the Hessian; ValueError if V is not of that form."""
    H = sp.hessian(V, list(state))
    if any(H[r, c] != 0 for r in range(H.rows) for c in range(H.cols) if r != c) or \
            sp.expand(V - sum(H[k, k] * x**2 for k, x in enumerate(state)) / 2) != 0:
        raise ValueError(f"{V} is not a diagonal quadratic form in {list(state)}")
    return [H[k, k] for k in range(H.rows)]


def _ge(a, b) -> bool | None:
    d = sp.simplify(sp.sympify(a) - sp.sympify(b))
    return d.is_nonnegative


def quadratic_constants(diag: Sequence[sp.Expr], c1: sp.Expr, c2: sp.Expr, eta: sp.Expr, *,
                        label: str = "V") -> Check:
    """Do (36) and (37) hold for V = 1/2 x^T diag(d) x with the stated c1, c2, eta?"""
    d = [sp.sympify(x) for x in diag]
    if not all(x.is_positive for x in d):
        return Check(REFUTED if any(x.is_positive is False for x in d) else INCONCLUSIVE,
                     f"{label} is not positive definite: diag = {d}")
    M, m = sp.Max(*d), sp.Min(*d)
    sup36 = (M + m) / sp.sqrt(M * m)
    ok36, ok37 = _ge(c1, sup36), _ge(c2, M * eta)
    if ok36 is False:
        return Check(REFUTED, f"(36) fails: sup |dV/dx||x|/V = {sp.nsimplify(sup36)} > c1 = {c1}, "
                              f"attained at x_max = sqrt({m}), x_min = sqrt({M})", residual=sup36 - c1)
    if ok37 is False:
        return Check(REFUTED, f"(37) fails: |dV/dx| = {M * eta} > c2 = {c2} at x = eta e_max",
                     residual=M * eta - c2)
    if ok36 and ok37:
        return Check(VERIFIED, f"(36): c1 = {c1} >= sup |dV/dx||x|/V = {sp.simplify(sup36)}; "
                               f"(37): c2 = {c2} >= max(d) eta = {M * eta}")
    return Check(INCONCLUSIVE, f"could not compare c1 = {c1} with {sup36} or c2 = {c2} with {M * eta}")
