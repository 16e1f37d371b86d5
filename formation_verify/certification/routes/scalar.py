"""Route ``scalar``: a 1x1 subsystem without w dependence, ``x' = a x`` with ``a < 0`` ((17b): ``a = -c1``).

Soundness.  ``V = P x^2`` with ``P = 1`` (any ``P > 0``) has ``V' = 2 a V``, so ``V' <= -2 lambda V``
for every ``lambda <= -a`` and ``|x(t)| = e^{a (t - t0)} |x(t0)|``: the certificate states
``lambda = -a`` exactly (no solver, no back-off).  The checker verifies exactly that the family is
1x1 without w dependence, that ``P`` is positive definite with ``p_min <= P <= p_max``, and
``2 a P + 2 lambda P <= 0``.  Here ``V(t, x) = x^T P x`` with ``p_min I <= P <= p_max I`` gives
``|x(t)| <= sqrt(p_max / p_min) e^{-lambda (t - t0)} |x(t0)|``.
"""
from __future__ import annotations

import flint
import numpy as np
import sympy as sp

from formation_verify.arith import parse_q, q_str, qmat
from formation_verify.certification.certificate import LyapunovCertificate
from formation_verify.certification.family import Family
from formation_verify.certification.routes.base import (Acceptance, Proposal, Route, check_nodes, constant_vertex_lmis,
                                                  fail, ok, round_nodes)
from formation_verify.claims import Check

NAME = "scalar"


def accepts(fam: Family, w0: sp.Expr) -> Acceptance:
    """1x1 and no w dependence."""
    if fam.size == 1 and not fam.depends_on_w:
        return Acceptance(True, f"{fam.equation} is scalar without w dependence")
    return Acceptance(False, f"{fam.equation} is not a scalar subsystem without w dependence")


def propose(fam: Family, w0: sp.Expr) -> Proposal:
    """``P = 1``, ``lambda = -a`` (exact, no solver)."""
    a = float(fam.A0[0, 0])
    if a < 0:
        return Proposal(NAME, round_nodes(fam, NAME, -a, [np.eye(1)], w0, (flint.fmpq(0), flint.fmpq(0))),
                        "optimal", 0)
    return Proposal(NAME, None, f"not stable: a = {fam.A0[0, 0]} >= 0", 0)


def check(cert: LyapunovCertificate, fam: Family) -> Check:
    """Exact re-check of a scalar certificate (the module docstring's inequalities)."""
    if fam.size != 1 or fam.depends_on_w:
        return fail(f"route {NAME} applies only to a 1x1 subsystem without w dependence, not {fam.equation}")
    lam, pmin, pmax = parse_q(cert.rate), parse_q(cert.pmin), parse_q(cert.pmax)
    nodes, bad = check_nodes(cert, 1, pmin, pmax)
    if bad is not None:
        return bad
    if len(nodes) != 1:
        return fail(f"route {NAME} has exactly one P")
    bad = constant_vertex_lmis(qmat(cert.A0), qmat(cert.A1), nodes[0], lam, (flint.fmpq(0),))
    if bad is not None:
        return bad
    return ok(f"{fam.equation}: V = x^T P x, V' <= -2*{q_str(lam)} V for route {NAME} (exact, 1 vertex LMI)")


ROUTE = Route(NAME, "scalar", accepts, propose, check, doc=__doc__, hull_of_nodes=True)
