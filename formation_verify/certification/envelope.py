"""The cascade envelope: a comparison system along the tree, solved on a time grid in ball arithmetic.

Statement
---------
For every robot i and every initial error with ``max_j |e_j(t0)| <= rho`` (``ball_radius``)::

    |e_i(t)| <= K_i e^{-lambda_i (t - t0)} |e_i(t0)|,     sup_t |x1_i(t)| <= M_i,

with ``lambda_i = min(l1_i, l2_i, f max(l1_i, l2_i))`` (:func:`envelope_rate`, ``f`` =
:data:`~formation_verify.defaults.LAMBDA_FRACTION`): the same rate as before, only K is new.

Soundness
---------
Robot i with leader L.  Heading certificate (17b)/(30) (decoupled per robot):
``|x2_i(s)| <= k2_i e^{-l2_i s} |x2_i(0)|``, ``k2 = sqrt(pmax/pmin)`` (s = t - t0).  The derived
interconnection (checked symbolically by :func:`interconnection_structure`, (38)) is::

    x1_i' = (A0 + w0(t) A1) x1_i + delta_i(t) A1 x1_i + v_L(t) h(e_th,i),   |h| <= |e_th,i| <= |x2_i|,

``delta_i = w_i - w_0 = sum_{j in path(i)} (w_j - w_{L_j})`` with ``|w_j - w_{L_j}| <= om_j |x2_j|``,
so ``|delta_i(s)| <= d_i(s) := rho sum_{j in path(i)} om_j k2_j e^{-l2_j s}`` (decreasing);
``v_L - v_0 = sum_{j in path(L)} y_j``, ``y_j = v_j - v_{L_j}``, ``|y_j| <= nu_j |x1_j|``.

Two metrics for ``z = x1_i``:

* ``P0`` (:func:`nonexpansive_metric`, exact): ``P0 A1 + A1^T P0 = 0`` and ``P0 A0 + A0^T P0 <= 0``.
  Then for *every* w, ``z^T P0 (A0 + w A1) z <= 0``: the rotation by ``w0 + delta_i`` -- however
  large delta_i -- is non-expansive, and ``q = |z|_{P0}`` satisfies ``q' <= sqrt(p0max) |v_L| |h|``
  (upper Dini derivative; kinematic ``P0 = I``, dynamic ``diag(c3, 1, c3)`` in (e_x, e_v, e_y)).
* ``P`` of the nominal certificate (20)/(32), rate ``l1``, ``pmin I <= P(t) <= pmax I``: with ``m``
  such that ``|z^T P A1 z| <= m z^T P z`` (:func:`log_norm_bound`: exact at every node, hence for
  every convex combination of nodes, which is what every node-based route's ``P(t)`` is; else
  ``m = sqrt(pmax/pmin) |A1|_F``), ``r = |z|_P`` satisfies
  ``r' <= (-l1 + m d_i(s)) r + sqrt(pmax) |v_L| |h|``.

Heading transients: when the heading subsystem has no w dependence (``A1 = 0``: (17b), (30)),
``x2_i(s) = e^{F s} x2_i(0)`` exactly, ``F = A0``; with the derived outputs
``w_i - w_L = g^T x2_i`` and ``e_th,i = x2_i[k]`` (:func:`heading_outputs`) the grid uses
``sup_step |g^T e^{F s}|`` and ``sup_step |e_k^T e^{F s}|`` (enclosed in ball arithmetic on
:data:`~formation_verify.defaults.HEADING_SUBSTEPS` sub-intervals of every step,
``e^{F s} = e^{F s_j} e^{F u}``), whichever is smaller than the certificate's ``om k2 e^{-l2 s}``
and ``k2 e^{-l2 s}``; so ``d_i`` and ``|h_i| <= |e_th,i|`` are per-step sup bounds, and the tail
keeps the certificate's bounds.

Both are linear scalar differential inequalities.  On the grid ``s_k = k T/N`` (N =
:data:`~formation_verify.defaults.ENVELOPE_STEPS`, or ``ENVELOPE_STEPS_LARGE`` above
``ENVELOPE_FULL_UP_TO`` robots; ``T = ENVELOPE_HORIZON / min l2``) the
coefficients are bounded on each step by sup-bounds on the step (``d_i``, the heading factor and
the upstream sums), so with constant ``a_k``, ``b_k`` on the step the
comparison lemma gives ``u(s_{k+1}) <= e^{a_k h} u(s_k) + b_k (e^{a_k h} - 1)/a_k`` and, the
comparison solution being monotone on the step, ``sup_step u <= max`` of its two ends.  Every
bound is kept as ``u(s) <= alpha(s) |x1_i(0)| + beta(s) |x2_i(0)|`` (start: ``alpha = sqrt(mmax)``,
``beta = 0``); the forcing adds ``b_k`` to beta only (``|h(s)| <= eta_th(s) |x2_i(0)|``).  The bound
runs in the P0 metric up to a switch time ``T0`` (one of
:data:`~formation_verify.defaults.ENVELOPE_SWITCH_STEPS`; each is sound, the smallest K is kept),
converts by ``|z|_P <= sqrt(pmax/p0min) |z|_{P0}`` and continues in P.  Every run is a bound of
the same trajectories, so the per-step sup of ``|y_i|`` passed downstream and ``M_i`` are the
least over the runs.  Euclidean:
``|z| <= u / sqrt(mmin)``.  Upstream, ``sup_step |y_j| <= nu_j rho |(alpha_j, beta_j)| / sqrt(mmin_j)``
(Cauchy-Schwarz with ``|(|x1_j(0)|, |x2_j(0)|)| <= rho``), summed along the path in tree order:
the comparison system is triangular (a robot's bound needs only its path's bounds).

Tail ``s >= T``: ``|v_L| <= bv0 + sum_{j in path(L)} sup_{s>=T} |y_j|``; with
``E = exp(m int_T^inf d_i)`` and ``gap = max(l1, l2) - lambda > 0``,
``e^{lambda s} r(s) <= E (e^{lambda T} r(T) + sqrt(pmax) |v_L| k2 e^{-(l2-lambda) T} / gap)`` (the integral
``int_T^s e^{-(l1-lambda)(s-u)} e^{-(l2-lambda) u} du`` is at most ``e^{-(l2-lambda)T}/gap`` whichever
of l1, l2 is larger, as ``lambda <= min(l1, l2)``).  When ``l1 > lambda`` the sum may be replaced by a
maximum: ``w = e^{lambda s} r / exp(m int_T^s d_i)`` satisfies ``w' <= -(l1 - lambda) w + F`` with
``F = sqrt(pmax) |v_L| k2 e^{-(l2-lambda) T} |x2_i(0)|``, so w never rises above
``max(w(T), F / (l1 - lambda))`` (where w exceeds that level, w' < 0); the smaller of the two bounds
is kept.  On the paper's kinematic set-up this halves robot 1's K (202 -> 107), whose ratio
``e^{2 s} |x1(s)|`` is still rising at T.

``K_a = sup_s e^{lambda s} alpha(s)/sqrt(mmin)``, ``K_b`` likewise for beta (the step sup uses
``e^{lambda s_{k+1}}``); then ``e^{lambda s} |e_i(s)| <= |(K_a a + K_b b, k2 b)|`` with
``a = |x1_i(0)|``, ``b = |x2_i(0)|`` (``lambda <= l2``), so ``K_i = sigma_max([[K_a, K_b], [0, k2]])``;
``M_i = rho sup_s |(alpha, beta)|/sqrt(mmin)``; for the run that stays in P0 up to T, the tail of M
is taken in P0 too (non-expansive for every w: ``q(s) <= q(T) + sqrt(p0max) (bv0 + up) k2 e^{-l2 T}/l2
|x2_i(0)|`` for all s >= T), without the conversion factor ``sqrt(pmax/p0min)`` (paper kinematic
set-up: M_1 12.9 -> 7.7 m).  Every number is an arb ball; K, M are their upper
ends.  Nothing compounds as ``e^{sqrt(kappa) int |delta|}`` (the P0 phase absorbs the large early
delta), and an upstream transient enters a follower only through ``y_j(s) |h_i(s)|`` resolved in
time.  The certificate stores no new number: ``check`` recomputes this from the file's exact
Lyapunov data (the same function).
"""
from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from functools import lru_cache
from typing import Any, Mapping

