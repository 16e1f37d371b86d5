"""Exact re-checking of Lyapunov certificates: rationals (python-flint ``fmpq``) and balls (``arb``).

The solver's matrices are rounded to rationals (:func:`to_rational`, a dyadic grid of
2^-40) and every inequality is decided exactly:

* ``P_k > 0`` and ``p_min I <= P_k <= p_max I``: Sylvester leading minors, resp. all
  principal minors (a symmetric matrix is PSD iff all its principal minors are >= 0);
* each vertex LMI ``M <= 0``: all principal minors of ``-M`` are >= 0 (the matrices are
  1x1 .. 3x3, so there are at most 7 minors);
* the system matrices ``A(w) = A0 + w A1`` are regenerated from the sympy derivation
  (:func:`formation_verify.lmi.family`) and must equal the stored ones exactly;
* constant route: ``w_0`` equals the stored ``w`` (sympy, exact); polytopic route: the
  enclosure of ``w_0`` over ``t >= 0`` (sympy interval arithmetic) lies in ``[a, b]``;
  periodic route: ``w_0(t + T) - w_0(t)`` simplifies to 0, and on every closed segment
  ``[k T/N, (k+1) T/N]`` the ball-arithmetic enclosure of ``w_0`` (natural extension
  intersected with the mean-value form) lies in the stored ``[lo_k, hi_k]``; the step
  ``h = T/N`` (irrational for ``T = 2 pi``) is enclosed by rationals ``[h_lo, h_hi]``
  and the condition, multi-affine in ``(s, w, h)``, is checked at all 8 vertices;
* pe-bound route (d): no matrix at all -- the hypotheses (H1)-(H3) of :func:`pe_bound`
  are re-established (structure of A(w), the bounds (19) by enclosure, the PE window bound
  by :func:`formation_verify.pe.window_bound_holds`) and the explicit constants are
  recomputed in ball arithmetic; the stated rate and ``p_min, p_max`` must be implied.

No solver is involved; :func:`check_lyapunov` is the whole checker used by
``formation-verify check``.
"""
from __future__ import annotations

from fractions import Fraction
from itertools import combinations
from typing import Any, Callable, Sequence

import flint
import numpy as np
import sympy as sp

from formation_verify.claims import REFUTED, VERIFIED, Check
from formation_verify.expr import parse_constant, parse_expression

__all__ = [
    "GRID_BITS",
    "to_rational",
    "rational_down",
    "rational_up",
    "q_str",
    "parse_q",
    "arb_eval",
    "ball_bounds",
    "segment_enclosures",
    "principal_minors_nonneg",
    "leading_minors_pos",
    "check_lyapunov",
    "pe_bound",
    "PE_BOUND_FRACTION",
]

#: Rounding grid of the certificate matrices: multiples of 2^-GRID_BITS.
GRID_BITS = 40
_SCALE = 1 << GRID_BITS
_T = sp.Symbol("t", real=True)


# -- rationals ----------------------------------------------------------------------
def to_rational(x: float) -> flint.fmpq:
    """Nearest multiple of 2^-40 (an exact rational)."""
    return flint.fmpq(int(round(float(x) * _SCALE)), _SCALE)


def rational_down(x: float, digits: int = 9) -> flint.fmpq:
    """A rational <= x with ``digits`` decimals (for rates and lower bounds)."""
    fr = Fraction(x) * 10**digits
    return flint.fmpq(int(fr.__floor__()), 10**digits)


def rational_up(x: float, digits: int = 9) -> flint.fmpq:
    """A rational >= x with ``digits`` decimals (for upper bounds)."""
    fr = Fraction(x) * 10**digits
    return flint.fmpq(int(fr.__ceil__()), 10**digits)


def q_str(q: Any) -> str:
    """Canonical text ``"p/q"`` or ``"p"`` of a rational."""
    q = q if isinstance(q, flint.fmpq) else flint.fmpq(*_pq(q))
    return str(q.p) if q.q == 1 else f"{q.p}/{q.q}"


def _pq(x: Any) -> tuple[int, int]:
    if isinstance(x, flint.fmpq):
        return int(x.p), int(x.q)
    if isinstance(x, sp.Rational):
        return int(x.p), int(x.q)
    fr = Fraction(x)
    return fr.numerator, fr.denominator


