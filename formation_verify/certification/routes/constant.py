"""Route (a) ``constant``: ``w_0 = w`` a rational constant, or a subsystem without w dependence.

Soundness.  With ``A = A0 + w A1`` constant, an exact rational ``P`` with ``P > 0``,
``p_min I <= P <= p_max I`` and ``A^T P + P A + 2 lambda P <= 0`` gives ``V = x^T P x`` with
``V' <= -2 lambda V`` along ``x' = A x``, hence ``|x(t)| <= sqrt(p_max / p_min) e^{-lambda (t - t0)}
|x(t0)|``.  The checker verifies exactly: ``w_0`` (parsed by the whitelist) equals the stored
constant ``w`` (``lo = hi = w``) when the family depends on w; every inequality by principal
minors.  The proposal is a bisection on lambda (cvxpy + Clarabel), bracketed by the spectral
abscissa (the supremum of the feasible lambda is exactly ``-alpha(A)``), backed off by
:data:`~formation_verify.defaults.RATE_BACKOFF`.  A 1x1 subsystem without w dependence is
route ``scalar``'s (exact, no solver).
"""
from __future__ import annotations

import flint
import sympy as sp

from formation_verify.arith import parse_q, q_str, qmat
from formation_verify.certification.certificate import LyapunovCertificate
from formation_verify.certification.family import Family, spectral_rate
from formation_verify.certification.routes._sdp import DecayProblem, maximize_rate
from formation_verify.certification.routes.base import (Acceptance, Proposal, Route, check_single_node, constant_vertex_lmis,
                                                  fail, ok, round_nodes)
from formation_verify.claims import Check
from formation_verify.defaults import BISECTION_TOL
from formation_verify.expr import T, parse_expression

NAME = "constant"


def _constant_w(fam: Family, w0: sp.Expr) -> flint.fmpq | None:
    """The constant of the route: 0 without w dependence, the rational ``w_0`` otherwise (else None)."""
    if not fam.depends_on_w:
        return flint.fmpq(0)
    w0 = sp.sympify(w0)
    if not w0.has(T) and w0.is_Rational:
        return flint.fmpq(int(w0.p), int(w0.q))
    return None


def accepts(fam: Family, w0: sp.Expr) -> Acceptance:
    """No w dependence (and not scalar), or a rational constant ``w_0``."""
    if fam.size == 1 and not fam.depends_on_w:
        return Acceptance(False, f"{fam.equation} is scalar: route scalar")
    if _constant_w(fam, w0) is None:
        return Acceptance(False, f"w0 = {w0} is not a rational constant")
    return Acceptance(True, f"A(w) of {fam.equation} is constant")


def propose(fam: Family, w0: sp.Expr) -> Proposal:
    """Bisection on lambda for ``A^T P + P A + 2 lambda P <= 0`` (float stage)."""
    return propose_at(fam, _constant_w(fam, w0), w0)


def propose_at(fam: Family, q: flint.fmpq, w0: sp.Expr) -> Proposal:
    """The float stage at the rational constant ``w = q`` (``w0`` is recorded in the certificate)."""
    A = fam.numeric(float(q))
    upper = spectral_rate(A)
    if upper <= 0:
        return Proposal(NAME, None, f"not Hurwitz: spectral abscissa {-upper:.6g} >= 0")
    rate, P, solves = maximize_rate(DecayProblem(fam.size, [A]), upper, tol=BISECTION_TOL)
    if P is None:
        return Proposal(NAME, None, "infeasible: no positive decay rate found", solves)
    return Proposal(NAME, round_nodes(fam, NAME, rate, [P], w0, (q, q)), "optimal", solves)


def check(cert: LyapunovCertificate, fam: Family) -> Check:
    """Exact re-check of a constant-route certificate (the module docstring's inequalities)."""
    lam, P, bad = check_single_node(cert, fam, NAME)
    if bad is not None:
        return bad
    lo, hi = (parse_q(x) for x in cert.interval)
    if fam.depends_on_w:
        # the certificate is user input: its expressions go through the whitelist parser, never sympify
        w0 = parse_expression(str(cert.w0), key="certificate.w0")
        if lo != hi or sp.simplify(w0 - sp.Rational(q_str(lo))) != 0:
            return fail(f"w_0 = {w0} is not the constant {q_str(lo)} of the certificate")
    ws = (lo, hi) if fam.depends_on_w else (flint.fmpq(0),)
    bad = constant_vertex_lmis(qmat(cert.A0), qmat(cert.A1), P, lam, ws)
    if bad is not None:
        return bad
    return ok(f"{fam.equation}: V = x^T P x, V' <= -2*{q_str(lam)} V for route {NAME} "
              f"(exact, {1 if not fam.depends_on_w else 2} vertex LMI)")


ROUTE = Route(NAME, "(a)", accepts, propose, check, doc=__doc__, hull_of_nodes=True)
