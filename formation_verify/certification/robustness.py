"""Robustness to a bounded velocity disturbance: ultimate bounds of the nominal errors x1.

Set-up.  An additive disturbance ``delta(t)``, measurable with ``|delta(t)| <= d``, on robot q's
linear velocity (robot q moves by ``(v_q + delta) (cos th_q, sin th_q)``; its controller (15)/(26)
and the followers' controllers still use the commanded ``v_q``).  It enters q's error rows
through ``E_F`` and the rows of every direct follower of q through ``E_L(e_th)`` (both derived
from the error map (13)/(2): ``e = R(th_F) (p_L - p_F - d)``; :func:`disturbance_columns`).
The headings x2 are unaffected: (17b)/(30) do not contain the positions.

Soundness (every robot i, any initial condition).  Write robot i's x1 dynamics as
``x1' = A(w_0(t)) x1 + E_i(0) delta + rho_i(t)`` with ``A = A0 + w A1`` the nominal subsystem
(20)/(32), ``E_i`` the column above (``E_F`` for i = q, ``E_L`` for a follower of q, none
otherwise) and ``rho_i = g_i(t, x) + (E_i(e_ith) - E_i(0)) delta``.  By the envelope's structure
(:func:`~formation_verify.certification.envelope.interconnection_structure`)
``|g_i| <= |w_i - w_0| |x1_i| + |v_L| |e_ith|``, and ``|E_L(e) - E_L(0)| = 2 |sin(e/2)| <= |e|``
(``E_F`` does not depend on e_th).  The heading errors decay exponentially whatever delta
is (decoupled, (17b)/(30)), so ``w_i - w_0 -> 0`` exponentially; the comparison inequality of
the envelope with the extra input ``sqrt(p_max) |E_i| d`` keeps every x1_j (hence every v_L)
bounded, tree order.  So ``|rho_i(t)| <= c e^{-l2 t}`` and, with the transition matrix Phi of
``A(w_0(t))`` (``|Phi(t, s)| <= sqrt(kappa) e^{-l1 (t - s)}`` from the nominal certificate),
``limsup |x1_i(t)| <= limsup |int_0^t Phi(t, s) E_i(0) delta(s) ds|``: the nonlinear loop has
the ultimate bound of the linearized loop.  Robots that are neither q nor a follower of q have
``E_i = 0``: their ultimate bound is 0.  Two bounds of the linear term are used:

``"impulse-l1"`` (constant ``w_0``): ``A`` is constant and
``|int Phi E delta| = sup_{|u|=1} u^T int e^{A s} E delta(t - s) ds <= d J``,
``J = sup_{|u|=1} int_0^oo |u^T h(s)| ds``, ``h(s) = e^{A s} E``.  ``d J`` is the *exact* worst
case of the linearized loop (the bang-bang ``delta(t - s) = d sign(u^T h(s))`` attains it), and
also bounds ``sup_t |x1(t)|`` from ``x1(0) = 0``.  ``J`` is bounded rigorously (:func:`impulse_l1`):
grid ``s_k = k D`` (D a power of 2, ``k <= N``); ``h_k`` enclosed in ball arithmetic by
``h_{k+1} = e^{A D} h_k`` (the arb matrix exponential); on each step the interpolation error
of ``f = u^T h`` gives ``int_{s_k}^{s_k+1} |f| <= D (|f(s_k)| + |f(s_k+1)|) / 2 +
D^3 / 12 sup |f''|`` with ``|f''| <= |u| ||A||_F^2 e^{||A||_F D} |h_k|``; the tail
``int_{ND}^oo |f| <= sqrt(kappa) |h_N| / l1``.  The sup over u: ``F(u) = D sum_k w_k |u^T h_k|``
(the trapezoid weights: 1/2 at both ends) is a seminorm, and the unit vectors
``v_j = p_j / |p_j|``, ``p_j`` on the faces of the cube
``[-1, 1]^m`` on a grid of side ``2 / g``, satisfy: every unit u is within the chord
``ell = sqrt(m - 1) / g`` of some ``+-v_j`` (a point of the cube surface is within ``ell`` of a
grid point, and normalizing vectors of norm >= 1 does not increase distances), so
``conv{+-v_j}`` contains the ball of radius ``c = 1 - ell^2 / 2`` (its support function is at
least ``c`` in every direction), and ``sup_{|u|<=1} F(u) <= max_j F(v_j) / c`` (F is convex).
Altogether ``J <= (max_j F(v_j) + R) / c + sqrt(kappa) |h_N| / l1`` with the interpolation
remainder ``R = D^3 / 12 ||A||_F^2 e^{||A||_F D} sum_{k<N} |h_k|`` (``R |u|`` is a norm too).
The per-direction sums ``F(p_j)`` are evaluated in floats with the standard a-priori rounding
error bounds (:func:`_sum_abs_upper`), on float boxes around the balls ``h_k`` (exact
endpoints widened by one ulp); everything else is ball arithmetic at
:data:`~formation_verify.defaults.ROBUSTNESS_PRECISION` bits.

``"lyapunov"`` (any other ``w_0``, from the nominal certificate ``V = x^T P(t) x``): along the
linear term ``V' <= -2 l1 V + 2 sqrt(V) sqrt(E^T P(t) E) d`` (Cauchy-Schwarz in the P inner
product), so ``limsup sqrt(V) <= sqrt(max_t E^T P(t) E) d / l1`` and
``limsup |x1| <= sqrt(max_t E^T P(t) E / p_min) d / l1``.  For a route whose ``P(t)`` lies in the
convex hull of its stored nodes (``Route.hull_of_nodes``: scalar, constant, polytopic, periodic,
torus, converging) ``max_t E^T P(t) E = max_k E^T P_k E``; otherwise (route (d), no nodes; torus-step,
whose P(t) inside a cell is a transported node) ``p_max |E|^2``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from functools import lru_cache
from typing import Mapping, Sequence

import flint
import numpy as np
import sympy as sp

from formation_verify.arith import arb_eval, arb_of, ball_bounds, parse_q
from formation_verify.certification.certificate import LyapunovCertificate
from formation_verify.certification.family import family
from formation_verify.certification.routes import hull_nodes
from formation_verify.defaults import (ROBUSTNESS_DIRECTION_GRID, ROBUSTNESS_MAX_STEPS, ROBUSTNESS_PRECISION,
                                       ROBUSTNESS_STEP_SCALE, ROBUSTNESS_TAIL_FRACTION)
from formation_verify.expr import T as t, parse_constant
from formation_verify.symbolic.pair import frame_rotation
from formation_verify.symbolic.symbols import PAIR

__all__ = ["CHANNEL", "IMPULSE_L1", "LYAPUNOV", "UNAFFECTED", "RobustBound", "disturbance_columns",
           "disturbance_gains", "disturbance_column", "impulse_l1", "ultimate_bounds"]

#: The disturbance channel every certificate states (what ``robustness.robot`` and ``.bound`` mean).
CHANNEL = "additive disturbance delta, |delta(t)| <= bound, on the linear velocity v of robot `robot`"
#: Method names written per robot (``robustness.method``).
IMPULSE_L1, LYAPUNOV, UNAFFECTED = "impulse-l1", "lyapunov", "unaffected"


def _error_map_columns(sub_leader_heading) -> tuple[sp.Matrix, sp.Matrix]:
    xL, yL, thL, xF, yF, thF, dx, dy = sp.symbols("xL yL thL xF yF thF dx dy", real=True)
    e = frame_rotation(thF) * sp.Matrix([xL - xF - dx, yL - yF - dy, thL - thF])
    EF = e.jacobian([xF, yF]) * sp.Matrix([sp.cos(thF), sp.sin(thF)])
    EL = e.jacobian([xL, yL]) * sp.Matrix([sp.cos(thL), sp.sin(thL)])
    sub = {thL: sub_leader_heading(thF)}
    return sp.simplify(EF.subs(sub)), sp.simplify(EL.subs(sub))


@lru_cache(maxsize=None)
def disturbance_columns() -> tuple[tuple[sp.Expr, sp.Expr], tuple[sp.Expr, sp.Expr]]:
    """``E_F``, ``E_L(e_th)`` on ``(e_x, e_y)`` in the pair symbols, derived from (13)/(2)."""
    EF, EL = _error_map_columns(lambda thF: thF + PAIR.e_th + PAIR.dth)
    return (EF[0], EF[1]), (EL[0], EL[1])


@lru_cache(maxsize=None)
def _exact_gains(model: str) -> tuple[tuple[sp.Expr, ...], tuple[sp.Expr, ...]]:
    state = family(model, "nominal", {g: 1 for g in PAIR.gains}).state
    EF, EL = _error_map_columns(lambda thF: thF)
    cols = []
    for E in (EF, EL):
        place = {"ex": sp.nsimplify(E[0]), "ey": sp.nsimplify(E[1])}
        cols.append(tuple(place.get(s, sp.Integer(0)) for s in state))
    return cols[0], cols[1]


@lru_cache(maxsize=None)
def disturbance_gains(model: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Input columns (on x1) at ``e_th = 0`` of a velocity disturbance of the follower and of its leader.

    The columns live on ``(e_x, e_y)``; they are placed at those components of the model's
    nominal state x1 (read from the derived family), zero on the others.
    """
    EF, EL = _exact_gains(model)
    return tuple(float(c) for c in EF), tuple(float(c) for c in EL)


