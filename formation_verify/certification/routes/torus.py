"""Route ``torus``: quasi-periodic ``w_0 = c0 + r1 sin(om1 t + p1) + r2 sin(om2 t + p2)`` (two frequencies).

Setting.  ``w_0(t) = W(theta(t))`` with ``W(theta) = c0 + r1 sin theta_1 + r2 sin theta_2`` and
``theta' = (om1, om2)`` on the 2-torus (:func:`formation_verify.certification.reference.trig_terms`
parses the signal; its phases only fix ``theta(0)``).  The certificate is a Lyapunov function
on the *whole* torus, so it holds for every initial phase -- in particular for the phases of
the given ``w_0`` and for every shift ``w_0(t + t0)`` (uniformity in t0).  The frequencies
need not be incommensurate; the route is offered only when ``w_0`` has no exact period
(periodic signals go to route (c)).

Flow-aligned coordinates.  Every torus point is ``theta = (om1 s, phi + om2 s)`` for exactly
one ``(s, phi)`` in ``[0, T1) x [0, 2 pi)``, ``T1 = 2 pi / om1``; along the flow ``s' = 1`` and
``phi`` is constant, and ``W = c0 + r1 sin(om1 s) + r2 sin(phi + om2 s)``.  When s reaches
``T1`` the point is ``(0, phi + rho)``, ``rho = 2 pi om2 / om1`` (mod 2 pi): the flow is a
suspension of the circle rotation by rho.  P(s, phi) is bilinear on the cells
``[s_a, s_{a+1}] x [phi_j, phi_{j+1}]`` of the grid ``s_a = a h``, ``h = T1 / N_s``
(a = 0..N_s, the nodes at ``s = T1`` are separate nodes R_j), ``phi_j = j k``, ``k = 2 pi / N_phi``
(periodic in j).  ``V(t) = x(t)^T P(s(t), phi(t)) x(t)``.

Soundness.  (i) *Flow condition on a cell.*  With ``sigma = (s - s_a)/h``, ``eta = (phi - phi_j)/k``
in [0, 1], ``P = P00 + sigma E1 + eta E2 + sigma eta E12`` and, multiplying ``dV/dt`` by h > 0,
the decay condition ``V' <= -2 lam V`` reads ``x^T M x <= 0`` with::

    M = E1 + eta E12 + h (A(w)^T P + P A(w) + 2 lam P).

``w`` is not treated as a free parameter in its enclosure (that is first order in the cell
size, far too loose): ``w = l(sigma, eta) + r`` with ``l = a0 + a1 sigma + a2 eta`` the Taylor
polynomial of W at the cell centre (coefficients in ball arithmetic, rounded to the grid
``2**-40``, the rounding added to the remainder) and ``|r| <= eps``, ``eps = r1 u1^2 / 2 +
r2 u2^2 / 2`` (``|sin''| <= 1``; ``u1 = om1 h / 2``, ``u2 = om2 h / 2 + k / 2`` the half-widths
of the arguments).  Then ``l A1^T P + P A1 l`` has terms ``sigma^2`` and ``eta^2``; replacing
them by new variables ``q_s``, ``q_e``, the matrix ``M_l`` (M with w = l, h = h~ rational) is
affine in the pair ``(sigma, q_s)`` for fixed ``(eta, q_e)`` and vice versa (no monomial has
both sigma and q_s, or eta and q_e).  The point ``(sigma, sigma^2)`` lies in the triangle
with vertices (0, 0), (1, 1), (1/2, 0) (``s^2 >= 0``, ``s^2 <= s``, ``s^2 >= 2 s - 1``);
for a fixed x, ``x^T M_l x`` on the product of the two triangles is maximal at one of the
9 vertex pairs.  The rest is bounded isotropically: ``|r| h~ ||C(P)|| <= h~ eps max_c ||C(P_c)||``
(C(P) = A1^T P + P A1 is a convex combination of the corners' values) and the rounding
``|h - h~| ||body||`` with ``||body||`` at most its largest vertex value (a norm of a
multi-affine map, maximal at a vertex), all norms bounded by the max-row-sum norm.  Hence
``-M_l(v) - m I >= 0`` at the 9 vertices v (m the sum of these bounds) implies
``P' + A(w_0)^T P + P A(w_0) + 2 lam P <= 0`` at every point of the closed cell.
(ii) *Across cell faces.*  P is continuous on each slab ``0 <= s <= T1`` (neighbouring
cells share their face nodes) and affine along the flow segment in each cell, so along a
trajectory V is continuous and piecewise C^1, with finitely many breakpoints on a bounded
interval (faces ``s = s_a`` are crossed at spacing h; a trajectory lying on a face
``phi = phi_j`` is covered by both closed cells), and ``V' <= -2 lam V`` on every open piece.
(iii) *The jump at s = T1.*  There the trajectory leaves the node row R and re-enters at
``(0, phi + rho)``; ``V`` may jump *down* only: ``P(0, phi + rho) <= R(phi)`` for every phi.
In grid units ``phi + rho = (j + m0 + d) k`` for ``phi = phi_j``, with the integer
``m0 = floor(N_phi om2 / om1)`` (decided in ball arithmetic) and ``d`` in ``[d_lo, d_hi]``
inside (0, 1).  ``R(phi) - P(0, phi + rho)`` is piecewise affine on ``[phi_j, phi_{j+1}]`` with one
kink at ``phi_{j+1} - d k``; it is checked at ``phi_j`` and at the kink (``phi_{j+1}`` is the
next interval's first point), each affine in d and so checked at ``d_lo`` and ``d_hi``.
(iv) Then ``V(t) <= e^{-2 lam (t - t0)} V(t0)`` along every trajectory from every initial phase
(the cells and the jump cover the whole torus), and ``p_min I <= P <= p_max I`` at the nodes
(so everywhere, by convexity) gives ``|x(t)| <= sqrt(p_max / p_min) e^{-lam (t - t0)} |x(t0)|``.

The checker recomputes everything from the certificate's ``w_0`` (whitelist parser), the
grid ``(N_s, N_phi)`` (stored in ``interval``) and the nodes (row-major in s, ``(N_s + 1) N_phi``
matrices on the grid ``2**-40``): the trigonometric form, T1, h, k, rho in ball arithmetic,
the Taylor coefficients and eps per cell, then the ``9 N_s N_phi`` vertex inequalities in exact
integer arithmetic (every quantity scaled to a common denominator) and the ``4 N_phi`` jump
inequalities in exact rationals.

Proposal (float stage): the converse Lyapunov function at the rate ``lam_g = lam + g (mu - lam)``
(mu a numeric Lyapunov-exponent estimate): ``P`` at ``s = T1`` by the forward integral
``int_0^L e^{2 lam_g tau} Phi^T Phi`` from the phase ``(0, phi_j + rho)``, then integrated backward in s
along each line ``phi_j`` (``P' = -(A + lam_g I)^T P - P (A + lam_g I) - I``); weighted by
``e^{2 kappa s}`` (kappa a share of ``lam_g - lam``) so that the jump has a margin; the vertex
inequalities are evaluated in floats first.  Fractions are tried in decreasing order; at each, the
grids of :data:`~formation_verify.defaults.TORUS_GRIDS` in order, a finer one only when the coarser
one's flow margin was positive but below :data:`~formation_verify.defaults.TORUS_REFINE_BELOW` (the
flow-direction interpolation error is first order in the step, so halving it divides a positive
margin by about 4).  The route withdraws when no fraction passes.
"""
from __future__ import annotations

