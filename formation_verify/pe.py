"""Persistency of excitation (11) and the bounds (19) of the reference, decided exactly.

This module decides what sympy can decide exactly: bounds by interval enclosure
over t in [0, oo), and PE for periodic signals (mu(T) = int over one period) and
for signals whose window integral provably tends to 0 (not PE).
"""
from __future__ import annotations

import sympy as sp

from formation_verify.bounds import enclosure
from formation_verify.claims import INCONCLUSIVE, REFUTED, VERIFIED, Check

__all__ = ["sup_bound", "persistently_exciting"]

_TAU = sp.Symbol("tau", real=True)


def sup_bound(expr: sp.Expr, t: sp.Symbol, *, label: str) -> tuple[Check, sp.Expr | None]:
    """sup over t >= 0 of |expr|: an exact upper bound by interval enclosure, or why not."""
    expr = sp.sympify(expr)
    if not expr.has(t):
        return Check(VERIFIED, f"sup|{label}| = {sp.Abs(expr)} (constant)"), sp.Abs(expr)
    box = enclosure(expr, t, 0, sp.oo)
    if box is not None and box[0].is_finite and box[1].is_finite:
        b = sp.Max(sp.Abs(box[0]), sp.Abs(box[1]))
        return Check(VERIFIED, f"|{label}| <= {b} for t >= 0 (interval enclosure)"), b
    lim = sp.limit(sp.Abs(expr), t, sp.oo)
    if lim == sp.oo:
        return Check(REFUTED, f"|{label}| -> oo as t -> oo: not uniformly bounded", residual=lim), None
    return Check(INCONCLUSIVE, f"could not bound |{label}| over t >= 0"), None


def persistently_exciting(w0: sp.Expr, t: sp.Symbol) -> tuple[Check, tuple[sp.Expr, sp.Expr] | None]:
    """Is w0 PE in the sense of (11): mu <= int_t^(t+T) w0^2 for all t >= 0? Returns (check, (mu, T))."""
    w0 = sp.sympify(w0)
    if not w0.has(t):
        if w0 == 0:
            return Check(REFUTED, "w0 = 0: int w0^2 = 0 over every window, not PE", residual=0), None
        T = sp.Integer(1)
        return Check(VERIFIED, f"w0 = {w0} constant: int_t^(t+T) w0^2 = {w0**2}*T; mu = {w0**2}, T = 1"), (w0**2, T)
    period = sp.periodicity(w0, t)
    if period is not None and period.is_positive:
        mu = sp.simplify(sp.integrate(w0**2, (t, 0, period)))
        if mu.is_positive:
            return Check(VERIFIED, f"w0 periodic (period {period}); int over any window of length T = {period} "
                                   f"equals {mu} > 0"), (mu, period)
    window = sp.integrate(w0.subs(t, _TAU) ** 2, (_TAU, t, t + 1))
    try:
        tail = sp.limit(window, t, sp.oo)
    except (NotImplementedError, ValueError):
        tail = None
    if tail == 0:
        return Check(REFUTED, "int_t^(t+1) w0^2 -> 0 as t -> oo (and so for every T by the bound below): "
                              "not PE", residual=window), None
    return Check(INCONCLUSIVE, "PE of w0 not decided exactly (see `certify` for validated bounds)"), None