def disturbance_column(model: str, leaders: Sequence[int], q: int | None, i: int) -> tuple[sp.Expr, ...] | None:
    """Robot i's exact input column ``E_i(0)`` of a disturbance on robot q (None: not affected).

    ``E_F`` for ``i == q``, ``E_L`` for a direct follower of q (``leaders[i - 1] == q``).
    """
    if q is None:
        return None
    EF, EL = _exact_gains(model)
    return EF if i == q else (EL if leaders[i - 1] == q else None)


@dataclass(frozen=True)
class RobustBound:
    """Robot i's ultimate bound of ``|x1_i|`` (a float upper bound) and the method that gave it."""

    robot: int
    method: str
    bound: float


def _upper(x: flint.arb) -> float:
    """A float >= every point of the ball x."""
    hi = ball_bounds(x)[1]
    f = float(Fraction(int(hi.p), int(hi.q)))
    return f if Fraction(f) >= Fraction(int(hi.p), int(hi.q)) else math.nextafter(f, math.inf)


def _out(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Widen float results of correctly rounded IEEE operations by one ulp (then they enclose the exact value)."""
    return np.nextafter(lo, -np.inf), np.nextafter(hi, np.inf)


def _face_directions(m: int, g: int) -> tuple[np.ndarray, float]:
    """Grid points of the faces ``x_a = 1`` of ``[-1, 1]^m`` (exact dyadic floats) and ``c = 1 - (m-1)/(2 g^2)``."""
    ticks = -1.0 + 2.0 * np.arange(g + 1) / g  # g a power of 2: exact
    pts = []
    for a in range(m):
        grids = np.meshgrid(*([ticks] * (m - 1)), indexing="ij")
        rest = np.stack([x.ravel() for x in grids], axis=1) if m > 1 else np.zeros((1, 0))
        p = np.insert(rest, a, 1.0, axis=1)
        pts.append(p)
    return np.concatenate(pts), 1.0 - (m - 1) / (2.0 * g * g)


def _sum_abs_upper(P: np.ndarray, mid: np.ndarray, rad: np.ndarray) -> np.ndarray:
    """For each row p of P: a float upper bound of the trapezoid sum ``sum_k w_k |p . h_k|`` (``w = 1/2, 1, ..., 1,
    1/2``) over all ``|h_k - mid_k| <= rad_k``.

    Standard floating-point error bounds (Higham, *Accuracy and Stability of Numerical
    Algorithms*, (3.5) and (4.4); any summation order, with or without FMA): a computed dot
    product of length m is within ``gamma_m |p| . |mid_k|`` of the exact one, ``gamma_n = n u /
    (1 - n u)``, ``u = 2^-53``; so ``|p . h_k| <= |fl(p . mid_k)| + |p| . (gamma_m |mid_k| + rad_k)``,
    the last term computed in floats and doubled (its own relative rounding error is below
    ``gamma_{m+1} < 1``).  The sum of the N + 1 non-negative terms is at most
    ``fl(sum) (1 + 2 gamma_{N+1})``, rounded up by one ulp after the product.
    """
    u = 2.0 ** -53
    m, n = P.shape[1], mid.shape[0]
    gam = lambda k: k * u / (1 - k * u)  # noqa: E731
    dots = np.abs(P @ mid.T)
    err = 2.0 * (np.abs(P) @ (gam(m) * np.abs(mid) + rad).T)
    terms = dots + err
    terms[:, [0, -1]] *= 0.5  # the trapezoid weights 1/2 at both ends (exact in floats)
    total = np.sum(terms, axis=1)
    grow = 1.0 + 2.0 * gam(2 * (n + 1) + 2)  # the sums above, and the additions dots + err
    return np.nextafter(np.nextafter(total * grow, np.inf), np.inf)


class NoImpulseBound(ArithmeticError):
    """The float stage of :func:`impulse_l1` cannot bound the sums (overflow): use the Lyapunov bound."""


@lru_cache(maxsize=64)
def impulse_l1(A: tuple[tuple, ...], E: tuple, kappa: str, rate: str) -> tuple[float, float, int]:
    """A rigorous upper bound of ``J = sup_{|u|=1} int_0^oo |u^T e^{A s} E| ds`` (module docstring).

    ``A``, ``E``: exact entries (sympy numbers, or constant text read by the whitelist parser);
    ``kappa = p_max / p_min`` and ``rate = l1`` of an exactly checked Lyapunov certificate of
    ``x' = A x`` (they bound the tail).  Returns ``(J_upper, horizon, steps)``.
    """
    prec = flint.ctx.prec
    flint.ctx.prec = max(prec, ROBUSTNESS_PRECISION)  # the recursion h_{k+1} = e^{AD} h_k wraps at 53 bits
    try:
        return _impulse_l1(A, E, kappa, rate)
    finally:
        flint.ctx.prec = prec


def _impulse_l1(A: tuple[tuple, ...], E: tuple, kappa: str, rate: str) -> tuple[float, float, int]:
    m = len(E)
    exact = lambda v: v if isinstance(v, sp.Basic) else parse_constant(str(v), key="robustness")  # noqa: E731
    Aa = flint.arb_mat([[arb_eval(exact(a), flint.arb(0), t) for a in row] for row in A])
    Ea = flint.arb_mat([[arb_eval(exact(e), flint.arb(0), t)] for e in E])
    fro = sum((Aa[i, j] ** 2 for i in range(m) for j in range(m)), flint.arb(0)).sqrt()
    l1, kap = arb_of(parse_q(rate)), arb_of(parse_q(kappa))
    # step D = 2^-p with ||A||_F D <= ROBUSTNESS_STEP_SCALE (exact dyadic, so the horizon N D is exact)
    p = max(0, math.ceil(math.log2(max(_upper(fro), 1e-300) / ROBUSTNESS_STEP_SCALE)))
    D = flint.fmpq(1, 2 ** p)
    Phi = (Aa * flint.arb(D)).exp()
    norm = lambda v: sum((v[i, 0] ** 2 for i in range(m)), flint.arb(0)).sqrt()  # noqa: E731
    sq_kap = kap.sqrt()
    hs, h = [Ea], Ea
    total = norm(Ea)  # sum_{k<N} |h_k|, an enclosure
    est = 0.0         # float estimate of int |h| (only chooses where to stop)
    while True:
        h = Phi * h
        hs.append(h)
        nh = norm(h)
        est += float(nh.mid()) * float(D)
        tail = sq_kap * nh / l1
        if float(tail.mid()) <= ROBUSTNESS_TAIL_FRACTION * est / math.sqrt(m) or len(hs) > ROBUSTNESS_MAX_STEPS:
            break
        total += nh
    N = len(hs) - 1
    # float boxes around the balls: the exact endpoints, converted (faithfully) and widened by one ulp
    lo = np.array([[float(v[i, 0].lower()) for i in range(m)] for v in hs])
    hi = np.array([[float(v[i, 0].upper()) for i in range(m)] for v in hs])
    lo, hi = _out(lo, hi)
    with np.errstate(over="ignore", invalid="ignore"):  # a non-finite box or sum is detected below
        mid = 0.5 * lo + 0.5 * hi  # any float inside the box; the radius below is rounded up
        rad = np.nextafter(np.maximum(hi - mid, mid - lo), np.inf)
        P, c = _face_directions(m, ROBUSTNESS_DIRECTION_GRID)
        sums = _sum_abs_upper(P, mid, rad)
    if not np.all(np.isfinite(sums)):
        # overflowed float sums (e.g. c2 = 1/1000: a very slow, very long impulse response): no bound here;
        # the caller falls back to the Lyapunov-certificate bound, which is sound for every reference
        raise NoImpulseBound("impulse-response sums are not finite in floats")
    # max_j F(p_j) / |p_j| / D: |p_j|^2 = sum of squares of exact dyadic floats, computed exactly
    r2 = np.sum(P * P, axis=1)  # exact: at most m terms of a few bits each
    j = int(np.argmax(sums / np.sqrt(r2)))
    cands = np.flatnonzero(sums / np.sqrt(r2) >= (sums / np.sqrt(r2))[j] * (1 - 1e-6))
    if cands.size == 0:  # pragma: no cover - finite sums always have a maximum
        raise NoImpulseBound("no direction attains the maximum of the impulse-response sums")
    best = max(_upper(flint.arb(flint.fmpq(*Fraction(float(sums[k])).as_integer_ratio()))
                      / flint.arb(flint.fmpq(*Fraction(float(r2[k])).as_integer_ratio())).sqrt()) for k in cands)
    best = flint.arb(flint.fmpq(*Fraction(best).as_integer_ratio()))
    Da = flint.arb(D)
    remainder = Da ** 3 / 12 * fro ** 2 * (fro * Da).exp() * total
    c_lo = flint.arb(flint.fmpq(*Fraction(c).as_integer_ratio()))  # c = 1 - (m-1)/(2 g^2) is exact dyadic
    J = (Da * best + remainder) / c_lo + sq_kap * norm(hs[-1]) / l1
    if not J.is_finite():
        # the balls of a long, slowly decaying recursion outgrew every bound (dynamic c3 = 74/9, c4 = 1 of a
        # sweep: found by benchmarks/bench_sweep.py): no bound here, the caller uses the Lyapunov bound
        raise NoImpulseBound("the impulse-response enclosure is not finite")
    return _upper(J), float(N * D), N


def _lyapunov_constant(cert: LyapunovCertificate, E: tuple[sp.Expr, ...]) -> flint.arb:
    """``sqrt(max_t E^T P(t) E / p_min) / l1`` (module docstring, method ``"lyapunov"``)."""
    Eq = [flint.fmpq(int(sp.Rational(e).p), int(sp.Rational(e).q)) for e in E]
    pmin, pmax = parse_q(cert.pmin), parse_q(cert.pmax)
    nodes = hull_nodes(cert)
    if nodes:
        quad = max(sum((Eq[i] * parse_q(P[i][j]) * Eq[j] for i in range(len(Eq)) for j in range(len(Eq))),
                       flint.fmpq(0)) for P in nodes)
    else:
        quad = pmax * sum((e * e for e in Eq), flint.fmpq(0))
    return (arb_of(quad) / arb_of(pmin)).sqrt() / arb_of(parse_q(cert.rate))


def ultimate_bounds(model: str, leaders: Sequence[int], nominal: Mapping[int, LyapunovCertificate], q: int | None,
                    d: object, w0: sp.Expr) -> dict[int, RobustBound]:
    """Robot i -> ultimate bound of ``|x1_i|`` for ``|delta| <= d`` on robot q's velocity (module docstring).

    ``nominal[i]`` is robot i's exactly checked certificate of (20)/(32); ``w0`` the reference.
    Constant ``w0``: method ``"impulse-l1"`` (the exact linearized worst case, rigorously bounded
    above); otherwise ``"lyapunov"``.  Robots without a disturbance column: 0, ``"unaffected"``.
    """
    w0 = sp.sympify(w0)
    d = sp.Rational(str(d)) if not isinstance(d, sp.Basic) else d
    out: dict[int, RobustBound] = {}
    for i in sorted(nominal):
        E = disturbance_column(model, leaders, q, i)
        if E is None or d == 0:
            out[i] = RobustBound(i, UNAFFECTED, 0.0)
            continue
        cert = nominal[i]
        J = None
        if not w0.has(t):
            fam = family(model, "nominal", dict(cert.gains))
            A = fam.A0 + w0 * fam.A1
            try:
                J, _, _ = impulse_l1(tuple(tuple(A[r, c] for c in range(A.shape[1])) for r in range(A.shape[0])),
                                     tuple(E), _ratio(cert.pmax, cert.pmin), cert.rate)
            except NoImpulseBound:
                J = None
        if J is not None:
            bound = flint.arb(flint.fmpq(*Fraction(J).as_integer_ratio())) * arb_of(flint.fmpq(int(d.p), int(d.q)))
            out[i] = RobustBound(i, IMPULSE_L1, _upper(bound))
        else:
            bound = _lyapunov_constant(cert, E) * arb_of(flint.fmpq(int(d.p), int(d.q)))
            out[i] = RobustBound(i, LYAPUNOV, _upper(bound))
    return out


def _ratio(a: str, b: str) -> str:
    q = parse_q(a) / parse_q(b)
    return str(q.p) if q.q == 1 else f"{q.p}/{q.q}"
