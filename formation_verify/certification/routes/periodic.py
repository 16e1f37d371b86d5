"""Route (c) ``periodic``: ``w_0`` periodic with period T (it may cross zero, as ``3 sin t``).

Soundness.  Grid ``t_k = k T / N``; ``P(t)`` is linear on each segment, ``P(t_N) = P(t_0)``, so it
extends T-periodically.  On segment k write ``P(s) = (1 - s) P_k + s P_{k+1}``, ``h = T / N``,
and let ``[lo_k, hi_k]`` enclose ``w_0`` on the *whole* closed segment.  Multiplying the decay
condition by ``h > 0``::

    M(s, w, h) = (P_{k+1} - P_k) + h (A(w)^T P(s) + P(s) A(w) + 2 lambda P(s)) <= 0.

For a fixed vector x, ``x^T M x`` is affine in each of s, w and h separately (multi-affine), so
on the box ``[0, 1] x [lo_k, hi_k] x [h_lo, h_hi]`` its maximum is attained at a vertex.  Hence
the 8 vertex LMIs (``h`` enclosed by rationals ``[h_lo, h_hi]``: ``T = 2 pi`` makes it
irrational) imply ``P'(t) + A(w_0(t))^T P(t) + P(t) A(w_0(t)) + 2 lambda P(t) <= 0`` for
*every* t of the segment, because ``(s(t), w_0(t), h)`` lies in the box.  This needs the
enclosure to cover w_0 on the whole segment -- checking at grid points alone would not be
sound -- which is why the enclosures are computed in ball arithmetic
(:func:`segment_enclosures`: natural extension intersected with the mean-value form) and
re-checked.  V is continuous and piecewise C^1 with ``V' <= -2 lambda V`` on each open segment,
so ``V(t) <= e^{-2 lambda (t - t0)} V(t0)``; with ``p_min I <= P_k <= p_max I`` at the nodes (and
so, by convexity, everywhere) ``|x(t)| <= sqrt(p_max / p_min) e^{-lambda (t - t0)} |x(t0)|``.

The checker verifies exactly: ``T > 0`` and ``w_0(t + T) - w_0(t)`` simplifies to 0; one stored
enclosure per segment containing the recomputed ball enclosure; every ``P_k`` positive definite
within ``[p_min, p_max]``; all ``8 N`` vertex LMIs.

Proposal: the converse-Lyapunov ``P(t)`` (:func:`periodic_lyapunov`) sampled at the nodes, for
the largest of :data:`~formation_verify.defaults.PERIODIC_FRACTIONS` of the numeric Floquet
rate whose vertex LMIs pass numerically on the first grid of
:data:`~formation_verify.defaults.PERIODIC_GRIDS` that works.  When none works the route
withdraws (``propose`` returns None) and a fallback route may be tried.
"""
from __future__ import annotations

from typing import Callable, Sequence

import flint
import numpy as np
import sympy as sp
from scipy.integrate import solve_ivp
from scipy.linalg import solve_discrete_lyapunov

from formation_verify.arith import (arb_eval, ball_bounds, grid_down, grid_up, parse_q, principal_minors_nonneg,
                                    q_str, qlin, qmat, qneg)
from formation_verify.certification.certificate import LyapunovCertificate
from formation_verify.certification.family import Family, floquet_rate
from formation_verify.certification.reference import period_of
from formation_verify.certification.routes.base import (Acceptance, Proposal, Route, check_timed_nodes, fail,
                                                        node_terms, ok, round_nodes)
from formation_verify.claims import Check
from formation_verify.defaults import (PERIODIC_ATOL, PERIODIC_FRACTIONS, PERIODIC_GRIDS, PERIODIC_OVERRATES,
                                       PERIODIC_RTOL)
from formation_verify.expr import T

NAME = "periodic"

__all__ = ["NAME", "ROUTE", "accepts", "propose", "check", "segment_enclosures", "periodic_lyapunov",
           "periodic_vertex_margin", "solve_periodic"]


def segment_enclosures(w0: sp.Expr, period: sp.Expr, N: int) -> list[tuple[flint.fmpq, flint.fmpq]]:
    """Rational enclosures of ``w0`` on each closed segment ``[k T/N, (k+1) T/N]``, k < N.

    Natural ball extension intersected with the mean-value form
    ``w0(m) + w0'(segment) (segment - m)``; both contain the range, so does the
    intersection.  Endpoints are rounded outward to the grid ``2**-GRID_BITS``.
    """
    Tb = arb_eval(period, flint.arb(0))
    dw = sp.diff(w0, T)
    out = []
    for k in range(N):
        ball = (Tb * k / N).union(Tb * (k + 1) / N)
        mid = ball.mid()
        lo1, hi1 = ball_bounds(arb_eval(w0, ball))
        lo2, hi2 = ball_bounds(arb_eval(w0, mid) + arb_eval(dw, ball) * (ball - mid))
        out.append((grid_down(max(lo1, lo2)), grid_up(min(hi1, hi2))))
    return out