import flint
import numpy as np
import sympy as sp

from formation_verify.arith import (arb_of, ball_bounds, float_upper, parse_q, principal_minors_nonneg, q_str, qlin,
                                    qmat, qmul, qT)
from formation_verify.certification.certificate import LyapunovCertificate
from formation_verify.certification.family import family
from formation_verify.certification.routes import hull_nodes
from formation_verify.claims import REFUTED, VERIFIED, Check
from formation_verify.defaults import (ENVELOPE_FULL_UP_TO, ENVELOPE_HORIZON, ENVELOPE_STEPS, ENVELOPE_STEPS_LARGE,
                                       ENVELOPE_SWITCH_STEPS, ENVELOPE_SWITCH_STEPS_LARGE, HEADING_SUBSTEPS,
                                       LAMBDA_FRACTION)
from formation_verify.symbolic.cascade import g_rows
from formation_verify.symbolic.stacked import Stack, robot
from formation_verify.symbolic.symbols import PAIR

__all__ = ["EnvelopeBound", "interconnection_structure", "heading_outputs", "velocity_gradient", "compose_envelopes",
           "envelope_rate",
           "nonexpansive_metric", "log_norm_bound"]

_FRACTION = flint.fmpq(*LAMBDA_FRACTION)


@lru_cache(maxsize=None)
def interconnection_structure(model: str) -> tuple[Check, sp.Expr, sp.Expr]:
    """Check ``g_i = (w_i - w_0) A1 x1_i + v_L h(e_th)`` with ``|h|^2 = 2 - 2 cos e_th`` on the derivation (38).

    Returns the check and the pair gradient norms ``(om, nu)`` of ``w_i - w_L`` w.r.t. x2_i
    and of ``v_i - v_L`` w.r.t. x1_i, in the pair gain symbols ``c1..c6``.
    """
    stack = Stack([0, 1], model, dth={1: sp.Integer(0), 2: sp.Integer(0)})
    r, lead = robot(2), robot(1)
    x1, x2 = sp.Matrix(stack.x1(2)), sp.Matrix(stack.x2(2))
    fam_A1 = sp.Matrix(family(model, "nominal", {g: 1 for g in PAIR.gains}).A1)
    defs = stack.velocity_definition(2)
    w_i = defs[r.w]
    rem = sp.Matrix(g_rows(stack, 2)) - (w_i - PAIR.w0) * fam_A1 * x1
    rem = sp.simplify(rem / lead.v)
    ok = not any(rem.has(s) for s in list(x1) + [lead.v, lead.w, PAIR.w0])
    norm_ok = ok and sp.simplify(sum(e**2 for e in rem) - (2 - 2 * sp.cos(r.e_th))) == 0
    ren = {r.gains[g]: PAIR.gains[g] for g in PAIR.gains}
    om = sp.sqrt(sum(sp.diff(w_i - lead.w, s) ** 2 for s in x2)).xreplace(ren)
    nu = sp.sqrt(sum(sp.diff(defs[r.v] - lead.v, s) ** 2 for s in x1)).xreplace(ren)
    if norm_ok:
        chk = Check(VERIFIED, "derived g_i - (w_i - w_0) A1 x1_i = v_L h(e_th) with |h|^2 = 2 - 2 cos e_th <= e_th^2; "
                              f"|w_i - w_L| <= {om} |x2_i|, |v_i - v_L| <= {nu} |x1_i|")
    else:
        chk = Check(REFUTED, f"the derived interconnection does not have the structure used: remainder {rem}")
    return chk, om, nu


