"""Exact rationals (python-flint ``fmpq``) and ball arithmetic (``arb``): the leaf the checkers stand on.

Nothing here knows about robots, routes or certificates; it imports nothing from the package
except :mod:`formation_verify.errors`.

* rationals: :func:`to_rational` (nearest point of the grid ``2**-GRID_BITS``),
  :func:`rational_down` / :func:`rational_up` (decimal rounding in a known direction),
  :func:`grid_down` / :func:`grid_up`, :func:`q_str` / :func:`parse_q` (the text form
  ``"p/q"`` of certificate files; floats are rejected);
* balls: :func:`arb_eval` (enclosure of a sympy expression over a ball of ``t``),
  :func:`ball_bounds` (exact rational endpoints), :func:`float_upper` (a float above a ball, in
  time independent of its magnitude), :func:`floor_q` / :func:`ceil_q`, :func:`rational_upper`;
* exact definiteness of small symmetric rational matrices: :func:`principal_minors_nonneg`
  (PSD iff all principal minors are >= 0), :func:`leading_minors_pos` (Sylvester), and the
  few exact matrix operations the vertex LMIs need (:func:`qmat`, :func:`qmul`, :func:`qlin`, ...).
"""
from __future__ import annotations

import math
from fractions import Fraction
from itertools import combinations
from typing import Any, Callable, Sequence

import flint
import sympy as sp

__all__ = [
    "GRID_BITS", "GRID_SCALE", "to_rational", "rational_down", "rational_up", "grid_down", "grid_up",
    "q_str", "pq", "parse_q", "q_of", "arb_of", "ball_bounds", "float_upper", "hull", "arb_eval", "floor_q", "ceil_q",
    "rational_upper", "principal_minors_nonneg", "leading_minors_pos", "qmat", "qmul", "qlin", "qT", "qsym",
    "qneg", "qeye", "QMatrix",
]

#: Rounding grid of certificate matrices and enclosure endpoints: multiples of ``2**-GRID_BITS``.
GRID_BITS = 40
#: ``2**GRID_BITS``.
GRID_SCALE = 1 << GRID_BITS
_T = sp.Symbol("t", real=True)  # the time variable of every reference (== formation_verify.expr.T)

#: A small exact matrix: a list of rows of rationals.
QMatrix = list


# -- rationals ----------------------------------------------------------------------
def to_rational(x: float) -> flint.fmpq:
    """Nearest multiple of ``2**-GRID_BITS`` (an exact rational)."""
    return flint.fmpq(int(round(float(x) * GRID_SCALE)), GRID_SCALE)


def rational_down(x: float, digits: int = 9) -> flint.fmpq:
    """A rational <= x with ``digits`` decimals (for rates and lower bounds)."""
    fr = Fraction(x) * 10**digits
    return flint.fmpq(int(fr.__floor__()), 10**digits)


def rational_up(x: float, digits: int = 9) -> flint.fmpq:
    """A rational >= x with ``digits`` decimals (for upper bounds)."""
    fr = Fraction(x) * 10**digits
    return flint.fmpq(int(fr.__ceil__()), 10**digits)


def grid_down(x: Any) -> flint.fmpq:
    """Largest multiple of ``2**-GRID_BITS`` <= x (x an ``fmpq`` or an exact sympy number)."""
    if isinstance(x, flint.fmpq):
        return flint.fmpq((x * GRID_SCALE).floor(), GRID_SCALE)
    return flint.fmpq(int(sp.floor(sp.sympify(x) * GRID_SCALE)), GRID_SCALE)


def grid_up(x: Any) -> flint.fmpq:
    """Smallest multiple of ``2**-GRID_BITS`` >= x (x an ``fmpq`` or an exact sympy number)."""
    if isinstance(x, flint.fmpq):
        return flint.fmpq((x * GRID_SCALE).ceil(), GRID_SCALE)
    return flint.fmpq(int(sp.ceiling(sp.sympify(x) * GRID_SCALE)), GRID_SCALE)