from fractions import Fraction
from itertools import combinations
from math import gcd

import flint
import numpy as np
import sympy as sp

from formation_verify.arith import (arb_eval, ball_bounds, parse_q, principal_minors_nonneg, q_str, qlin, qmat)
from formation_verify.certification.certificate import LyapunovCertificate
from formation_verify.certification.family import Family, rk4, torus_lyapunov_rate
from formation_verify.certification.reference import period_of, trig_terms
from formation_verify.certification.routes.base import Acceptance, Proposal, Route, check_nodes, fail, ok, round_nodes
from formation_verify.claims import Check
from formation_verify.defaults import (TORUS_FRACTIONS, TORUS_GRIDS, TORUS_REFINE_BELOW,
                                       TORUS_JUMP_SHARE, TORUS_OVERRATES, TORUS_STEP, TORUS_SUBSTEPS)
from formation_verify.expr import T, parse_expression

NAME = "torus"
_BITS = 40
_ONE = 1 << _BITS

__all__ = ["NAME", "ROUTE", "accepts", "propose", "check", "torus_terms", "lyapunov_estimate", "proposal_nodes",
           "float_margins"]

# the 9 vertex pairs of the two triangles {(0, 0), (1, 1), (1/2, 0)} for (sigma, q_s) and (eta, q_e)
_TRI = ((Fraction(0), Fraction(0)), (Fraction(1), Fraction(1)), (Fraction(1, 2), Fraction(0)))
_VERTICES = tuple((s, qs, e, qe) for s, qs in _TRI for e, qe in _TRI)