def parse_q(text: Any) -> flint.fmpq:
    """Read ``"p/q"``, ``"p"`` (or an int) as an exact rational; floats are rejected."""
    if isinstance(text, bool) or isinstance(text, float):
        raise ValueError(f"expected an exact rational string, got {text!r}")
    if isinstance(text, int):
        return flint.fmpq(text)
    if not isinstance(text, str):
        raise ValueError(f"expected a rational string, got {type(text).__name__}")
    fr = Fraction(text.strip())
    return flint.fmpq(fr.numerator, fr.denominator)


# -- ball arithmetic ------------------------------------------------------------------
def ball_bounds(x: flint.arb) -> tuple[flint.fmpq, flint.fmpq]:
    """Exact rational endpoints of an arb ball (its midpoint and radius are dyadic)."""
    if not x.is_finite():
        raise ValueError("the enclosure is not finite")
    m, e = x.mid().man_exp()
    r, f = x.rad().man_exp()
    mid = flint.fmpq(int(m)) * (flint.fmpq(2) ** int(e)) if m else flint.fmpq(0)
    rad = flint.fmpq(int(r)) * (flint.fmpq(2) ** int(f)) if r else flint.fmpq(0)
    return mid - rad, mid + rad


def _hull(lo: flint.fmpq, hi: flint.fmpq) -> flint.arb:
    a, b = flint.arb(lo), flint.arb(hi)
    return a.union(b)


_ARB_UNARY: dict[type, Callable[[flint.arb], flint.arb]] = {
    sp.sin: lambda x: x.sin(), sp.cos: lambda x: x.cos(), sp.tan: lambda x: x.tan(),
    sp.exp: lambda x: x.exp(), sp.log: lambda x: x.log(), sp.Abs: abs,
    sp.tanh: lambda x: x.tanh(), sp.sinh: lambda x: x.sinh(), sp.cosh: lambda x: x.cosh(),
    sp.atan: lambda x: x.atan(), sp.asin: lambda x: x.asin(), sp.acos: lambda x: x.acos(),
}


def arb_eval(expr: sp.Expr, t: flint.arb, symbol: sp.Symbol = _T) -> flint.arb:
    """Ball-arithmetic enclosure of ``expr`` for every value of ``symbol`` in the ball ``t``.

    Supports numbers, pi, E, +, *, powers (integer, 1/2, or general ``x**y = exp(y log x)``),
    the continuous functions of the reference whitelist, Min and Max.  Anything else
    (sign, floor: discontinuous) raises ``ValueError``.
    """
    e = sp.sympify(expr)
    if e == symbol:
        return t
    if e is sp.pi:
        return flint.arb.pi()
    if e is sp.E:
        return flint.arb(1).exp()
    if e.is_Rational:
        return flint.arb(flint.fmpq(int(e.p), int(e.q)))
    if e.is_Float:
        return flint.arb(flint.fmpq(*Fraction(float(e)).as_integer_ratio()))
    if e.is_Add:
        out = flint.arb(0)
        for a in e.args:
            out = out + arb_eval(a, t, symbol)
        return out
    if e.is_Mul:
        out = flint.arb(1)
        for a in e.args:
            out = out * arb_eval(a, t, symbol)
        return out
    if e.is_Pow:
        base = arb_eval(e.base, t, symbol)
        if e.exp.is_Integer:
            n = int(e.exp)
            return base ** n if n >= 0 else 1 / (base ** (-n))
        if e.exp == sp.Rational(1, 2):
            return base.sqrt()
        return (arb_eval(e.exp, t, symbol) * base.log()).exp()
    if type(e) in _ARB_UNARY and len(e.args) == 1:
        return _ARB_UNARY[type(e)](arb_eval(e.args[0], t, symbol))
    if isinstance(e, (sp.Min, sp.Max)):
        bounds = [ball_bounds(arb_eval(a, t, symbol)) for a in e.args]
        pick = min if isinstance(e, sp.Min) else max
        return _hull(pick(b[0] for b in bounds), pick(b[1] for b in bounds))
    raise ValueError(f"no ball-arithmetic enclosure for {type(e).__name__} ({e})")