@lru_cache(maxsize=None)
def heading_outputs(model: str) -> tuple[tuple[sp.Expr, ...], int] | None:
    """``(g, k)``: ``w_i - w_L = g^T x2_i`` exactly (g in the pair gain symbols) and ``e_th,i = x2_i[k]``.

    Derived from the velocity recursion (15)/(24); None when ``w_i - w_L`` is not linear in x2_i
    or e_th is not a component of x2 (the envelope then uses the heading certificate alone).
    """
    stack = Stack([0, 1], model, dth={1: sp.Integer(0), 2: sp.Integer(0)})
    r, lead = robot(2), robot(1)
    x2 = list(stack.x2(2))
    dw = stack.velocity_definition(2)[r.w] - lead.w
    g = [sp.diff(dw, s) for s in x2]
    if r.e_th not in x2 or any(x.free_symbols - set(r.gains.values()) for x in g) \
            or sp.simplify(dw - sum(a * s for a, s in zip(g, x2))) != 0:
        return None
    ren = {r.gains[k]: PAIR.gains[k] for k in PAIR.gains}
    return tuple(x.xreplace(ren) for x in g), x2.index(r.e_th)


@lru_cache(maxsize=None)
def velocity_gradient(model: str) -> tuple[sp.Expr, ...] | None:
    """``n`` with ``v_i - v_L = n^T x1_i`` exactly (in the pair gain symbols), from (15)/(24); None if not linear."""
    stack = Stack([0, 1], model, dth={1: sp.Integer(0), 2: sp.Integer(0)})
    r, lead = robot(2), robot(1)
    x1 = list(stack.x1(2))
    dv = stack.velocity_definition(2)[r.v] - lead.v
    n = [sp.diff(dv, s) for s in x1]
    if any(x.free_symbols - set(r.gains.values()) for x in n) or sp.simplify(dv - sum(a * s for a, s in zip(n, x1))) != 0:
        return None
    ren = {r.gains[k]: PAIR.gains[k] for k in PAIR.gains}
    return tuple(x.xreplace(ren) for x in n)