def pq(x: Any) -> tuple[int, int]:
    """Numerator and denominator of an exact rational (fmpq, sympy Rational, int, Fraction, str)."""
    if isinstance(x, flint.fmpq):
        return int(x.p), int(x.q)
    if isinstance(x, sp.Rational):
        return int(x.p), int(x.q)
    fr = Fraction(x)
    return fr.numerator, fr.denominator


def q_of(x: Any) -> flint.fmpq:
    """``x`` (any exact rational type of :func:`pq`) as an ``fmpq``."""
    return x if isinstance(x, flint.fmpq) else flint.fmpq(*pq(x))


def q_str(q: Any) -> str:
    """Canonical text ``"p/q"`` or ``"p"`` of a rational."""
    q = q_of(q)
    return str(q.p) if q.q == 1 else f"{q.p}/{q.q}"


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
def arb_of(q: Any) -> flint.arb:
    """A ball containing the rational ``q`` (an ``fmpq`` or rational text)."""
    return q if isinstance(q, flint.arb) else flint.arb(q if isinstance(q, flint.fmpq) else parse_q(q))


def ball_bounds(x: flint.arb) -> tuple[flint.fmpq, flint.fmpq]:
    """Exact rational endpoints of an arb ball (its midpoint and radius are dyadic)."""
    if not x.is_finite():
        raise ValueError("the enclosure is not finite")
    m, e = x.mid().man_exp()
    r, f = x.rad().man_exp()
    mid = flint.fmpq(int(m)) * (flint.fmpq(2) ** int(e)) if m else flint.fmpq(0)
    rad = flint.fmpq(int(r)) * (flint.fmpq(2) ** int(f)) if r else flint.fmpq(0)
    return mid - rad, mid + rad


#: ``2**1024``: every finite float is below it (exact ball).
_FLOAT_TOP = flint.arb(2) ** 1024
#: ``2**-1022``: the smallest positive normal float (exact ball).
_FLOAT_TINY = flint.arb(2) ** -1022


def float_upper(x: flint.arb) -> float:
    """A float ``>=`` every point of the ball ``x`` (``inf`` if ``x`` is not finite or exceeds every float).

    The cost does not depend on the magnitude of ``x``: a ball of ``e^(10^6)`` is compared with
    ``2**1024`` instead of being expanded into an exact rational of a million bits (what
    :func:`ball_bounds` would do; measured, that made the cascade envelope of a 3000-robot chain
    quadratic in the depth).  Inside the float range the upper endpoint (a dyadic number of at
    most the working precision) is converted exactly, rounded to the nearest float and moved
    one float up.
    """
    if not x.is_finite():
        return math.inf
    hi = x.upper()  # an exact point >= the ball (arb_get_ubound_arf, rounded up)
    if hi >= _FLOAT_TOP:
        return math.inf
    if hi <= -_FLOAT_TOP:
        return -1.7976931348623157e308  # the most negative float, above hi
    if abs(hi) < _FLOAT_TINY:
        return 2.0**-1022 if hi > 0 else 0.0
    m, e = hi.mid().man_exp()
    value = Fraction(int(m)) * Fraction(2) ** int(e)
    return math.nextafter(float(value), math.inf)


def hull(lo: flint.fmpq, hi: flint.fmpq) -> flint.arb:
    """The smallest ball containing ``[lo, hi]``."""
    return flint.arb(lo).union(flint.arb(hi))


_ARB_UNARY: dict[type, Callable[[flint.arb], flint.arb]] = {
    sp.sin: lambda x: x.sin(), sp.cos: lambda x: x.cos(), sp.tan: lambda x: x.tan(),
    sp.exp: lambda x: x.exp(), sp.log: lambda x: x.log(), sp.Abs: abs,
    sp.tanh: lambda x: x.tanh(), sp.sinh: lambda x: x.sinh(), sp.cosh: lambda x: x.cosh(),
    sp.atan: lambda x: x.atan(), sp.asin: lambda x: x.asin(), sp.acos: lambda x: x.acos(),
}


