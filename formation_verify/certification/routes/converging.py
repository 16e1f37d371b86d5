"""Route ``converging``: ``w_0(t) -> w_inf`` as ``t -> oo`` (e.g. ``2 - exp(-t)``); P(t) on [0, T] joined to a constant P.

Setting.  A reference that settles (``2 - exp(-t)``, ``2 + exp(-t) sin t``, ``2 + 1/(1 + t)``) is
enclosed in an interval excluding 0 for all t >= 0, so route (b) applies -- but one constant P
for the whole range ``[1, 2]`` of ``2 - exp(-t)`` certifies only the worst vertex (0.21 of the
true rate, kinematic).  The uniform decay rate of ``x' = A(w_0(t)) x`` is the limit's rate
``-alpha(A(w_inf))``: a slow start on a bounded interval changes only the transient constant.
This route certifies a rate close to the limit's and puts the slow start into ``p_max / p_min``.

Certificate.  A rational join time ``T > 0`` (stored as ``period``), the grid ``t_k = k h``,
``h = T / N`` (rational, exact), nodes ``P_0 .. P_N`` (P(t) linear on each segment) and a last node
``P_inf`` (P(t) = P_inf for t >= T); ``segments`` holds ``N + 1`` enclosures: ``[lo_k, hi_k]``
containing ``w_0`` on the closed segment ``[t_k, t_{k+1}]`` (k < N) and ``[a, b]`` containing
``w_0`` on the whole tail ``[T, oo)``.

Soundness.  (i) *Segments* (route (c)'s argument, h exact): on segment k,
``M(s, w) = (P_{k+1} - P_k) + h (A(w)^T P(s) + P(s) A(w) + 2 lam P(s))`` is, for fixed x, affine
in s and in w separately, so the 4 vertex LMIs ``M <= 0`` at ``s in {0, 1}``, ``w in {lo_k, hi_k}``
give ``P' + A(w_0(t))^T P + P A(w_0(t)) + 2 lam P <= 0`` at every t of the segment (``w_0(t)`` lies
in the enclosure, computed in ball arithmetic: natural extension intersected with the mean-value
form, :func:`formation_verify.certification.routes.periodic.segment_enclosures`).
(ii) *Tail*: ``A(w)^T P_inf + P_inf A(w) + 2 lam P_inf <= 0`` at ``w = a`` and ``w = b`` (affine in
w, so on ``[a, b]``), and ``w_0([T, oo))`` lies in ``[a, b]``
(:func:`formation_verify.certification.reference.interval_enclosure` on ``[T, oo]``, sound interval
arithmetic).  (iii) *The join*: ``P_N - P_inf >= 0``, so ``V(t) = x^T P(t) x`` can only jump *down*
at t = T -- this is the switch ``V_inf <= c V_early`` with the early nodes already scaled by c.
(iv) Hence V is piecewise C^1 with ``V' <= -2 lam V`` on every piece and no upward jump:
``V(t) <= e^{-2 lam (t - t0)} V(t0)`` for every ``t >= t0 >= 0`` (t0 before or after T), and
``p_min I <= P <= p_max I`` at all nodes (so everywhere on [0, T] by convexity) gives
``|x(t)| <= sqrt(p_max / p_min) e^{-lam (t - t0)} |x(t0)|``, uniformly in t0.  When the loop
decays more slowly than lam on [0, T], P grows backward in time from ``P_inf``: that growth is
in ``p_max``, i.e. the transient constant pays for the early phase, never the rate.

The checker recomputes every enclosure from the certificate's ``w_0`` (whitelist parser) and
``T`` (a positive rational) and decides the ``4 N + 2`` LMIs and the join exactly (principal
minors).  The float stage (:func:`propose`): for the first join time of
:data:`~formation_verify.defaults.CONVERGING_JOINS` whose tail rate (the route-(b) SDP on
``[a, b]``) reaches :data:`~formation_verify.defaults.CONVERGING_TARGET` of ``-alpha(A(w_inf))``,
``P_inf`` from that SDP, then ``P`` on [0, T] by integrating the converse Lyapunov equation
``P' = -(A + lam_g I)^T P - P (A + lam_g I) - q p_min(P_inf) I`` backward from ``P(T) = P_inf``.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Sequence

import flint
import numpy as np
import sympy as sp
from scipy.integrate import solve_ivp

from formation_verify.arith import grid_down, grid_up, parse_q, principal_minors_nonneg, q_str, qlin, qmat, qneg
from formation_verify.certification.certificate import LyapunovCertificate
from formation_verify.certification.family import Family, spectral_rate
from formation_verify.certification.reference import settling_limit, tail_enclosure
from formation_verify.certification.routes._sdp import DecayProblem, maximize_rate
from formation_verify.certification.routes.base import (Acceptance, Proposal, Route, check_timed_nodes, fail,
                                                        node_terms, ok, round_nodes)
from formation_verify.certification.routes.periodic import segment_enclosures
from formation_verify.claims import Check
from formation_verify.defaults import (BISECTION_TOL, CONVERGING_JOINS, CONVERGING_MARGINS, CONVERGING_STEPS,
                                       CONVERGING_TARGET, CONVERGING_WIDTH, PERIODIC_ATOL, PERIODIC_RTOL)
from formation_verify.expr import T

NAME = "converging"

__all__ = ["NAME", "ROUTE", "accepts", "propose", "check", "limit_estimate", "early_nodes", "vertex_margin"]


def limit_estimate(w0: sp.Expr) -> float | None:
    """The settling limit of ``w_0`` (:func:`formation_verify.certification.reference.settling_limit`), or None."""
    return settling_limit(sp.sympify(w0), T)


def accepts(fam: Family, w0: sp.Expr) -> Acceptance:
    """A depends on w and ``w_0`` is time-varying with a tail enclosure on ``[T, oo)`` narrower than CONVERGING_WIDTH."""
    w0 = sp.sympify(w0)
    if not fam.depends_on_w or not w0.has(T):
        return Acceptance(False, "no time-varying w0 in A(w)")
    limit = limit_estimate(w0)
    if limit is None:
        return Acceptance(False, f"w0 = {w0} is not enclosed in an interval of width <= {CONVERGING_WIDTH:g} "
                                 f"on [{CONVERGING_JOINS[-1]}, oo)")
    return Acceptance(True, f"w0 settles: w0(t) -> {limit:.6g} (interval enclosure on [{CONVERGING_JOINS[-1]}, oo))")


# -- float stage ------------------------------------------------------------------------------
def early_nodes(fam: Family, w0: sp.Expr, join: float, N: int, lam_gen: float, P_inf: np.ndarray,
                q: float) -> list[np.ndarray] | None:
    """``P(t_k)``, k = 0..N, of ``P' = -(A + lam_gen I)^T P - P (A + lam_gen I) - q I`` backward from ``P(T) = P_inf``."""
    n = fam.size
    A0, A1, eye = fam.A0f, fam.A1f, np.eye(n)
    f = sp.lambdify(T, w0, "math")

    def bwd(t, y):
        P = y.reshape(n, n)
        Ab = A0 + f(t) * A1 + lam_gen * eye
        return (-(Ab.T @ P) - P @ Ab - q * eye).ravel()

    grid = np.linspace(0.0, join, N + 1)
    sol = solve_ivp(bwd, (join, 0.0), P_inf.ravel(), t_eval=grid[::-1], rtol=PERIODIC_RTOL, atol=PERIODIC_ATOL,
                    method="DOP853")
    if not sol.success or sol.y.shape[1] != N + 1:
        return None
    nodes = [sol.y[:, N - k].reshape(n, n) for k in range(N + 1)]
    return [0.5 * (P + P.T) for P in nodes]