@lru_cache(maxsize=256)
def _dual_norm(nodes: tuple, n: tuple) -> flint.arb | None:
    """``max_k sqrt(n^T P_k^{-1} n)`` over the nodes (exact rationals); ``|n^T z| <= that * |z|_{P(t)}``.

    A convex combination of nodes has ``P^{-1} <= sum theta_k P_k^{-1}`` (the inverse is operator
    convex), so the node maximum bounds every ``P(t)`` of a node-based route.  None without nodes.
    """
    if not nodes:
        return None
    nq = flint.fmpq_mat([[parse_q(x)] for x in n])
    best = flint.fmpq(0)
    for node in nodes:
        Pq = flint.fmpq_mat(qmat(node))
        best = max(best, (nq.transpose() * Pq.inv() * nq)[0, 0])
    return flint.arb(best).sqrt()


@lru_cache(maxsize=64)
def _heading_transients(F: tuple, gw: tuple, k: int, Tq: flint.fmpq, N: int) -> tuple[tuple, tuple]:
    """Per grid step, balls above ``sup_step |gw^T e^{F s}|`` and ``sup_step |e_k^T e^{F s}|`` (x2' = F x2 exactly)."""
    Fm = flint.arb_mat([[flint.arb(x) for x in row] for row in qmat(F)])
    g = [flint.arb(x) for x in gw]
    n = len(g)
    sub = HEADING_SUBSTEPS
    # e^{F s} on [s_j, s_j + h] is e^{F s_j} e^{F u}, u in one of `sub` short balls of [0, h]
    parts = [(Fm * flint.arb(Tq * a / (N * sub)).union(flint.arb(Tq * (a + 1) / (N * sub)))).exp() for a in range(sub)]

    def norm_up(row: list) -> flint.arb:
        return flint.arb(sum((flint.arb(x.abs_upper()) ** 2 for x in row), flint.arb(0)).abs_upper()).sqrt()

    w_out, th_out = [], []
    for j in range(N):
        base = (Fm * flint.arb(Tq * j / N)).exp()
        wj, tj = flint.arb(0), flint.arb(0)
        for D in parts:
            E = base * D
            wj = wj.max(norm_up([sum((g[a] * E[a, b] for a in range(n)), flint.arb(0)) for b in range(n)]))
            tj = tj.max(norm_up([E[k, b] for b in range(n)]))
        w_out.append(wj)
        th_out.append(tj)
    return tuple(w_out), tuple(th_out)


@dataclass(frozen=True)
class EnvelopeBound:
    """Robot i's envelope: exact rate, upper bounds (floats, inf on overflow) of K, log10 K, M_i; the switch time."""

    robot: int
    closed_loop_rate: str
    overshoot: float
    log10_overshoot: float
    x1_sup: float
    switch_time: float
    log_norm: float

    @property
    def rate_float(self) -> float:
        return float(Fraction(self.closed_loop_rate))


def _upper(x: flint.arb) -> float:
    """An upper bound of x as a float (inf when it overflows); :func:`~formation_verify.arith.float_upper`."""
    return float_upper(x)


def envelope_rate(l1: Any, l2: Any) -> flint.fmpq:
    """The envelope's closed-loop rate ``min(l1, l2, f max(l1, l2))`` of one robot (exact)."""
    l1, l2 = arb_q(l1), arb_q(l2)
    return min(l1, l2, _FRACTION * max(l1, l2))


def arb_q(x: Any) -> flint.fmpq:
    """Rational text or fmpq as fmpq."""
    return x if isinstance(x, flint.fmpq) else parse_q(x)


def _eig_bounds(P: list) -> tuple[flint.fmpq, flint.fmpq] | None:
    """Rational ``0 < lo <= hi`` with ``lo I <= P <= hi I``, checked exactly (None if P is not positive definite)."""
    ev = np.linalg.eigvalsh(np.array([[float(x) for x in row] for row in P]))
    if ev[0] <= 0:
        return None
    lo = flint.fmpq(int(ev[0] * (1 - 1e-9) * 2**40), 2**40)
    hi = flint.fmpq(int(ev[-1] * (1 + 1e-9) * 2**40) + 1, 2**40)
    n = len(P)
    eye = [[flint.fmpq(int(i == j)) for j in range(n)] for i in range(n)]
    if lo <= 0 or not (principal_minors_nonneg(qlin((1, P), (-lo, eye)))
                       and principal_minors_nonneg(qlin((hi, eye), (-1, P)))):
        return None
    return lo, hi


