"""Route (b) ``polytopic``: ``w_0(t)`` in an interval ``[a, b]`` excluding 0 for all ``t >= 0``.

Soundness.  One constant exact ``P`` satisfies ``A(w)^T P + P A(w) + 2 lambda P <= 0`` at both
vertices ``w = a`` and ``w = b``.  The left side is affine in w, so it holds on the whole
interval, hence at ``w = w_0(t)`` for every t and for any variation of ``w_0`` inside it:
``V = x^T P x`` has ``V' <= -2 lambda V`` along ``x' = A(w_0(t)) x`` and ``|x(t)| <=
sqrt(p_max / p_min) e^{-lambda (t - t0)} |x(t0)|``.  The checker verifies exactly: the sympy
interval enclosure of ``w_0`` over ``t >= 0`` (``AccumBounds``, sound) lies in the stored
``[a, b]``, ``P`` is positive definite with ``p_min I <= P <= p_max I``, and both vertex LMIs
hold (principal minors).  The proposal rounds the enclosure outward to the grid
``2**-GRID_BITS`` and bisects on lambda (cvxpy + Clarabel) below the smaller spectral rate of
the two vertices.  A sign-changing ``w_0`` is not accepted: with ``w = 0`` inside, the
kinematic (20) vertex ``A(0)`` is not Hurwitz and no common quadratic Lyapunov function exists.
"""
from __future__ import annotations

from typing import Any

import sympy as sp

from formation_verify.arith import grid_down, grid_up, parse_q, q_str, qmat
from formation_verify.certification.certificate import LyapunovCertificate
from formation_verify.certification.family import Family, spectral_rate
from formation_verify.certification.routes._sdp import DecayProblem, maximize_rate
from formation_verify.certification.routes.base import (Acceptance, Proposal, Route, check_single_node, constant_vertex_lmis,
                                                  fail, ok, round_nodes)
from formation_verify.claims import Check
from formation_verify.defaults import BISECTION_TOL
from formation_verify.expr import T, parse_expression

NAME = "polytopic"


def _box(w0: sp.Expr) -> tuple[sp.Expr, sp.Expr] | None:
    """Exact enclosure ``[min, max]`` of ``w_0`` over ``t >= 0``, or None."""
    w0 = sp.sympify(w0)
    box = w0.subs(T, sp.AccumBounds(0, sp.oo)) if w0.has(T) else sp.AccumBounds(w0, w0)
    if isinstance(box, sp.AccumBounds) and box.min.is_finite and box.max.is_finite:
        return box.min, box.max
    return None


def enclosure(w0: sp.Expr) -> tuple[sp.Expr, sp.Expr] | None:
    """Exact enclosure ``[min, max]`` of ``w_0`` over ``t >= 0`` (sympy ``AccumBounds``, sound), or None."""
    return _box(w0)


def accepts(fam: Family, w0: sp.Expr) -> Acceptance:
    """A depends on w, ``w_0`` is not a rational constant (route (a)), and ``w_0`` is enclosed away from 0."""
    w0 = sp.sympify(w0)
    if not fam.depends_on_w:
        return Acceptance(False, f"{fam.equation} does not depend on w")
    if not w0.has(T) and w0.is_Rational:
        return Acceptance(False, f"w0 = {w0} is a rational constant: route (a)")
    box = _box(w0)
    if box is None or not (box[0].is_positive or box[1].is_negative):
        return Acceptance(False, f"no enclosure of w0 = {w0} over t >= 0 excluding 0")
    return Acceptance(True, f"w0 in [{box[0]}, {box[1]}] for t >= 0")


def propose(fam: Family, w0: sp.Expr) -> Proposal:
    """One P for both vertices of the outward-rounded enclosure (float stage)."""
    bmin, bmax = _box(w0)
    return propose_on(fam, grid_down(bmin), grid_up(bmax), w0)


def propose_on(fam: Family, lo: Any, hi: Any, w0: sp.Expr) -> Proposal:
    """The float stage on a given rational interval ``[lo, hi]`` (``w0`` is recorded in the certificate)."""
    A_lo, A_hi = fam.numeric(float(lo)), fam.numeric(float(hi))
    upper = min(spectral_rate(A_lo), spectral_rate(A_hi))
    if upper <= 0:
        return Proposal(NAME, None, "a vertex matrix is not Hurwitz")
    rate, P, solves = maximize_rate(DecayProblem(fam.size, [A_lo, A_hi]), upper, tol=BISECTION_TOL)
    if P is None:
        return Proposal(NAME, None, "infeasible: no positive decay rate found", solves)
    return Proposal(NAME, round_nodes(fam, NAME, rate, [P], w0, (lo, hi)), "optimal", solves)


def check(cert: LyapunovCertificate, fam: Family) -> Check:
    """Exact re-check of a polytopic certificate (the module docstring's inequalities)."""
    if not fam.depends_on_w:
        return fail(f"route {NAME} needs a family that depends on w, {fam.equation} does not")
    lam, P, bad = check_single_node(cert, fam, NAME)
    if bad is not None:
        return bad
    lo, hi = (parse_q(x) for x in cert.interval)
    # the certificate is user input: its expressions go through the whitelist parser, never sympify
    w0 = parse_expression(str(cert.w0), key="certificate.w0")
    if w0.has(T):
        box = w0.subs(T, sp.AccumBounds(0, sp.oo))
        if not isinstance(box, sp.AccumBounds):
            return fail("no enclosure of w_0 over t >= 0")
        bmin, bmax = box.min, box.max
    else:
        bmin = bmax = w0
    if not (sp.Rational(q_str(lo)) <= bmin and bmax <= sp.Rational(q_str(hi))):
        return fail(f"w_0 in [{bmin}, {bmax}] is not inside [{q_str(lo)}, {q_str(hi)}]")
    bad = constant_vertex_lmis(qmat(cert.A0), qmat(cert.A1), P, lam, (lo, hi))
    if bad is not None:
        return bad
    return ok(f"{fam.equation}: V = x^T P x, V' <= -2*{q_str(lam)} V for route {NAME} (exact, 2 vertex LMI)")


ROUTE = Route(NAME, "(b)", accepts, propose, check, doc=__doc__, hull_of_nodes=True)