def vertex_margin(fam: Family, nodes: Sequence[np.ndarray], enclosures: Sequence[tuple[float, float]], h: float,
                  lam: float) -> float:
    """Largest eigenvalue over the 4 N segment vertex matrices (negative = pass, float)."""
    P = np.array(nodes)
    Pa, Pb = P[:-1], P[1:]
    lo = np.array([e[0] for e in enclosures])[:, None, None]
    hi = np.array([e[1] for e in enclosures])[:, None, None]
    worst = -np.inf
    for w in (lo, hi):
        A = fam.A0f[None] + w * fam.A1f[None]
        for Ps in (Pa, Pb):
            M = (Pb - Pa) + h * (np.transpose(A, (0, 2, 1)) @ Ps + Ps @ A + 2 * lam * Ps)
            worst = max(worst, float(np.max(np.linalg.eigvalsh(0.5 * (M + np.transpose(M, (0, 2, 1)))))))
    return worst


def _tail(fam: Family, w0: sp.Expr, target: float):
    """``(join, lo, hi, rate, P_inf)`` for the first join time whose tail SDP reaches ``target`` (else the best)."""
    best = None
    for join in CONVERGING_JOINS:
        box = tail_enclosure(w0, T, join)
        if box is None:
            continue
        lo, hi = grid_down(box[0]), grid_up(box[1])
        A_lo, A_hi = fam.numeric(float(lo)), fam.numeric(float(hi))
        upper = min(spectral_rate(A_lo), spectral_rate(A_hi))
        if upper <= 0:
            continue
        rate, P, _ = maximize_rate(DecayProblem(fam.size, [A_lo, A_hi]), upper, tol=BISECTION_TOL)
        if P is None:
            continue
        if best is None or rate > best[3]:
            best = (join, lo, hi, rate, P)
        if rate >= target:
            break
    return best