def _segment(period: flint.arb, k: int, N: int) -> tuple[flint.arb, flint.arb]:
    a = period * k / N
    b = period * (k + 1) / N
    ball = a.union(b)
    return ball, ball.mid()


def segment_enclosures(w0: sp.Expr, period: sp.Expr, N: int) -> list[tuple[flint.fmpq, flint.fmpq]]:
    """Rational enclosures of ``w0`` on each closed segment ``[k T/N, (k+1) T/N]``, k < N.

    Natural ball extension intersected with the mean-value form
    ``w0(m) + w0'(segment) (segment - m)``; both contain the range, so does the
    intersection.  Endpoints are rounded outward to the 2^-40 grid.
    """
    T = arb_eval(period, flint.arb(0))
    dw = sp.diff(w0, _T)
    out = []
    for k in range(N):
        ball, mid = _segment(T, k, N)
        lo1, hi1 = ball_bounds(arb_eval(w0, ball))
        lo2, hi2 = ball_bounds(arb_eval(w0, mid) + arb_eval(dw, ball) * (ball - mid))
        lo, hi = max(lo1, lo2), min(hi1, hi2)
        out.append((_grid_down(lo), _grid_up(hi)))
    return out


def _grid_down(q: flint.fmpq) -> flint.fmpq:
    return flint.fmpq((q * _SCALE).floor(), _SCALE)


def _grid_up(q: flint.fmpq) -> flint.fmpq:
    return flint.fmpq((q * _SCALE).ceil(), _SCALE)


# -- exact definiteness -------------------------------------------------------------
def _det(M: Sequence[Sequence[flint.fmpq]], idx: Sequence[int]) -> flint.fmpq:
    k = len(idx)
    if k == 1:
        return M[idx[0]][idx[0]]
    if k == 2:
        a, b = idx
        return M[a][a] * M[b][b] - M[a][b] * M[b][a]
    return flint.fmpq_mat([[M[i][j] for j in idx] for i in idx]).det()


def principal_minors_nonneg(M: Sequence[Sequence[flint.fmpq]]) -> bool:
    """Exact: symmetric M is positive semidefinite (every principal minor >= 0)."""
    n = len(M)
    for size in range(1, n + 1):
        for idx in combinations(range(n), size):
            if _det(M, idx) < 0:
                return False
    return True


def leading_minors_pos(M: Sequence[Sequence[flint.fmpq]]) -> bool:
    """Exact: symmetric M is positive definite (Sylvester's criterion)."""
    return all(_det(M, tuple(range(k))) > 0 for k in range(1, len(M) + 1))


def _mat(rows: Sequence[Sequence[Any]]) -> list[list[flint.fmpq]]:
    return [[parse_q(x) for x in row] for row in rows]


def _mul(A, B):
    n, m, p = len(A), len(B), len(B[0])
    return [[sum((A[i][k] * B[k][j] for k in range(m)), flint.fmpq(0)) for j in range(p)] for i in range(n)]


def _lin(*terms):
    """sum of c * M for (c, M) in terms."""
    n = len(terms[0][1])
    return [[sum((c * M[i][j] for c, M in terms), flint.fmpq(0)) for j in range(n)] for i in range(n)]


def _T_(A):
    return [list(r) for r in zip(*A)]


def _sym(M) -> bool:
    return all(M[i][j] == M[j][i] for i in range(len(M)) for j in range(len(M)))


def _neg(M):
    return [[-x for x in r] for r in M]


def _eye(n, c=flint.fmpq(1)):
    return [[c if i == j else flint.fmpq(0) for j in range(n)] for i in range(n)]


# -- the checker ----------------------------------------------------------------------
def _fail(text: str) -> Check:
    return Check(REFUTED, text)


