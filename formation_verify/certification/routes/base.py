"""What every certificate route supplies, and the pieces the matrix routes share.

A route is a :class:`Route`: a name, the paper-style label, ``accepts(family, w0)`` (does the
route apply? a typed :class:`Acceptance`), ``propose(family, w0)`` (the solver or the explicit
construction; a :class:`Proposal` carrying an exactly rounded :class:`LyapunovCertificate`, or
``None`` to withdraw as if it had not accepted) and ``check(cert, family)``, the exact decision.
The route's soundness argument is its module's docstring.  ``fallback`` routes are tried only
when no preferred route produced a proposal.

The solver proposes and exact arithmetic decides: a :class:`Proposal` is never trusted; the
pipeline keeps it only after :func:`formation_verify.certification.routes.check_lyapunov` verified it.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Sequence

import flint
import numpy as np
import sympy as sp

from formation_verify.arith import (leading_minors_pos, parse_q, principal_minors_nonneg, q_str, qeye, qlin, qmat, qmul,
                                    qneg, qsym, qT, rational_down, rational_up, to_rational)
from formation_verify.certification.certificate import LyapunovCertificate
from formation_verify.certification.family import Family
from formation_verify.claims import REFUTED, VERIFIED, Check
from formation_verify.defaults import EIGENVALUE_MARGIN, RATE_DIGITS
from formation_verify.expr import parse_constant, parse_expression

__all__ = ["Acceptance", "Proposal", "Route", "fail", "ok", "matrix_text", "round_nodes", "check_nodes",
           "check_timed_nodes", "node_terms", "constant_vertex_lmis"]


@dataclass(frozen=True)
class Acceptance:
    """Whether a route applies to ``(family, w0)``, and why (or why not)."""

    accepted: bool
    reason: str

    def __bool__(self) -> bool:
        return self.accepted


@dataclass(frozen=True)
class Proposal:
    """A route's proposal: an exactly rounded certificate to be re-checked, or why there is none.

    ``status`` is ``"optimal"`` when ``certificate`` is set; otherwise the solver status or the
    route's refusal.  ``solves`` counts SDP solves (or construction attempts).
    """

    route: str
    certificate: LyapunovCertificate | None
    status: str
    solves: int = 0

    @property
    def found(self) -> bool:
        return self.certificate is not None


@dataclass(frozen=True)
class Route:
    """One certificate route of the registry (see the module docstring)."""

    name: str
    label: str
    accepts: Callable[[Family, sp.Expr], Acceptance]
    propose: Callable[[Family, sp.Expr], Proposal | None]
    check: Callable[[LyapunovCertificate, Family], Check]
    fallback: bool = False
    conservative: bool = False
    doc: str = ""
    #: P(t) lies in the convex hull of the stored nodes for every t (one P, or linear/bilinear interpolation);
    #: the robustness bound (certification/robustness.py) then maximizes over the nodes only.
    hull_of_nodes: bool = False


def fail(text: str) -> Check:
    """A refuted check with the first failure named."""
    return Check(REFUTED, text)


def ok(text: str) -> Check:
    """A verified check."""
    return Check(VERIFIED, text)


def matrix_text(M: sp.Matrix) -> tuple[tuple[str, ...], ...]:
    """An exact sympy matrix as rational text rows."""
    return tuple(tuple(q_str(sp.Rational(x)) for x in row) for row in M.tolist())


def round_nodes(fam: Family, route: str, rate: float, nodes: Sequence[np.ndarray], w0: sp.Expr,
                interval: tuple[Any, Any], period: sp.Expr | None = None,
                segments: Sequence[tuple[Any, Any]] = ()) -> LyapunovCertificate:
    """Round a float proposal to the exact certificate the checker decides on.

    ``P`` to the nearest points of the grid (symmetrized exactly), the rate down and the
    eigenvalue bounds ``p_min``/``p_max`` outward by :data:`~formation_verify.defaults.EIGENVALUE_MARGIN`.
    """
    exact = []
    for P in nodes:
        n = P.shape[0]
        Q = [[to_rational(P[min(i, j), max(i, j)]) for j in range(n)] for i in range(n)]
        exact.append(tuple(tuple(q_str(x) for x in row) for row in Q))
    eig = [np.linalg.eigvalsh(P) for P in nodes]
    pmin = rational_down(min(float(e.min()) for e in eig) * (1 - EIGENVALUE_MARGIN), RATE_DIGITS)
    pmax = rational_up(max(float(e.max()) for e in eig) * (1 + EIGENVALUE_MARGIN), RATE_DIGITS)
    return LyapunovCertificate(fam.model, fam.subsystem, fam.equation, route,
                               {k: q_str(sp.Rational(v)) for k, v in fam.gains.items()},
                               matrix_text(fam.A0), matrix_text(fam.A1), q_str(rational_down(rate, RATE_DIGITS)),
                               q_str(pmin), q_str(pmax), tuple(exact), sp.sstr(w0),
                               tuple(q_str(x) for x in interval), None if period is None else sp.sstr(period),
                               tuple((q_str(a), q_str(b)) for a, b in segments))


def check_nodes(cert: LyapunovCertificate, n: int, pmin: flint.fmpq, pmax: flint.fmpq) -> tuple[list, Check | None]:
    """Exact: every node ``P_k`` is n x n, symmetric, positive definite, ``p_min I <= P_k <= p_max I``.

    Returns the exact nodes and ``None``, or ``([], the refuted check)``.
    """
    nodes = [qmat(P) for P in cert.nodes]
    if not nodes or any(len(P) != n or any(len(r) != n for r in P) for P in nodes):
        return [], fail("node matrices have the wrong shape")
    for k, P in enumerate(nodes):
        if not qsym(P):
            return [], fail(f"P_{k} is not symmetric")
        if not leading_minors_pos(P):
            return [], fail(f"P_{k} is not positive definite")
        if not principal_minors_nonneg(qlin((1, P), (-pmin, qeye(n)))):
            return [], fail(f"P_{k} - p_min I is not positive semidefinite")
        if not principal_minors_nonneg(qlin((-1, P), (pmax, qeye(n)))):
            return [], fail(f"p_max I - P_{k} is not positive semidefinite")
    return nodes, None


def check_single_node(cert: LyapunovCertificate, fam, name: str) -> tuple[flint.fmpq, list | None, Check | None]:
    """Exact: the certificate's rate and its one node ``P`` (routes with a constant P, (a) and (b)).

    Returns ``(rate, P, None)``, or ``(rate, None, the refuted check)``.
    """
    lam, pmin, pmax = parse_q(cert.rate), parse_q(cert.pmin), parse_q(cert.pmax)
    nodes, bad = check_nodes(cert, fam.size, pmin, pmax)
    if bad is not None:
        return lam, None, bad
    if len(nodes) != 1:
        return lam, None, fail(f"route {name} has exactly one P")
    return lam, nodes[0], None


def check_timed_nodes(cert: LyapunovCertificate, fam: Family,
                      missing_period: str) -> tuple[flint.fmpq, list, sp.Expr | None, sp.Expr | None, Check | None]:
    """Exact: the opening of the routes with a time-varying ``P(t)`` (periodic, converging).

    The rate, the nodes (:func:`check_nodes`), ``w_0`` and the stored period (the converging
    route's join time), both read by the whitelist parser.  Returns ``(rate, nodes, w0, period, None)``,
    or the refuted check last: that of :func:`check_nodes`, or ``fail(missing_period)`` when no period is stored.
    """
    lam, pmin, pmax = parse_q(cert.rate), parse_q(cert.pmin), parse_q(cert.pmax)
    nodes, bad = check_nodes(cert, fam.size, pmin, pmax)
    if bad is not None:
        return lam, nodes, None, None, bad
    # the certificate is user input: its expressions go through the whitelist parser, never sympify
    w0 = parse_expression(str(cert.w0), key="certificate.w0")
    if cert.period is None:
        return lam, nodes, w0, None, fail(missing_period)
    period = parse_constant(str(cert.period), key="certificate.period")
    return lam, nodes, w0, period, None


def node_terms(A0: list, A1: list, nodes: Sequence[list], lam: flint.fmpq) -> list[tuple[list, list]]:
    """Exact ``B(P) = A0^T P + P A0 + 2 lambda P`` and ``C(P) = A1^T P + P A1`` for every node P.

    ``A(w)^T P + P A(w) + 2 lambda P = B(P) + w C(P)``: computed once per node, reused by the
    vertex LMIs of the segments next to it.
    """
    BC = []
    for P in nodes:
        B = qlin((1, qmul(qT(A0), P)), (1, qmul(P, A0)), (2 * lam, P))
        C = qlin((1, qmul(qT(A1), P)), (1, qmul(P, A1)))
        BC.append((B, C))
    return BC


def constant_vertex_lmis(A0: list, A1: list, P: list, lam: flint.fmpq, ws: Sequence[flint.fmpq]) -> Check | None:
    """Exact: ``A(w)^T P + P A(w) + 2 lambda P <= 0`` at every w of ``ws``; None or the failure."""
    for w in ws:
        A = qlin((1, A0), (w, A1))
        M = qlin((1, qmul(qT(A), P)), (1, qmul(P, A)), (2 * lam, P))
        if not principal_minors_nonneg(qneg(M)):
            return fail(f"A(w)^T P + P A(w) + 2 lambda P <= 0 fails at w = {q_str(w)}")
    return None