def torus_terms(w0: sp.Expr) -> tuple[sp.Expr, tuple[tuple[sp.Expr, sp.Expr], ...]] | None:
    """``(c0, ((om1, r1), (om2, r2)))`` of a two-frequency trigonometric polynomial, or None."""
    parsed = trig_terms(sp.sympify(w0), T)
    if parsed is None or len(parsed[1]) != 2 or not parsed[0].is_real:
        return None
    return parsed[0], tuple(parsed[1])


def accepts(fam: Family, w0: sp.Expr) -> Acceptance:
    """A depends on w and ``w_0`` is a two-frequency trigonometric polynomial without an exact period."""
    w0 = sp.sympify(w0)
    if not fam.depends_on_w or not w0.has(T):
        return Acceptance(False, "no time-varying w0 in A(w)")
    if fam.size > 3:
        return Acceptance(False, f"the exact torus checks decide matrices of size <= 3, not {fam.size}")
    if torus_terms(w0) is None:
        return Acceptance(False, f"w0 = {w0} is not c0 + r1 sin(om1 t + p1) + r2 sin(om2 t + p2)")
    if period_of(w0, T) is not None:
        return Acceptance(False, f"w0 = {w0} is periodic (route (c))")
    return Acceptance(True, "w0 is quasi-periodic on the 2-torus")


# -- float stage ------------------------------------------------------------------------------
def _floats(terms):
    c0, ((o1, r1), (o2, r2)) = terms
    return float(c0), float(o1), float(r1), float(o2), float(r2)


def _W(s, phi, c0, o1, r1, o2, r2):
    return c0 + r1 * np.sin(o1 * s) + r2 * np.sin(phi + o2 * s)


def arb_terms(terms) -> tuple[flint.arb, ...]:
    """``(c0, om1, r1, om2, r2)`` of the trigonometric form as balls (the exact checks of both torus routes)."""
    zero = flint.arb(0)
    (o1, r1), (o2, r2) = terms[1]
    return tuple(arb_eval(x, zero) for x in (terms[0], o1, r1, o2, r2))


def lyapunov_estimate(fam: Family, terms) -> float:
    """Numeric top Lyapunov exponent (as a decay rate): :func:`~formation_verify.certification.family.torus_lyapunov_rate`."""
    return torus_lyapunov_rate(fam, *_floats(terms))