def check_lyapunov(cert: Any) -> Check:
    """Exactly re-check one :class:`~formation_verify.certificate.LyapunovCertificate`.

    Returns ``Check(verified)`` only if every inequality listed in the module
    docstring holds exactly; otherwise ``Check(refuted)`` naming the first failure.
    """
    from formation_verify.lmi import family  # the derivation regenerates A(w)

    try:
        fam = family(cert.model, cert.subsystem, {k: sp.Rational(v) for k, v in cert.gains.items()})
    except (KeyError, ValueError, TypeError) as err:
        return _fail(f"cannot regenerate the system matrices: {err}")
    A0, A1 = _mat(cert.A0), _mat(cert.A1)
    want0 = [[flint.fmpq(*_pq(sp.Rational(x))) for x in row] for row in fam.A0.tolist()]
    want1 = [[flint.fmpq(*_pq(sp.Rational(x))) for x in row] for row in fam.A1.tolist()]
    if A0 != want0 or A1 != want1:
        return _fail(f"stored A(w) differs from the derivation {fam.equation} with these gains")
    n = len(A0)
    lam, pmin, pmax = parse_q(cert.rate), parse_q(cert.pmin), parse_q(cert.pmax)
    if lam <= 0:
        return _fail(f"rate {cert.rate} is not positive")
    if pmin <= 0 or pmax < pmin:
        return _fail("p_min must be positive and p_max >= p_min")
    if cert.route == "pe-bound":
        return _check_pe_bound(cert, fam, A0, A1, lam, pmin, pmax)
    nodes = [_mat(P) for P in cert.nodes]
    if not nodes or any(len(P) != n or any(len(r) != n for r in P) for P in nodes):
        return _fail("node matrices have the wrong shape")
    for k, P in enumerate(nodes):
        if not _sym(P):
            return _fail(f"P_{k} is not symmetric")
        if not leading_minors_pos(P):
            return _fail(f"P_{k} is not positive definite")
        if not principal_minors_nonneg(_lin((1, P), (-pmin, _eye(n)))):
            return _fail(f"P_{k} - p_min I is not positive semidefinite")
        if not principal_minors_nonneg(_lin((-1, P), (pmax, _eye(n)))):
            return _fail(f"p_max I - P_{k} is not positive semidefinite")
    # the certificate is user input: its expressions go through the whitelist parser, never sympify
    w0 = parse_expression(str(cert.w0), key="certificate.w0")
    route = cert.route
    if route in ("scalar", "constant", "polytopic"):
        if len(nodes) != 1:
            return _fail(f"route {route} has exactly one P")
        lo, hi = (parse_q(x) for x in cert.interval)
        if fam.depends_on_w:
            if route == "polytopic":
                box = sp.sympify(w0).subs(_T, sp.AccumBounds(0, sp.oo))
                if w0.has(_T):
                    if not isinstance(box, sp.AccumBounds):
                        return _fail("no enclosure of w_0 over t >= 0")
                    bmin, bmax = box.min, box.max
                else:
                    bmin = bmax = w0
                if not (sp.Rational(q_str(lo)) <= bmin and bmax <= sp.Rational(q_str(hi))):
                    return _fail(f"w_0 in [{bmin}, {bmax}] is not inside [{q_str(lo)}, {q_str(hi)}]")
            else:
                if lo != hi or sp.simplify(w0 - sp.Rational(q_str(lo))) != 0:
                    return _fail(f"w_0 = {w0} is not the constant {q_str(lo)} of the certificate")
        P = nodes[0]
        for w in ((lo, hi) if fam.depends_on_w else (flint.fmpq(0),)):
            A = _lin((1, A0), (w, A1))
            M = _lin((1, _mul(_T_(A), P)), (1, _mul(P, A)), (2 * lam, P))
            if not principal_minors_nonneg(_neg(M)):
                return _fail(f"A(w)^T P + P A(w) + 2 lambda P <= 0 fails at w = {q_str(w)}")
        return Check(VERIFIED, f"{fam.equation}: V = x^T P x, V' <= -2*{q_str(lam)} V for route {route} "
                               f"(exact, {1 if not fam.depends_on_w else 2} vertex LMI)")
    if route != "periodic":
        return _fail(f"unknown route {route!r}")
    return _check_periodic(cert, fam, A0, A1, lam, nodes, w0)