@lru_cache(maxsize=256)
def nonexpansive_metric(A0: tuple, A1: tuple) -> tuple[tuple, flint.fmpq, flint.fmpq] | None:
    """An exact ``P0 > 0`` with ``P0 A1 + A1^T P0 = 0`` and ``P0 A0 + A0^T P0 <= 0``, and its eigenvalue bounds.

    Derived, not typed: the symmetric P with ``P A1`` skew and ``P A0 + A0^T P`` diagonal, its free
    parameters set to 1, then every property checked exactly (None when one fails).  For (20) this
    is ``I``, for (32) ``diag(c3, 1, c3)``: the w-rotation is non-expansive in that metric.
    """
    a0, a1 = sp.Matrix(A0).applyfunc(sp.Rational), sp.Matrix(A1).applyfunc(sp.Rational)
    n = a0.shape[0]
    syms = sp.symbols(f"p0:{n * (n + 1) // 2}")
    it = iter(syms)
    P = sp.zeros(n, n)
    for i in range(n):
        for j in range(i, n):
            P[i, j] = P[j, i] = next(it)
    S1, S0 = P * a1 + a1.T * P, P * a0 + a0.T * P
    eqs = [S1[i, j] for i in range(n) for j in range(i, n)] + [S0[i, j] for i in range(n) for j in range(i + 1, n)]
    sol = sp.solve(eqs, syms, dict=True)
    if not sol:
        return None
    Pv = P.xreplace(sol[0])
    Pv = Pv.xreplace({s: 1 for s in Pv.free_symbols})
    if any(not x.is_Rational for x in Pv):
        return None
    Pq = [[flint.fmpq(int(sp.Rational(Pv[i, j]).p), int(sp.Rational(Pv[i, j]).q)) for j in range(n)] for i in range(n)]
    A0q, A1q = qmat(A0), qmat(A1)
    skew = qlin((1, qmul(Pq, A1q)), (1, qmul(qT(A1q), Pq)))
    neg = qlin((-1, qmul(Pq, A0q)), (-1, qmul(qT(A0q), Pq)))
    if any(x != 0 for row in skew for x in row) or not principal_minors_nonneg(neg):
        return None
    eb = _eig_bounds(Pq)
    if eb is None:
        return None
    return tuple(tuple(r) for r in Pq), eb[0], eb[1]


@lru_cache(maxsize=256)
def _log_norm(nodes: tuple, A1: tuple, pmin: str, pmax: str) -> flint.fmpq | flint.arb:
    """Exact rational m with ``-2 m P_k <= P_k A1 + A1^T P_k <= 2 m P_k`` at every node (see :func:`log_norm_bound`)."""
    A1q = qmat(A1)
    fallback = (arb_of(pmax) / arb_of(pmin)).sqrt() * flint.arb(sum(x * x for row in A1q for x in row)).sqrt()
    if not nodes:
        return fallback
    best = 0.0
    mats = []
    for node in nodes:
        Pq = qmat(node)
        S = qlin((1, qmul(Pq, A1q)), (1, qmul(qT(A1q), Pq)))
        mats.append((Pq, S))
        Pf = np.array([[float(x) for x in r] for r in Pq])
        Sf = np.array([[float(x) for x in r] for r in S])
        Lc = np.linalg.cholesky(Pf)
        Li = np.linalg.inv(Lc)
        best = max(best, float(np.abs(np.linalg.eigvalsh(Li @ Sf @ Li.T)).max()) / 2)
    m = flint.fmpq(int(best * (1 + 1e-7) * 2**40) + 1, 2**40)
    for Pq, S in mats:
        if not (principal_minors_nonneg(qlin((2 * m, Pq), (-1, S))) and principal_minors_nonneg(qlin((2 * m, Pq), (1, S)))):
            return fallback
    return m


def log_norm_bound(cert: LyapunovCertificate) -> flint.arb:
    """``m`` with ``|z^T P(t) A1 z| <= m z^T P(t) z`` for all t: the rate loss per unit of ``|w - w0|``.

    Checked exactly at every node P_k (a convex combination of nodes then satisfies it too: both
    sides are linear in P); a certificate without nodes in that sense (route (d), :func:`~formation_verify.certification.routes.hull_nodes`) gets ``sqrt(pmax/pmin) |A1|_F``
    (``|z^T P A1 z| <= |z|_P sqrt(pmax) |A1 z|``).
    """
    return arb_of(_log_norm(hull_nodes(cert), tuple(cert.A1), cert.pmin, cert.pmax))