def accepts(fam: Family, w0: sp.Expr) -> Acceptance:
    """A depends on w and ``w_0`` has an exact period."""
    w0 = sp.sympify(w0)
    if not fam.depends_on_w or not w0.has(T):
        return Acceptance(False, "no time-varying w0 in A(w)")
    period = period_of(w0, T)
    if period is None:
        return Acceptance(False, f"w0 = {w0} has no exact period")
    return Acceptance(True, f"w0 is {period}-periodic")


def periodic_lyapunov(fam: Family, w0: Callable[[float], float], period: float, lam: float,
                      N: int) -> list[np.ndarray] | None:
    """Nodes ``P(t_k)`` of the periodic solution of ``P' + (A + lam I)^T P + P (A + lam I) = -I``.

    The converse-Lyapunov construction: with ``Abar = A(w_0(t)) + lam I``, monodromy ``M``
    and ``W = int_0^T Phi(tau, 0)^T Phi(tau, 0) dtau``, ``P(0) = X`` solves the Stein equation
    ``X = M^T X M + W`` (solvable iff ``lam`` is below the Floquet rate); then P is
    integrated backward.  The exact residual is ``-I``, the margin that absorbs the
    piecewise-linear interpolation between the nodes.
    """
    n = fam.size
    A0, A1, eye = fam.A0f, fam.A1f, np.eye(n)

    def fwd(t, y):
        Phi = y[: n * n].reshape(n, n)
        Ab = A0 + w0(t) * A1 + lam * eye
        return np.concatenate([(Ab @ Phi).ravel(), (Phi.T @ Phi).ravel()])

    sol = solve_ivp(fwd, (0.0, period), np.concatenate([eye.ravel(), np.zeros(n * n)]),
                    rtol=PERIODIC_RTOL, atol=PERIODIC_ATOL, method="DOP853")
    M, W = sol.y[: n * n, -1].reshape(n, n), sol.y[n * n:, -1].reshape(n, n)
    if np.max(np.abs(np.linalg.eigvals(M))) >= 1:
        return None
    X = solve_discrete_lyapunov(M.T, 0.5 * (W + W.T))

    def bwd(t, y):
        P = y.reshape(n, n)
        Ab = A0 + w0(t) * A1 + lam * eye
        return (-(Ab.T @ P) - P @ Ab - eye).ravel()

    grid = np.linspace(0.0, period, N + 1)
    sol = solve_ivp(bwd, (period, 0.0), X.ravel(), t_eval=grid[::-1], rtol=PERIODIC_RTOL,
                    atol=PERIODIC_ATOL, method="DOP853")
    if not sol.success:
        return None
    nodes = [sol.y[:, -1 - k].reshape(n, n) for k in range(N)]
    return [0.5 * (P + P.T) for P in nodes]


def periodic_vertex_margin(fam: Family, nodes: Sequence[np.ndarray], enclosures: Sequence[tuple[float, float]],
                           period: float, lam: float) -> float:
    """Largest eigenvalue over all vertex matrices ``M(s, w)`` (h exact; negative = pass, float)."""
    N = len(nodes)
    h = period / N
    worst = -np.inf
    P = np.array(nodes)
    Pn = np.roll(P, -1, axis=0)
    lo = np.array([e[0] for e in enclosures])[:, None, None]
    hi = np.array([e[1] for e in enclosures])[:, None, None]
    A0, A1 = fam.A0f[None], fam.A1f[None]
    for w in (lo, hi):
        A = A0 + w * A1
        for Ps in (P, Pn):
            body = np.transpose(A, (0, 2, 1)) @ Ps + Ps @ A + 2 * lam * Ps
            M = (Pn - P) + h * body
            M = 0.5 * (M + np.transpose(M, (0, 2, 1)))
            worst = max(worst, float(np.max(np.linalg.eigvalsh(M))))
    return worst