def _check_periodic(cert, fam, A0, A1, lam, nodes, w0) -> Check:
    period = parse_constant(str(cert.period), key="certificate.period")
    if not period.is_positive:
        return _fail(f"period {period} is not positive")
    if sp.simplify(w0.subs(_T, _T + period) - w0) != 0:
        return _fail(f"w_0 = {w0} is not {period}-periodic")
    N = len(nodes)
    segs = [(parse_q(a), parse_q(b)) for a, b in cert.segments]
    if len(segs) != N:
        return _fail("one enclosure per segment is required")
    enc = segment_enclosures(w0, period, N) if fam.depends_on_w else [(flint.fmpq(0), flint.fmpq(0))] * N
    for k, ((lo, hi), (elo, ehi)) in enumerate(zip(segs, enc)):
        if not (lo <= elo and ehi <= hi):
            return _fail(f"segment {k}: enclosure [{q_str(elo)}, {q_str(ehi)}] of w_0 is not inside "
                         f"[{q_str(lo)}, {q_str(hi)}]")
    h_lo, h_hi = ball_bounds(arb_eval(period, flint.arb(0)) / N)
    if h_lo <= 0:
        return _fail("the step T/N is not enclosed away from 0")
    n = len(A0)
    # B(P) = A0^T P + P A0 + 2 lam P and C(P) = A1^T P + P A1 for every node, reused by two segments
    BC = []
    for P in nodes:
        B = _lin((1, _mul(_T_(A0), P)), (1, _mul(P, A0)), (2 * lam, P))
        C = _lin((1, _mul(_T_(A1), P)), (1, _mul(P, A1)))
        BC.append((B, C))
    for k in range(N):
        k1 = (k + 1) % N
        dP = _lin((1, nodes[k1]), (-1, nodes[k]))
        lo, hi = segs[k]
        for s in (k, k1):
            B, C = BC[s]
            for w in (lo, hi):
                body = _lin((1, B), (w, C))
                for h in (h_lo, h_hi):
                    M = [[dP[i][j] + h * body[i][j] for j in range(n)] for i in range(n)]
                    if not principal_minors_nonneg(_neg(M)):
                        return _fail(f"segment {k}: vertex LMI fails at s = {0 if s == k else 1}, "
                                     f"w = {q_str(w)}")
    return Check(VERIFIED, f"{fam.equation}: periodic piecewise-linear P(t) on {N} segments of T = {period}, "
                           f"V' <= -2*{q_str(lam)} V (exact, {8 * N} vertex LMIs, w_0 enclosures in ball arithmetic)")


def float_matrix(rows: Sequence[Sequence[Any]]) -> np.ndarray:
    """A stored rational matrix as floats (for reports and simulations)."""
    return np.array([[float(Fraction(str(x))) for x in r] for r in rows], dtype=float)


# -- route (d): the explicit decay bound from the PE constants and (19) ------------------
#: Fraction lambda' / lambda of the transition-matrix rate used for the converse Lyapunov function.
PE_BOUND_FRACTION = flint.fmpq(1, 2)