def proposal_nodes(fam: Family, terms, Ns: int, Nphi: int, lam_gen: float, horizon: float) -> np.ndarray:
    """Converse-Lyapunov nodes ``P[a, j]`` (shape ``(Ns + 1, Nphi, n, n)``) at the rate ``lam_gen`` (float)."""
    c0, o1, r1, o2, r2 = _floats(terms)
    n = fam.size
    A0, A1, eye = fam.A0f, fam.A1f, np.eye(n)
    T1 = 2 * np.pi / o1
    rho = (o2 * T1) % (2 * np.pi)
    phi = np.arange(Nphi) * 2 * np.pi / Nphi

    def Abar(w):
        return A0 + w[:, None, None] * A1 + lam_gen * eye

    def fwd(t, y):
        Phi = y[:, :n, :]
        return np.concatenate([Abar(_W(t, phi + rho, c0, o1, r1, o2, r2)) @ Phi,
                               np.swapaxes(Phi, 1, 2) @ Phi], axis=1)

    y = np.concatenate([np.broadcast_to(eye, (Nphi, n, n)), np.zeros((Nphi, n, n))], axis=1)
    y = rk4(fwd, y, 0.0, horizon, max(1, int(horizon / TORUS_STEP)))
    X = y[:, n:, :]
    X = 0.5 * (X + np.swapaxes(X, 1, 2))

    def bwd(s, P):
        A = Abar(_W(s, phi, c0, o1, r1, o2, r2))
        return -(np.swapaxes(A, 1, 2) @ P + P @ A) - eye

    h = T1 / Ns
    nodes = np.empty((Ns + 1, Nphi, n, n))
    nodes[Ns] = X
    P = X
    for a in range(Ns, 0, -1):
        P = rk4(bwd, P, a * h, (a - 1) * h, TORUS_SUBSTEPS)
        nodes[a - 1] = 0.5 * (P + np.swapaxes(P, 1, 2))
    return nodes


def weighted_nodes(fam: Family, terms, Ns: int, Nphi: int, mu: float, lam: float, overrate: float,
                   jump_share: float) -> np.ndarray:
    """The proposal of both torus routes: converse nodes at ``lam_gen = lam + overrate (mu - lam)`` weighted by
    ``e^{2 kappa s}``, ``kappa = jump_share (lam_gen - lam)`` (the jump's margin); not normalized."""
    lam_gen = lam + overrate * (mu - lam)
    kappa = jump_share * (lam_gen - lam)
    nodes = proposal_nodes(fam, terms, Ns, Nphi, lam_gen, min(2000.0, 8.0 / (mu - lam_gen)))
    s = np.arange(Ns + 1) * (2 * np.pi / float(terms[1][0][0])) / Ns
    return nodes * np.exp(2 * kappa * s)[:, None, None, None]


def float_margins(fam: Family, terms, nodes: np.ndarray, lam: float) -> tuple[float, float]:
    """Largest eigenvalue (plus the isotropic margin) over the vertex matrices, and over the jump checks (float)."""
    c0, o1, r1, o2, r2 = _floats(terms)
    Ns, Nphi = nodes.shape[0] - 1, nodes.shape[1]
    A0, A1 = fam.A0f, fam.A1f
    T1 = 2 * np.pi / o1
    h, k = T1 / Ns, 2 * np.pi / Nphi

    def B(P):
        return np.swapaxes(A0, -1, -2) @ P + P @ A0 + 2 * lam * P

    def C(P):
        return A1.T @ P + P @ A1

    corners = (nodes[:-1], nodes[1:], np.roll(nodes[:-1], -1, 1), np.roll(nodes[1:], -1, 1))  # 00 10 01 11
    Bc, Cc = [B(X) for X in corners], [C(X) for X in corners]
    sc, pc = np.meshgrid((np.arange(Ns) + 0.5) * h, (np.arange(Nphi) + 0.5) * k, indexing="ij")
    wc = _W(sc, pc, c0, o1, r1, o2, r2)
    a1 = (r1 * o1 * np.cos(o1 * sc) + r2 * o2 * np.cos(pc + o2 * sc)) * h
    a2 = r2 * np.cos(pc + o2 * sc) * k
    a0 = wc - a1 / 2 - a2 / 2
    eps = abs(r1) * (o1 * h / 2) ** 2 / 2 + abs(r2) * (o2 * h / 2 + k / 2) ** 2 / 2
    cmax = np.max([np.abs(X).sum(-1).max(-1) for X in Cc], axis=0)
    worst = -np.inf
    ex = lambda x: x[..., None, None]  # noqa: E731
    for s, qs, e, qe in _VERTICES:
        s, qs, e, qe = float(s), float(qs), float(e), float(qe)
        beta = ((1 - s) * (1 - e), s * (1 - e), (1 - s) * e, s * e)
        sb = ((s - qs) * (1 - e), qs * (1 - e), (s - qs) * e, qs * e)
        eb = ((1 - s) * (e - qe), s * (e - qe), (1 - s) * qe, s * qe)
        delta = (-(1 - e), 1 - e, -e, e)
        M = sum(d * X for d, X in zip(delta, corners))
        body = sum(b * Bx + (b * ex(a0) + u * ex(a1) + v * ex(a2)) * Cx
                   for b, u, v, Bx, Cx in zip(beta, sb, eb, Bc, Cc))
        M = M + h * body
        M = 0.5 * (M + np.swapaxes(M, -1, -2))
        worst = max(worst, float(np.max(np.linalg.eigvalsh(M)[..., -1] + h * eps * cmax)))
    return worst, jump_margin(nodes, o1, o2)