@dataclass
class _Run:
    """One robot's comparison bound (internal): K pieces, per-step sup of |y|, tail sup of |y|, M."""

    K: flint.arb
    Ka: flint.arb
    Kb: flint.arb
    ysup: list
    ytail: flint.arb
    M: flint.arb
    switch: int


@dataclass(frozen=True)
class _Steps:
    """Robot i's per-step data shared by every switch candidate of :func:`_run` (internal).

    ``ea[k] = e^{a_k h}`` and ``g[k] = int_0^h e^{a_k u} du`` with ``a_k = m d_k - l1`` (the P
    metric's growth on step k), ``bP[k]``/``b0[k]`` the input term ``sqrt(mmax) (bv0 + up_k) hth_k``
    in the P / P0 metric, ``wexp[k] = e^{lam s_{k+1}}``.  Computed once per robot: they do not
    depend on the switch step, and the exponentials are most of the cost at 10^4 robots.
    """

    ea: list
    g: list
    bP: list
    b0: list | None
    wexp: list


def _steps(*, N: int, h: flint.arb, d: list, hth: list, upstream: list, bv0: flint.arb, l1: flint.arb,
           m: flint.arb, P: tuple, P0: tuple | None, wexp: list) -> _Steps:
    """The switch-independent per-step balls of :func:`_run` (same operations, same order)."""
    ea, g = [], []
    sP = P[1].sqrt()
    s0 = None if P0 is None else P0[1].sqrt()
    bP, b0 = [], None if P0 is None else []
    for k in range(N):
        a = m * d[k] - l1
        e = (a * h).exp()
        ea.append(e)
        # int_0^h e^{a u} du = (e^{a h} - 1)/a; when the ball a may contain 0, h e^{|a| h} is above it
        g.append((e - 1) / a if (a > 0 or a < 0) else h * (abs(a) * h).exp())
        u = bv0 + upstream[k]
        bP.append(sP * u * hth[k])
        if b0 is not None:
            b0.append(s0 * u * hth[k])
    return _Steps(ea, g, bP, b0, wexp)


def _run(k0: int, *, N: int, h: flint.arb, st: _Steps, up_tail: flint.arb, bv0: flint.arb, rho: flint.arb,
         lam: flint.arb, l1: flint.arb, l2: flint.arb, k2: flint.arb, m: flint.arb, ny: tuple, P: tuple, P0: tuple | None,
         dint: flint.arb, gap: flint.arb, T: flint.arb) -> _Run:
    """The comparison bound of the module docstring with the switch at step ``k0`` (P0 metric before it).

    ``ny = (ny_P, ny_P0)``: ``|y_i| <= ny |z|_M`` in the metric in use; ``st``: :func:`_steps`.
    """
    pmin, pmax = P
    in0 = P0 is not None and k0 > 0
    mmin, mmax = P0 if in0 else P
    al, be = mmax.sqrt(), flint.arb(0)
    smin = mmin.sqrt()
    Ka, Kb, M = al / smin, flint.arb(0), rho * al / smin
    ysup = []
    ea, g, bP, b0, wexp = st.ea, st.g, st.bP, st.b0, st.wexp
    for k in range(N):
        if in0 and k >= k0:
            f = (pmax / P0[0]).sqrt()
            al, be, in0 = al * f, be * f, False
            mmin, mmax = P
            smin = mmin.sqrt()
        if in0:
            # the P0 metric is non-expansive for the nominal part: a = 0 on these steps
            al1, be1 = al, be + b0[k] * h
        else:
            al1, be1 = ea[k] * al, ea[k] * be + bP[k] * g[k]
        amax, bmax = al.max(al1), be.max(be1)  # _max, inlined: this loop runs 10^6 times at 10^4 robots
        w = wexp[k] / smin
        Ka, Kb = Ka.max(w * amax), Kb.max(w * bmax)
        norm = (amax * amax + bmax * bmax).sqrt()
        M = M.max(rho * norm / smin)
        ysup.append((ny[1] if in0 else ny[0]) * rho * norm)
        al, be = al1, be1
    M0 = None
    if in0:
        # still in P0 at T: P0 is non-expansive for every w, so for s >= T its bound only adds the forcing,
        # q(s) <= q(T) + sqrt(p0max) (bv0 + up_tail) k2 e^{-l2 T} / l2 |x2_i(0)|: a tail for M without the
        # conversion to P (K still needs the decay, below)
        F0 = P0[1].sqrt() * (bv0 + up_tail) * k2 * (-l2 * T).exp() / l2
        M0 = _max(M, rho * (al * al + (be + F0) * (be + F0)).sqrt() / P0[0].sqrt())
        f = (pmax / P0[0]).sqrt()
        al, be = al * f, be * f
    smin = pmin.sqrt()
    E = (m * dint).exp()
    eT = (lam * T).exp()
    Ga = E * eT * al
    forcing = pmax.sqrt() * (bv0 + up_tail) * k2 * (-(l2 - lam) * T).exp()
    Gb = E * (eT * be + forcing / gap)
    if l1 > lam:
        # w' <= -(l1 - lam) w + forcing: w never rises above the larger of w(T) and forcing / (l1 - lam)
        Gb = min(Gb, E * (eT * be).max(forcing / (l1 - lam)), key=_up)
    Ka, Kb = _max(Ka, Ga / smin), _max(Kb, Gb / smin)
    tail = (Ga * Ga + Gb * Gb).sqrt() / eT
    M = _max(M, rho * tail / smin)
    if M0 is not None:
        M = min(M, M0, key=_up)
    s = Ka * Ka + Kb * Kb + k2 * k2
    det = Ka * k2
    K = ((s + (s * s - 4 * det * det).sqrt()) / 2).sqrt()
    return _Run(K, Ka, Kb, ysup, ny[0] * rho * tail, M, k0)