def pe_bound(c: Any, mu: Any, T: Any, bw: Any, bd: Any, delta: Any, a: Any,
             fraction: Any = PE_BOUND_FRACTION) -> dict[str, flint.arb]:
    """Route (d), "pe-bound": an explicit, conservative decay rate of ``x' = [[-c, w(t)], [-w(t), 0]] x``.

    This is the structure of Theorem 2.1 of the paper (Narendra & Annaswamy, *Stable
    Adaptive Systems*, 1989, the PE/uniform-complete-observability argument; see also
    A. Loria, E. Panteley, "Uniform exponential stability of linear time-varying systems:
    revisited", Systems & Control Letters 47 (2002) 13-24) with ``A = -c``, ``P = 1``,
    ``B = C^T = w`` and ``Q = 2c > 0``.  The published constants could not be transcribed
    from a source available here, so the bound is *derived below in full* in that style
    (UCO of the pair (A(t), [1 0]) from PE, then decay of V over each window) and every
    constant is computed from this proof, not from a citation.

    Hypotheses (each is checked before this is used, and again by :func:`check_lyapunov`):

    (H1) ``x = (e, y)``, ``e' = -c e + w y``, ``y' = -w e`` with ``c > 0`` -- the exact matrices
         ``A0 = [[-c, 0], [0, 0]]``, ``A1 = [[0, 1], [-1, 0]]`` of (20) (the kinematic model;
         for (32) no P with ``P B = C^T`` gives ``Q > 0``, so this route refuses it);
    (H2) (19): ``|w(t)| <= bw``, ``|w'(t)| <= bd`` for all t >= 0 (w absolutely continuous);
    (H3) (11): ``int_tau^{tau+T} w^2 >= mu > 0`` for *every* tau >= 0.

    Proof.  ``V = |x|^2 / 2`` has ``V' = -c e^2``, so ``|x|`` is non-increasing.  Fix t, scale
    ``|x(t)| = 1`` (linearity), let ``delta > 0``, ``T' = T + 2 delta`` and
    ``eps = int_t^{t+T'} e^2``.

    1. For ``s in [t, t+T']``: ``|y(s) - y(t)| <= int_t^s |w||e| <= bw sqrt((s-t) eps)`` (Cauchy-Schwarz).
    2. There are ``s1 in [t, t+delta]``, ``s2 in [t+T+delta, t+T']`` with ``e(s_i)^2 <= eps/delta``
       (mean value), and ``[s1, s2]`` contains ``[t+delta, t+delta+T]``, so
       ``int_{s1}^{s2} w^2 >= mu`` by (H3).
    3. ``d/ds (e w) = -c w e + w^2 y + w' e``.  Integrating over ``[s1, s2]`` and writing
       ``y = y(t) + (y - y(t))``:
       ``|y(t)| mu <= |[e w]_{s1}^{s2}| + int |c w - w'| |e| + int w^2 |y - y(t)|
       <= sqrt(eps) G``, ``G = 2 bw / sqrt(delta) + (c bw + bd) sqrt(T') + (2/3) bw^3 T'^(3/2)``
       (step 1 for the last term: ``int_0^{T'} w^2 bw sqrt(u eps) du <= bw^3 sqrt(eps) (2/3) T'^(3/2)``).
       Hence ``eps >= mu^2 y(t)^2 / G^2``.
    4. ``|e'| <= c|e| + |w||y| <= L |x| <= L``, ``L = sqrt(c^2 + bw^2)``, so
       ``|e(s)| >= |e(t)| - L (s - t)`` and ``eps >= phi(|e(t)|)``,
       ``phi(a) = int_0^tau (a - L u)^2 du = (a^3 - (a - L tau)^3) / (3L)`` for any
       ``tau <= min(T', a/L)``; phi is increasing in a.
    5. For any fixed ``a in (0, 1)``: if ``|e(t)| >= a`` then ``eps >= phi(a)``, else
       ``y(t)^2 > 1 - a^2`` and ``eps >= mu^2 (1 - a^2) / G^2``.  So ``eps >= beta :=
       min(phi(a), mu^2 (1 - a^2) / G^2)`` for every unit ``x(t)``: the UCO constant.
    6. ``V(t+T') = V(t) - c eps <= (1 - 2 c beta) V(t)``; with ``q = sqrt(1 - 2 c beta)``,
       ``|x(t0 + j T')| <= q^j |x(t0)|`` and, ``|x|`` being non-increasing,
       ``|Phi(t, t0)| <= k e^{-lambda (t - t0)}`` with ``lambda = -ln(q) / T'``, ``k = 1/q``,
       uniformly in ``t0 >= 0``.
    7. Converse Lyapunov function (for the cascade envelope, which needs ``V' <= -2 l V``):
       ``P(t) = int_t^oo e^{2 lambda' (s-t)} Phi(s,t)^T Phi(s,t) ds``, ``lambda' = fraction * lambda``,
       is C^1 with ``P' + A^T P + P A + 2 lambda' P = -I``, so ``V = x^T P x`` has
       ``V' <= -2 lambda' V``; ``P <= k^2 / (2 (lambda - lambda')) I`` by step 6 and
       ``P >= 1/(2c) I`` because ``d/ds |x|^2 = -2 c e^2 >= -2 c |x|^2``.  []

    All quantities are returned as arb balls; callers use the *lower* endpoints of
    ``lambda, lambda_prime, pmin`` and the *upper* endpoints of ``k, pmax``.
    """
    A = lambda q: q if isinstance(q, flint.arb) else flint.arb(q if isinstance(q, flint.fmpq) else parse_q(q))  # noqa: E731
    c, mu, T, bw, bd, delta, a, fraction = (A(x) for x in (c, mu, T, bw, bd, delta, a, fraction))
    Tp = T + 2 * delta
    G = 2 * bw / delta.sqrt() + (c * bw + bd) * Tp.sqrt() + bw ** 3 * Tp * Tp.sqrt() * 2 / 3
    L = (c * c + bw * bw).sqrt()
    tau_lo = min(ball_bounds(Tp)[0], ball_bounds(a / L)[0])
    tau = flint.arb(tau_lo)
    phi = (a ** 3 - (a - L * tau) ** 3) / (3 * L)
    obs = mu * mu * (1 - a * a) / (G * G)
    beta = flint.arb(min(ball_bounds(phi)[0], ball_bounds(obs)[0]))
    q2 = 1 - 2 * c * beta
    if not (q2 > 0 and beta > 0):
        raise ValueError("pe-bound: the UCO constant is not in (0, 1/(2c)) -- hypotheses violated")
    lam = -q2.log() / (2 * Tp)
    k = 1 / q2.sqrt()
    lam_p = fraction * lam
    pmin = 1 / (2 * c)
    pmax = k * k / (2 * (lam - lam_p))
    return {"T_window": Tp, "G": G, "beta": beta, "lambda": lam, "k": k, "lambda_prime": lam_p,
            "pmin": pmin, "pmax": pmax}