def jump_margin(nodes: np.ndarray, o1: float, o2: float) -> float:
    """Largest eigenvalue over the float jump checks ``P(0, phi + rho) - R(phi)`` (must be < 0; nodes ``(Ns + 1, Nphi, n, n)``)."""
    Ns, Nphi = nodes.shape[0] - 1, nodes.shape[1]
    m0, d = _shift_float(Nphi, o1, o2)
    R, P0 = nodes[Ns], nodes[0]
    jump = -np.inf
    for j in range(Nphi):
        i = (j + m0) % Nphi
        L1 = (1 - d) * P0[i] + d * P0[(i + 1) % Nphi]
        R2 = d * R[j] + (1 - d) * R[(j + 1) % Nphi]
        jump = max(jump, float(np.max(np.linalg.eigvalsh(L1 - R[j]))),
                   float(np.max(np.linalg.eigvalsh(P0[(i + 1) % Nphi] - R2))))
    return jump


def _shift_float(Nphi, o1, o2):
    v = Nphi * o2 / o1
    m0 = int(np.floor(v))
    return m0, v - m0


def propose(fam: Family, w0: sp.Expr) -> Proposal | None:
    """The weighted converse-Lyapunov proposal, rounded exactly; None (withdraw) when no fraction passes."""
    w0 = sp.sympify(w0)
    terms = torus_terms(w0)
    mu = lyapunov_estimate(fam, terms)
    tries = 0
    if mu <= 0:
        return None
    for frac in TORUS_FRACTIONS:
        for Ns, Nphi in TORUS_GRIDS:
            closest = np.inf
            for g in TORUS_OVERRATES:
                lam = frac * mu
                tries += 1
                nodes = weighted_nodes(fam, terms, Ns, Nphi, mu, lam, g, TORUS_JUMP_SHARE)
                if not np.all(np.isfinite(nodes)):
                    continue
                flow, jump = float_margins(fam, terms, nodes, lam)
                if flow < 0 and jump < 0:
                    scale = 1.0 / float(np.min(np.linalg.eigvalsh(nodes)))
                    flat = [scale * P for P in nodes.reshape(-1, fam.size, fam.size)]
                    cert = round_nodes(fam, NAME, lam, flat, w0, (Ns, Nphi), 2 * sp.pi / terms[1][0][0])
                    return Proposal(NAME, cert, "optimal", tries)
                if jump < 0:
                    closest = min(closest, flow)
            if closest > TORUS_REFINE_BELOW:
                break  # a finer grid along the flow divides the flow margin by about 4: hopeless at this fraction
    return None