def _up(x: flint.arb) -> float:
    """Selection key: (about) the upper end of a ball; deterministic, used only to choose between sound bounds."""
    return float(x.mid()) + float(x.rad()) if x.is_finite() else math.inf


def _max(a: flint.arb, b: flint.arb) -> flint.arb:
    """A ball containing max(a, b) of every pair of points of the two balls."""
    return a.max(b)


def compose_envelopes(leaders: tuple[int, ...], order: tuple[int, ...], nominal: Mapping[int, LyapunovCertificate],
                      heading: Mapping[int, LyapunovCertificate], om: Mapping[int, Any], nu: Mapping[int, Any],
                      bv0: Any, rho: Any, outputs: Mapping[int, tuple] | None = None,
                      ygrad: Mapping[int, tuple] | None = None) -> tuple[EnvelopeBound, ...]:
    """The per-robot envelope of the module docstring, in ball arithmetic (upper bounds).

    ``om[i]``, ``nu[i]`` are rational upper bounds of the recursion gradients; ``bv0`` of
    sup|v_0|; ``rho`` the ball radius; ``outputs[i] = (g, k)`` robot i's :func:`heading_outputs`
    with rational g (optional: with it, a heading subsystem without w dependence is used through
    its exact transition ``e^{F s}``); ``ygrad[i]`` robot i's :func:`velocity_gradient` (rational;
    optional: ``|y_i| <= |n|_{M^{-1}} |z|_M`` instead of ``nu |z|``).  Returns one bound per robot.  Memoized on
    the (frozen) inputs: ``check`` re-reads files whose Lyapunov data are the same.
    """
    key = lambda m: tuple(sorted((int(k), v) for k, v in m.items()))  # noqa: E731
    txt = lambda m: tuple(sorted((int(k), q_str(arb_q(v))) for k, v in m.items()))  # noqa: E731
    outs = () if outputs is None else tuple(sorted((int(i), (tuple(q_str(arb_q(x)) for x in g), int(k)))
                                                   for i, (g, k) in outputs.items()))
    yg = () if ygrad is None else tuple(sorted((int(i), tuple(q_str(arb_q(x)) for x in g)) for i, g in ygrad.items()))
    return _compose(tuple(leaders), tuple(order), key(nominal), key(heading), txt(om), txt(nu), q_str(arb_q(bv0)),
                    q_str(arb_q(rho)), outs, yg)