def _check_pe_bound(cert, fam, A0, A1, lam, pmin, pmax) -> Check:
    """Re-check a route-(d) certificate: hypotheses (H1)-(H3) of :func:`pe_bound` and its constants."""
    from formation_verify.pe import sup_bound, window_bound_holds

    q = flint.fmpq
    n = len(A0)
    if fam.model != "kinematic" or fam.subsystem != "nominal" or n != 2:
        return _fail(f"route pe-bound applies only to the kinematic nominal subsystem (20), not {fam.equation}: "
                     "it needs the Theorem 2.1 structure with Q > 0, which (32) lacks")
    c = -A0[0][0]
    if not (c > 0 and A0[0][1] == 0 and A0[1][0] == 0 and A0[1][1] == 0
            and A1 == [[q(0), q(1)], [q(-1), q(0)]]):
        return _fail("(H1) fails: A(w) is not [[-c, w], [-w, 0]] with c > 0")
    data = cert.pe_bound or {}
    try:
        mu, bw, bd, delta, a, frac = (parse_q(data[k]) for k in ("mu", "bw", "bd", "delta", "a", "fraction"))
        T = parse_constant(str(data["T"]), key="certificate.pe_bound.T")
    except (KeyError, ValueError, TypeError) as err:
        return _fail(f"malformed pe_bound data: {err}")
    if not (delta > 0 and 0 < a < 1 and 0 < frac < 1 and mu > 0):
        return _fail("pe_bound parameters out of range (delta > 0, 0 < a < 1, 0 < fraction < 1, mu > 0)")
    w0 = parse_expression(str(cert.w0), key="certificate.w0")
    for label, expr, b in (("w0", w0, bw), ("w0'", sp.diff(w0, _T), bd)):
        chk, bound = sup_bound(expr, _T, label=label)
        if not chk.holds or ball_bounds(arb_eval(bound, flint.arb(0)))[1] > b:
            return _fail(f"(H2) fails: sup|{label}| <= {q_str(b)} is not established ({chk.evidence})")
    if not window_bound_holds(w0, _T, T, sp.Rational(q_str(mu))):
        return _fail(f"(H3) fails: int_t^(t+{T}) w0^2 >= {q_str(mu)} for all t >= 0 is not established")
    try:
        got = pe_bound(c, mu, arb_eval(T, flint.arb(0)), bw, bd, delta, a, frac)
    except ValueError as err:
        return _fail(str(err))
    # exact rational comparisons against the ball endpoints (arb(q) of a non-dyadic q is itself a ball)
    if not (lam <= ball_bounds(got["lambda_prime"])[0] and pmin <= ball_bounds(got["pmin"])[0]
            and pmax >= ball_bounds(got["pmax"])[1]):
        return _fail(f"stated rate/p_min/p_max are not implied by the pe-bound constants (recomputed rate "
                     f">= {float(ball_bounds(got['lambda_prime'])[0]):.6g})")
    return Check(VERIFIED, f"(20): route pe-bound (conservative): (H1) structure, (H2) sup|w0| <= {q_str(bw)}, "
                           f"sup|w0'| <= {q_str(bd)}, (H3) mu = {q_str(mu)} over T = {T}; "
                           f"rate {q_str(lam)} <= recomputed lambda' (exact/ball arithmetic)")