# -- exact check ----------------------------------------------------------------------------
def _q_bounds(x: flint.arb) -> tuple[flint.fmpq, flint.fmpq]:
    return ball_bounds(x)


def _round_grid(x: flint.arb) -> tuple[int, flint.fmpq]:
    """``(a, e)``: the integer a = round(x 2^40) and an exact bound ``|x - a 2^-40| <= e``."""
    lo, hi = _q_bounds(x)
    mid = (lo + hi) / 2
    a = int((mid * _ONE + flint.fmpq(1, 2)).floor())
    c = flint.fmpq(a, _ONE)
    return a, max(hi - c, c - lo)


def _imat(rows, scale: int, what: str) -> list[list[int]]:
    out = []
    for row in rows:
        r = []
        for x in row:
            y = x * scale
            if y.q != 1:
                raise ValueError(f"{what} is not on the grid 2^-{_BITS}")
            r.append(int(y.p))
        out.append(r)
    return out


def _obj(a) -> np.ndarray:
    out = np.empty(np.shape(a), dtype=object)
    out[...] = a
    return out


def _psd_all(N: np.ndarray) -> np.ndarray:
    """Exact: which of the symmetric integer matrices ``N[..., :, :]`` are PSD (all principal minors >= 0)."""
    n = N.shape[-1]
    good = np.ones(N.shape[:-2], dtype=bool)
    for size in range(1, n + 1):
        for idx in combinations(range(n), size):
            if size == 1:
                d = N[..., idx[0], idx[0]]
            elif size == 2:
                i, j = idx
                d = N[..., i, i] * N[..., j, j] - N[..., i, j] * N[..., j, i]
            elif size == 3:
                i, j, l = idx
                d = (N[..., i, i] * (N[..., j, j] * N[..., l, l] - N[..., j, l] * N[..., l, j])
                     - N[..., i, j] * (N[..., j, i] * N[..., l, l] - N[..., j, l] * N[..., l, i])
                     + N[..., i, l] * (N[..., j, i] * N[..., l, j] - N[..., j, j] * N[..., l, i]))
            else:
                raise ValueError("the torus checker handles n <= 3")
            good &= np.asarray(d >= 0, dtype=bool)
    return good


def open_certificate(cert: LyapunovCertificate, route: str, n: int) -> tuple | Check:
    """The opening both torus routes share: ``(lam, pmin, pmax, terms, Ns, Nphi)`` read exactly, or the refuted check.

    The subsystem size ``n`` (at most 3: the exact minors); ``w_0`` by the whitelist parser and its
    two-frequency form; the grid ``(N_s, N_phi)`` from ``interval`` and the node count ``(N_s + 1) N_phi``.
    """
    if n > 3:
        return fail(f"route {route} decides matrices of size <= 3, not {n}")
    lam, pmin, pmax = parse_q(cert.rate), parse_q(cert.pmin), parse_q(cert.pmax)
    w0 = parse_expression(str(cert.w0), key="certificate.w0")
    terms = torus_terms(w0)
    if terms is None:
        return fail(f"w_0 = {w0} is not a two-frequency trigonometric polynomial")
    try:
        Ns, Nphi = (int(x) for x in cert.interval)
    except (TypeError, ValueError):
        return fail(f"route {route} stores the grid (N_s, N_phi) as two integers")
    if Ns < 1 or Nphi < 2 or len(cert.nodes) != (Ns + 1) * Nphi:
        return fail(f"grid {Ns} x {Nphi} needs {(Ns + 1) * Nphi} nodes, got {len(cert.nodes)}")
    return lam, pmin, pmax, terms, Ns, Nphi