@lru_cache(maxsize=64)
def _compose(leaders: tuple[int, ...], order: tuple[int, ...], nominal_items: tuple, heading_items: tuple,
             om_items: tuple, nu_items: tuple, bv0: str, rho: str, outs: tuple = (),
             yg: tuple = ()) -> tuple[EnvelopeBound, ...]:
    nominal, heading, om, nu, outputs, ygrad = (dict(nominal_items), dict(heading_items), dict(om_items),
                                                dict(nu_items), dict(outs), dict(yg))
    rho_a, bv0_a = arb_of(rho), arb_of(bv0)
    large = len(order) > ENVELOPE_FULL_UP_TO
    N = ENVELOPE_STEPS_LARGE if large else ENVELOPE_STEPS
    switches = ENVELOPE_SWITCH_STEPS_LARGE if large else ENVELOPE_SWITCH_STEPS
    l2min = min(parse_q(heading[i].rate) for i in order)
    Tq = flint.fmpq(ENVELOPE_HORIZON) / l2min
    T = flint.arb(Tq)
    h = flint.arb(Tq / N)
    s_arb = [flint.arb(Tq * k / N) for k in range(N + 1)]
    decay: dict = {}
    growth: dict = {}  # lam -> [e^{lam s_{k+1}}]: shared by robots with equal rates

    def eL(l2q: flint.fmpq) -> list:
        if l2q not in decay:
            decay[l2q] = [(-flint.arb(l2q) * s).exp() for s in s_arb[:N]]
        return decay[l2q]

    zero = [flint.arb(0)] * N
    d: dict[int, list] = {0: zero}
    dint: dict[int, flint.arb] = {0: flint.arb(0)}
    ysum: dict[int, list] = {0: zero}
    ytail: dict[int, flint.arb] = {0: flint.arb(0)}
    out: dict[int, EnvelopeBound] = {}
    for i in order:
        L = leaders[i - 1]
        nc, hc = nominal[i], heading[i]
        l1q, l2q = parse_q(nc.rate), parse_q(hc.rate)
        l1, l2 = flint.arb(l1q), flint.arb(l2q)
        k2 = (arb_of(hc.pmax) / arb_of(hc.pmin)).sqrt()
        c = arb_of(om[i]) * k2 * rho_a
        # heading transients: the certificate's k2 e^{-l2 s}, or (x2' = F x2 exactly) e^{F s} on every step
        dw = [c * e for e in eL(l2q)]
        hth = [k2 * e for e in eL(l2q)]
        if i in outputs and all(x == "0" for row in hc.A1 for x in row):
            g, kth = outputs[i]
            ew, eth = _heading_transients(tuple(hc.A0), g, kth, Tq, N)
            dw = [min(a, rho_a * b, key=_up) for a, b in zip(dw, ew)]
            hth = [min(a, b, key=_up) for a, b in zip(hth, eth)]
        d[i] = [x + y for x, y in zip(d[L], dw)]
        dint[i] = dint[L] + c * (-l2 * T).exp() / l2
        lamq = envelope_rate(l1q, l2q)
        lam = flint.arb(lamq)
        gap = flint.arb(max(l1q, l2q) - lamq)
        P = (arb_of(nc.pmin), arb_of(nc.pmax))
        p0 = nonexpansive_metric(tuple(nc.A0), tuple(nc.A1))
        P0 = None if p0 is None else (flint.arb(p0[1]), flint.arb(p0[2]))
        m = log_norm_bound(nc)
        nu_a = arb_of(nu[i])
        ny_P, ny_0 = nu_a / P[0].sqrt(), None if P0 is None else nu_a / P0[0].sqrt()
        if i in ygrad:
            dn = _dual_norm(hull_nodes(nc), ygrad[i])
            ny_P = ny_P if dn is None else min(ny_P, dn, key=_up)
            if P0 is not None:
                ny_0 = min(ny_0, _dual_norm((tuple(tuple(q_str(x) for x in r) for r in p0[0]),), ygrad[i]), key=_up)
        if lamq not in growth:
            growth[lamq] = [(lam * s_arb[k + 1]).exp() for k in range(N)]
        st = _steps(N=N, h=h, d=d[i], hth=hth, upstream=ysum[L], bv0=bv0_a, l1=l1, m=m, P=P, P0=P0,
                    wexp=growth[lamq])
        common = dict(N=N, h=h, st=st, up_tail=ytail[L], bv0=bv0_a, rho=rho_a, lam=lam, l1=l1, l2=l2, k2=k2, m=m,
                      ny=(ny_P, ny_0), P=P, P0=P0, dint=dint[i], gap=gap, T=T)
        runs = [_run(k0, **common) for k0 in (tuple(k for k in switches if k < N) + (N,) if P0 is not None else (0,))]
        best = min(runs, key=lambda r: _up(r.K))
        # every run bounds the same trajectories: the pointwise least bound is a bound (sup over steps)
        ysup = [min((r.ysup[k] for r in runs), key=_up) for k in range(N)]
        ysum[i] = [x + y for x, y in zip(ysum[L], ysup)]
        ytail[i] = ytail[L] + min((r.ytail for r in runs), key=_up)
        K = best.K
        M = min((r.M for r in runs), key=_up)
        logK = K.log() / flint.arb(10).log() if K.is_finite() and _up(K) > 0 else flint.arb(math.inf)
        out[i] = EnvelopeBound(i, q_str(lamq), _upper(K), _upper(logK), _upper(M),
                               float(Tq * best.switch / N), _upper(m))
    return tuple(out[i] for i in sorted(out))