def arb_eval(expr: sp.Expr, t: flint.arb, symbol: sp.Symbol = _T) -> flint.arb:
    """Ball-arithmetic enclosure of ``expr`` for every value of ``symbol`` in the ball ``t``.

    Supports numbers, pi, E, +, *, powers (integer, 1/2, or general ``x**y = exp(y log x)``),
    the continuous functions of the reference whitelist, Min, Max and sign (``[-1, 1]`` on a ball
    containing 0: the a.e. derivative of ``abs``).  Anything else (floor, DiracDelta) raises
    ``ValueError``.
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
    if isinstance(e, sp.sign) and len(e.args) == 1:
        # sign of a ball: +-1 when the ball excludes 0, else the ball [-1, 1] (sound, discontinuous at 0)
        arg = arb_eval(e.args[0], t, symbol)
        return flint.arb(1) if arg > 0 else flint.arb(-1) if arg < 0 else flint.arb(0, 1)
    if isinstance(e, (sp.Min, sp.Max)):
        bounds = [ball_bounds(arb_eval(a, t, symbol)) for a in e.args]
        pick = min if isinstance(e, sp.Min) else max
        return hull(pick(b[0] for b in bounds), pick(b[1] for b in bounds))
    raise ValueError(f"no ball-arithmetic enclosure for {type(e).__name__} ({e})")


def floor_q(x: flint.arb, digits: int = 12) -> flint.fmpq:
    """A rational with ``digits`` decimals below the whole ball ``x``."""
    lo = ball_bounds(x)[0]
    return flint.fmpq((lo * 10**digits).floor(), 10**digits)


def ceil_q(x: flint.arb, digits: int = 12) -> flint.fmpq:
    """A rational with ``digits`` decimals above the whole ball ``x``."""
    hi = ball_bounds(x)[1]
    return flint.fmpq((hi * 10**digits).ceil(), 10**digits)


def rational_upper(expr: sp.Expr) -> flint.fmpq:
    """An exact rational upper bound of a constant sympy expression (ball arithmetic)."""
    return ball_bounds(arb_eval(sp.sympify(expr), flint.arb(0)))[1]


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


# -- exact matrix operations (lists of rows of fmpq) ------------------------------------
def qmat(rows: Sequence[Sequence[Any]]) -> QMatrix:
    """Rational-text rows (a certificate's matrix) as exact ``fmpq`` rows (:func:`parse_q`)."""
    return [[parse_q(x) for x in row] for row in rows]


def qmul(A: QMatrix, B: QMatrix) -> QMatrix:
    """``A B``."""
    n, m, p = len(A), len(B), len(B[0])
    return [[sum((A[i][k] * B[k][j] for k in range(m)), flint.fmpq(0)) for j in range(p)] for i in range(n)]


def qlin(*terms: tuple[Any, QMatrix]) -> QMatrix:
    """``sum c M`` over the pairs ``(c, M)`` of ``terms``."""
    n = len(terms[0][1])
    return [[sum((c * M[i][j] for c, M in terms), flint.fmpq(0)) for j in range(n)] for i in range(n)]


def qT(A: QMatrix) -> QMatrix:
    """``A^T``."""
    return [list(r) for r in zip(*A)]


def qsym(M: QMatrix) -> bool:
    """``M == M^T`` exactly."""
    return all(M[i][j] == M[j][i] for i in range(len(M)) for j in range(len(M)))


def qneg(M: QMatrix) -> QMatrix:
    """``-M``."""
    return [[-x for x in r] for r in M]


def qeye(n: int, c: Any = None) -> QMatrix:
    """``c I`` (``I`` by default)."""
    c = flint.fmpq(1) if c is None else c
    return [[c if i == j else flint.fmpq(0) for j in range(n)] for i in range(n)]