def propose(fam: Family, w0: sp.Expr) -> Proposal | None:
    """Tail SDP at the first adequate join time, then the backward converse-Lyapunov P(t) on [0, T] (float stage)."""
    w0 = sp.sympify(w0)
    limit = limit_estimate(w0)
    if limit is None:
        return None
    star = spectral_rate(fam.numeric(limit))
    if star <= 0:
        return Proposal(NAME, None, f"A(w_inf) with w_inf ~ {limit:.6g} is not Hurwitz")
    tail = _tail(fam, w0, CONVERGING_TARGET * star)
    if tail is None:
        return Proposal(NAME, None, "no tail interval with a positive common decay rate")
    join, lo, hi, lam, P_inf = tail
    scale = 1.0 / float(np.min(np.linalg.eigvalsh(P_inf)))
    P_inf = scale * P_inf
    tries = 0
    for steps in CONVERGING_STEPS:
        N = int(steps * join)
        encl = segment_enclosures(w0, sp.Integer(join), N)
        fl = [(float(a), float(b)) for a, b in encl]
        for g, q in CONVERGING_MARGINS:
            tries += 1
            nodes = early_nodes(fam, w0, float(join), N, lam * (1 + g), P_inf, q)
            if nodes is None or not all(np.all(np.isfinite(P)) for P in nodes):
                continue
            if vertex_margin(fam, nodes, fl, join / N, lam) < 0:
                cert = round_nodes(fam, NAME, lam, nodes + [P_inf], w0, (0, 0), sp.Integer(join),
                                   list(encl) + [(lo, hi)])
                # the rounded P_N and P_inf are the same rational matrix: the join P_N - P_inf = 0 holds exactly
                cert = _same_last(cert)
                return Proposal(NAME, cert, "optimal", tries)
    return Proposal(NAME, None, f"no piecewise-linear P(t) on [0, {join}] passed the vertex LMIs at rate {lam:.6g}",
                    tries)


def _same_last(cert: LyapunovCertificate) -> LyapunovCertificate:
    """Make ``P_N`` the rounded ``P_inf`` (P(T) = P_inf in the float stage, so this changes P_N by rounding only)."""
    return replace(cert, nodes=tuple(cert.nodes[:-2]) + (cert.nodes[-1], cert.nodes[-1]))


# -- exact check ----------------------------------------------------------------------------
def check(cert: LyapunovCertificate, fam: Family) -> Check:
    """Exact re-check of a converging certificate (the module docstring's inequalities)."""
    if not fam.depends_on_w:
        return fail(f"route {NAME} needs a family that depends on w, {fam.equation} does not")
    lam, nodes, w0, join, bad = check_timed_nodes(cert, fam, f"route {NAME} needs the join time T (stored as period)")
    if bad is not None:
        return bad
    if not (join.is_Rational and join.is_positive):
        return fail(f"join time {join} is not a positive rational")
    N = len(nodes) - 2
    if N < 1 or len(cert.segments) != N + 1:
        return fail(f"route {NAME} needs N + 2 nodes and N + 1 enclosures (N >= 1), got {len(nodes)} and "
                    f"{len(cert.segments)}")
    segs = [(parse_q(a), parse_q(b)) for a, b in cert.segments]
    enc = segment_enclosures(w0, join, N)
    for k, ((lo, hi), (elo, ehi)) in enumerate(zip(segs, enc)):
        if not (lo <= elo and ehi <= hi):
            return fail(f"segment {k}: enclosure [{q_str(elo)}, {q_str(ehi)}] of w_0 is not inside "
                        f"[{q_str(lo)}, {q_str(hi)}]")
    box = tail_enclosure(w0, T, join)
    a, b = segs[N]
    if box is None or not (sp.Rational(q_str(a)) <= box[0] and box[1] <= sp.Rational(q_str(b))):
        return fail(f"w_0 on [{join}, oo) is not enclosed in [{q_str(a)}, {q_str(b)}]")
    A0, A1 = qmat(cert.A0), qmat(cert.A1)
    h = flint.fmpq(int(join.p), int(join.q)) / N
    BC = node_terms(A0, A1, nodes, lam)
    for k in range(N):
        dP = qlin((1, nodes[k + 1]), (-1, nodes[k]))
        lo, hi = segs[k]
        for s in (k, k + 1):
            B, C = BC[s]
            for w in (lo, hi):
                M = qlin((1, dP), (h, qlin((1, B), (w, C))))
                if not principal_minors_nonneg(qneg(M)):
                    return fail(f"segment {k}: vertex LMI fails at s = {s - k}, w = {q_str(w)}")
    B, C = BC[N + 1]
    for w in (a, b):
        if not principal_minors_nonneg(qneg(qlin((1, B), (w, C)))):
            return fail(f"tail [{join}, oo): A(w)^T P_inf + P_inf A(w) + 2 lambda P_inf <= 0 fails at w = {q_str(w)}")
    if not principal_minors_nonneg(qlin((1, nodes[N]), (-1, nodes[N + 1]))):
        return fail(f"join at T = {join}: P(T-) - P_inf is not positive semidefinite (V would jump up)")
    return ok(f"{fam.equation}: P(t) piecewise linear on {N} segments of [0, {join}] joined to a constant P_inf on "
              f"[{join}, oo) (w_0 in [{q_str(a)}, {q_str(b)}] there), V' <= -2*{q_str(lam)} V, no upward jump "
              f"(exact: {4 * N + 2} vertex LMIs, the join, enclosures in ball/interval arithmetic)")


ROUTE = Route(NAME, "(f)", accepts, propose, check, doc=__doc__, hull_of_nodes=True)