def solve_periodic(fam: Family, w0: Callable[[float], float], period: float,
                   enclose: Callable[[int], Sequence[tuple[float, float]]],
                   upper: float) -> tuple[float, list[np.ndarray] | None, int, int]:
    """Float stage: ``(rate, nodes, N, tries)``, nodes None when no piecewise-linear P(t) was found.

    ``enclose(N)`` returns outward-rounded enclosures of w_0 on the N segments; ``upper`` is
    the numeric Floquet rate (the certified rate is below it).  Generated for a larger rate, the
    residual ``-I - 2 (lam_gen - lam) P`` is a margin proportional to P, which absorbs the
    interpolation and enclosure error ``O(h^2) P``.
    """
    if upper <= 0:
        return 0.0, None, 0, 0
    tries = 0
    cache: dict[int, list] = {}
    for fraction in PERIODIC_FRACTIONS:
        lam = fraction * upper
        for N in PERIODIC_GRIDS:
            if N not in cache:
                cache[N] = list(enclose(N))
            for g in PERIODIC_OVERRATES:
                nodes = periodic_lyapunov(fam, w0, period, lam + g * (upper - lam), N)
                tries += 1
                if nodes is not None and periodic_vertex_margin(fam, nodes, cache[N], period, lam) < 0:
                    scale = 1.0 / min(float(np.min(np.linalg.eigvalsh(P))) for P in nodes)
                    return lam, [scale * P for P in nodes], N, tries
    return 0.0, None, 0, tries


def propose(fam: Family, w0: sp.Expr) -> Proposal | None:
    """The converse-Lyapunov proposal, rounded exactly; None (withdraw) when none passes numerically."""
    w0 = sp.sympify(w0)
    period = period_of(w0, T)
    f = sp.lambdify(T, w0, "math")
    Tf = float(period)
    store: dict = {}

    def enclose(N: int):
        store[N] = segment_enclosures(w0, period, N)
        return [(float(a), float(b)) for a, b in store[N]]

    rate, nodes, N, tries = solve_periodic(fam, f, Tf, enclose, floquet_rate(fam, f, Tf))
    if nodes is None:
        return None
    cert = round_nodes(fam, NAME, rate, nodes, w0, (flint.fmpq(0), flint.fmpq(0)), period, store[N])
    return Proposal(NAME, cert, "optimal", tries)


def check(cert: LyapunovCertificate, fam: Family) -> Check:
    """Exact re-check of a periodic certificate (the module docstring's inequalities)."""
    lam, nodes, w0, period, bad = check_timed_nodes(cert, fam, f"route {NAME} needs a period")
    if bad is not None:
        return bad
    if not period.is_positive:
        return fail(f"period {period} is not positive")
    if sp.simplify(w0.subs(T, T + period) - w0) != 0:
        return fail(f"w_0 = {w0} is not {period}-periodic")
    N = len(nodes)
    segs = [(parse_q(a), parse_q(b)) for a, b in cert.segments]
    if len(segs) != N:
        return fail("one enclosure per segment is required")
    enc = segment_enclosures(w0, period, N) if fam.depends_on_w else [(flint.fmpq(0), flint.fmpq(0))] * N
    for k, ((lo, hi), (elo, ehi)) in enumerate(zip(segs, enc)):
        if not (lo <= elo and ehi <= hi):
            return fail(f"segment {k}: enclosure [{q_str(elo)}, {q_str(ehi)}] of w_0 is not inside "
                        f"[{q_str(lo)}, {q_str(hi)}]")
    h_lo, h_hi = ball_bounds(arb_eval(period, flint.arb(0)) / N)
    if h_lo <= 0:
        return fail("the step T/N is not enclosed away from 0")
    A0, A1 = qmat(cert.A0), qmat(cert.A1)
    n = len(A0)
    BC = node_terms(A0, A1, nodes, lam)  # B(P), C(P) of every node, reused by two segments
    for k in range(N):
        k1 = (k + 1) % N
        dP = qlin((1, nodes[k1]), (-1, nodes[k]))
        lo, hi = segs[k]
        for s in (k, k1):
            B, C = BC[s]
            for w in (lo, hi):
                body = qlin((1, B), (w, C))
                for h in (h_lo, h_hi):
                    M = [[dP[i][j] + h * body[i][j] for j in range(n)] for i in range(n)]
                    if not principal_minors_nonneg(qneg(M)):
                        return fail(f"segment {k}: vertex LMI fails at s = {0 if s == k else 1}, w = {q_str(w)}")
    return ok(f"{fam.equation}: periodic piecewise-linear P(t) on {N} segments of T = {period}, "
              f"V' <= -2*{q_str(lam)} V (exact, {8 * N} vertex LMIs, w_0 enclosures in ball arithmetic)")


ROUTE = Route(NAME, "(c)", accepts, propose, check, doc=__doc__, hull_of_nodes=True)