def check(cert: LyapunovCertificate, fam: Family) -> Check:
    """Exact re-check of a torus certificate (the module docstring's inequalities)."""
    opened = open_certificate(cert, NAME, fam.size)
    if isinstance(opened, Check):
        return opened
    lam, pmin, pmax, terms, Ns, Nphi = opened
    nodes, bad = check_nodes(cert, fam.size, pmin, pmax)
    if bad is not None:
        return bad
    n = fam.size
    c0, o1, r1, o2, r2 = arb_terms(terms)
    if not (o1 > 0 and o2 > 0):
        return fail("frequencies must be positive")
    two_pi = 2 * flint.arb.pi()
    T1 = two_pi / o1
    hb, kb = T1 / Ns, two_pi / Nphi
    H, dh = _round_grid(hb)
    if H <= 0:
        return fail("the step T1/N_s is not enclosed away from 0")
    # Taylor remainder of W on a cell (|sin''| <= 1) and the coefficients of l per cell (ball arithmetic)
    u1, u2 = o1 * hb / 2, o2 * hb / 2 + kb / 2
    eps = _q_bounds(abs(r1) * u1 * u1 / 2 + abs(r2) * u2 * u2 / 2)[1]
    a = np.empty((3, Ns, Nphi), dtype=object)
    s_rows = [(flint.arb(i) + flint.arb(1) / 2) * hb for i in range(Ns)]
    sin1 = [(o1 * s).sin() for s in s_rows]
    cos1 = [(o1 * s).cos() for s in s_rows]
    err = flint.fmpq(0)
    for i in range(Ns):
        for j in range(Nphi):
            arg = (flint.arb(j) + flint.arb(1) / 2) * kb + o2 * s_rows[i]
            sn, cs = arg.sin(), arg.cos()
            al1 = (r1 * o1 * cos1[i] + r2 * o2 * cs) * hb
            al2 = r2 * cs * kb
            al0 = c0 + r1 * sin1[i] + r2 * sn - al1 / 2 - al2 / 2
            for idx, al in enumerate((al0, al1, al2)):
                a[idx, i, j], e = _round_grid(al)
                err = max(err, e)
    eps_total = eps + 3 * err  # |l~ - l| <= e0 + e1 + e2 on the cell (sigma, eta in [0, 1])
    E = int((eps_total * _ONE).ceil())
    Dh = int((dh * _ONE * _ONE).ceil())
    # common denominators: P on 2^-40, A0, A1 and 2 lam scaled by D
    A0, A1 = qmat(cert.A0), qmat(cert.A1)
    D = 1
    for x in [y for row in A0 + A1 for y in row] + [2 * lam]:
        D = D * int(x.q) // gcd(D, int(x.q))
    iA0, iA1 = _obj(_imat(A0, D, "A0")), _obj(_imat(A1, D, "A1"))
    L2 = int((2 * lam * D).p)
    try:
        P = _obj([_imat(Pk, _ONE, f"node {k}") for k, Pk in enumerate(nodes)]).reshape(Ns + 1, Nphi, n, n)
    except ValueError as why:
        return fail(str(why))
    Bh = np.matmul(iA0.T, P) + np.matmul(P, iA0) + L2 * P       # D 2^40 B(P)
    Ch = np.matmul(iA1.T, P) + np.matmul(P, iA1)                 # D 2^40 C(P)

    def corners(X):
        return (X[:-1], X[1:], np.roll(X[:-1], -1, axis=1), np.roll(X[1:], -1, axis=1))

    Pc, Bc, Cc = corners(P), corners(Bh), corners(Ch)
    cmax = np.maximum.reduce([np.abs(X).sum(axis=-1).max(axis=-1) for X in Cc])
    a0, a1, a2 = (x[..., None, None] for x in a)
    bodies, Es = [], []
    for s, qs, e, qe in _VERTICES:
        w4 = lambda x: int(4 * x)  # noqa: E731  (every weight has denominator 1, 2 or 4)
        beta = [w4(x) for x in ((1 - s) * (1 - e), s * (1 - e), (1 - s) * e, s * e)]
        sb = [w4(x) for x in ((s - qs) * (1 - e), qs * (1 - e), (s - qs) * e, qs * e)]
        eb = [w4(x) for x in ((1 - s) * (e - qe), s * (e - qe), (1 - s) * qe, s * qe)]
        delta = [w4(x) for x in (-(1 - e), 1 - e, -e, e)]
        body = sum(b * _ONE * Bx + (b * a0 + u * a1 + v * a2) * Cx for b, u, v, Bx, Cx in zip(beta, sb, eb, Bc, Cc))
        bodies.append(body)                                         # 4 D 2^80 body_l at the vertex
        Es.append(sum(d * X for d, X in zip(delta, Pc)))            # 4 (E1 + eta E12) 2^40
    bmax = np.maximum.reduce([np.abs(b).sum(axis=-1).max(axis=-1) for b in bodies])
    # isotropic margin, scaled by 4 D 2^120: 4 H eps 2^40 Cmax + dh (2^40 bodymax + 4 eps 2^80 Cmax), rounded up
    top = Dh * bmax + 4 * Dh * E * cmax
    m = 4 * H * E * cmax + (-((-top) // _ONE))
    eye = _obj(np.eye(n, dtype=int).tolist())
    scaleE = D * (1 << (2 * _BITS))
    for v, (body, Ev) in enumerate(zip(bodies, Es)):
        M = scaleE * Ev + H * body
        N = -M - m[..., None, None] * eye
        good = _psd_all(N)
        if not good.all():
            i, j = map(int, np.argwhere(~good)[0])
            s, qs, e, qe = _VERTICES[v]
            return fail(f"cell (s {i}, phi {j}): vertex inequality fails at (sigma, q_s, eta, q_e) = "
                        f"({s}, {qs}, {e}, {qe})")
    bad = check_jump(nodes, Ns, Nphi, o1, o2)
    if bad is not None:
        return bad
    return ok(f"{fam.equation}: P(s, phi) bilinear on the {Ns} x {Nphi} flow-aligned grid of the 2-torus of "
              f"w_0 (every phase), V' <= -2*{q_str(lam)} V (exact: {9 * Ns * Nphi} vertex inequalities with the "
              f"Taylor form of w_0 per cell in ball arithmetic, {4 * Nphi} jump inequalities)")


def check_jump(nodes: list, Ns: int, Nphi: int, o1: flint.arb, o2: flint.arb) -> Check | None:
    """Exact: the jump at ``s = T1``, ``P(0, phi + rho) <= R(phi)`` for every phi (module docstring, (iii)).

    ``nodes`` row-major in s (``(Ns + 1) Nphi`` exact matrices, the last row R); None, or the refuted check.
    """
    vb = Nphi * o2 / o1
    vlo, vhi = _q_bounds(vb)
    m0 = int(vlo.floor())
    if int(vhi.floor()) != m0 or vlo.floor() == vlo:
        return fail("the rotation N_phi om2 / om1 is not enclosed strictly between two integers")
    dlo, dhi = vlo - m0, vhi - m0
    R = nodes[Ns * Nphi:]
    P0 = nodes[:Nphi]
    for j in range(Nphi):
        i = (j + m0) % Nphi
        i1, j1 = (i + 1) % Nphi, (j + 1) % Nphi
        for d in (dlo, dhi):
            first = qlin((1, R[j]), (d - 1, P0[i]), (-d, P0[i1]))
            kink = qlin((d, R[j]), (1 - d, R[j1]), (-1, P0[i1]))
            if not (principal_minors_nonneg(first) and principal_minors_nonneg(kink)):
                return fail(f"jump at s = T1, phi_{j}: P(0, phi + rho) <= R(phi) fails (d = {q_str(d)})")
    return None


#: a fallback since route (e') torus-step (same signals, 88-95 % of the exponent where this route reaches 30-88 %,
#: docs/certify.md): tried only when torus-step withdraws, not computed beside it
ROUTE = Route(NAME, "(e)", accepts, propose, check, fallback=True, doc=__doc__, hull_of_nodes=True)
