"""The reference's hypotheses: persistency of excitation (11) and the bounds (19).

* :func:`sup_bound` -- sup over t >= 0 of |v_0|, |w_0|, |w_0'| for (19), by interval
  enclosure (sympy ``AccumBounds``), or why there is none.
* :func:`persistently_exciting` -- is (11) ``mu <= int_t^{t+T} w_0^2`` true for all t >= 0?
  Decided exactly for constants and for periodic signals (``mu(T_p) = int_0^{T_p} w_0^2``
  exactly, T_p the period), by the bound ``mu(T) >= a^2 T`` when an exact enclosure
  ``|w_0| >= a > 0`` holds on ``[0, oo)``; refuted for ``w_0 = 0``, for signals whose
  window integral tends to 0 (``exp(-t)``, ``1/(1 + t)``) and for time-warped periodic
  signals with growing gaps (:func:`growing_gaps`); for a trigonometric polynomial with
  arbitrary (e.g. incommensurate) frequencies, ``sin t + sin(sqrt(2) t)``, by a validated
  lower bound of the window integral over the whole torus of phases (:func:`trig_pe`),
  which covers *every* t >= 0, not a finite horizon.
* :func:`mu_of_T` / :func:`mu_curve` -- the curve ``mu(T) = inf_t
  int_t^{t+T} w_0^2`` of a periodic ``w_0``: exact at multiples of the period, a validated
  lower bound elsewhere (the derivative bound ``|d/dt int_t^{t+T} w_0^2| <= sup w_0^2``
  turns a grid minimum into a bound; the window integral itself is evaluated from the
  sympy antiderivative in ball arithmetic, or by midpoint quadrature with the stated
  error bound ``T h^2 sup|(w_0^2)''| / 24``); plotted by
  :func:`formation_verify.report.plots.plot_mu_curve`.

Nothing else is accepted: a reference whose PE cannot be decided is reported
``inconclusive`` and is never certified.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Sequence

import flint
import sympy as sp

from formation_verify.arith import arb_eval, ball_bounds, rational_down
from formation_verify.bounds import ACCUMBOUNDS_UNSOUND, enclosure
from formation_verify.claims import INCONCLUSIVE, REFUTED, VERIFIED, Check
from formation_verify.defaults import CONVERGING_JOINS, CONVERGING_WIDTH, MU_CURVE_FRACTIONS, TORUS_BUDGET, TORUS_MU_FRACTIONS, TRIG_MAX_FREQUENCIES

__all__ = ["sup_bound", "interval_enclosure", "NoEnclosure", "persistently_exciting", "PEResult", "pe_constants", "growing_gaps", "period_integral",
           "mu_of_T", "mu_curve", "period_of", "trig_terms", "trig_pe",
           "torus_window_bound", "window_bound_holds", "tail_enclosure", "settling_limit"]

_TAU = sp.Symbol("tau", real=True)


def sup_bound(expr: sp.Expr, t: sp.Symbol, *, label: str) -> tuple[Check, sp.Expr | None]:
    """sup over t >= 0 of |expr|, the quantities of (19): an exact upper bound, or why not."""
    expr = sp.sympify(expr)
    if not expr.has(t):
        return Check(VERIFIED, f"sup|{label}| = {sp.Abs(expr)} (constant)"), sp.Abs(expr)
    if expr.has(*_PIECEWISE):
        # sympy's AccumBounds mis-handles these (it encloses floor(t) - floor(t/2) in [0, 0]):
        # only the piecewise enclosure may bound them; an unbounded signal still gets refuted below
        chk, b = _piecewise_bound(expr, t, label)
        if chk.holds or expr.has(sp.Derivative, sp.Subs, sp.DiracDelta):
            return chk, b
        return _unbounded_or(chk, expr, t, label)
    box = enclosure(expr, t, 0, sp.oo)
    if box is not None and box[0].is_finite and box[1].is_finite:
        b = sp.Max(sp.Abs(box[0]), sp.Abs(box[1]))
        return Check(VERIFIED, f"|{label}| <= {b} for t >= 0 (interval enclosure)"), b
    trig = trig_terms(expr, t)
    if trig is not None:  # |c0 + sum r_k sin(.)| <= |c0| + sum r_k (triangle inequality)
        b = sp.Abs(trig[0]) + sum(r for _, r in trig[1])
        return Check(VERIFIED, f"|{label}| <= {b} for all t (trigonometric polynomial: |c0| + sum of "
                               "amplitudes)"), b
    b = _oscillation_bound(expr, t)
    if b is not None:
        return Check(VERIFIED, f"|{label}| <= {b} for t >= 0 (each sin/cos of a real argument enclosed in "
                               "[-1, 1], ball arithmetic)"), b
    chk, b = _piecewise_bound(expr, t, label)
    if chk.holds:
        return chk, b
    return _unbounded_or(chk, expr, t, label)


#: functions that sympy's AccumBounds enclosure does not handle soundly: the piecewise enclosure decides
_PIECEWISE = ACCUMBOUNDS_UNSOUND


def _unbounded_or(chk: Check, expr: sp.Expr, t: sp.Symbol, label: str) -> tuple[Check, None]:
    """Refute (19) by a limit or along a sequence when possible; otherwise return ``chk`` (inconclusive)."""
    try:
        lim = sp.limit(sp.Abs(expr), t, sp.oo)
    except (NotImplementedError, ValueError, TypeError):
        lim = None
    if lim == sp.oo:
        return Check(REFUTED, f"|{label}| -> oo as t -> oo: not uniformly bounded", residual=lim), None
    witness = _unbounded_along_sequence(expr, t)
    if witness is not None:
        return Check(REFUTED, f"|{label}| is unbounded: {witness}"), None
    return chk, None


def _piecewise_bound(expr: sp.Expr, t: sp.Symbol, label: str) -> tuple[Check, sp.Expr | None]:
    """(19) by :func:`interval_enclosure`: verified with the bound, or inconclusive with the reason."""
    try:
        lo, hi = interval_enclosure(expr, t)
    except NoEnclosure as why:
        return Check(INCONCLUSIVE, f"could not bound |{label}| over t >= 0: {why}"), None
    if lo.is_finite and hi.is_finite:
        b = max(abs(lo), abs(hi))
        return Check(VERIFIED, f"|{label}| <= {b} for t >= 0 (interval enclosure [{lo}, {hi}]; abs, sign, floor, "
                               "min, max, Heaviside enclosed piece by piece)"), b
    return Check(INCONCLUSIVE, f"could not bound |{label}| over t >= 0: interval enclosure [{lo}, {hi}]"), None


def tail_enclosure(expr: sp.Expr, t: sp.Symbol, start: object) -> tuple[sp.Expr, sp.Expr] | None:
    """A finite rational enclosure ``[a, b]`` of ``expr`` for every t in ``[start, oo)``, or None.

    :func:`interval_enclosure` on ``[start, oo]`` (sound interval arithmetic); None when it raises
    :class:`NoEnclosure` or an endpoint is infinite.  ``2 - exp(-t)`` on ``[8, oo)`` gives
    ``[2 - e^-8 (rounded down), 2]``: the tail of a converging reference (route ``converging``).
    """
    try:
        lo, hi = interval_enclosure(expr, t, sp.sympify(start), sp.oo)
    except NoEnclosure:
        return None
    if not (lo.is_finite and hi.is_finite):
        return None
    return lo, hi


def settling_limit(expr: sp.Expr, t: sp.Symbol) -> float | None:
    """Midpoint of the enclosure of ``expr`` on ``[T_last, oo)``, ``T_last`` the last of CONVERGING_JOINS, or None.

    None unless that enclosure is narrower than :data:`~formation_verify.defaults.CONVERGING_WIDTH` and
    less than half as wide as the one on ``[T_first, oo)`` (a settling, not an oscillating, signal:
    ``2 - exp(-t)`` gives 2, ``2 + sin(t)/100`` None).  A float that aims the converging route's
    search and the tightness estimate, never a proof.
    """
    expr = sp.sympify(expr)
    if not expr.has(t):
        return None
    first, last = tail_enclosure(expr, t, CONVERGING_JOINS[0]), tail_enclosure(expr, t, CONVERGING_JOINS[-1])
    if first is None or last is None:
        return None
    width = last[1] - last[0]
    if width > CONVERGING_WIDTH or (width > 0 and 2 * width > first[1] - first[0]):
        return None
    return float((last[0] + last[1]) / 2)


class NoEnclosure(ValueError):
    """:func:`interval_enclosure` met a sub-expression it cannot enclose (the message says which)."""


_INF = sp.oo


def _down(x: flint.arb) -> sp.Expr:
    lo = ball_bounds(x)[0]
    return sp.Rational(int(lo.p), int(lo.q))


def _up(x: flint.arb) -> sp.Expr:
    hi = ball_bounds(x)[1]
    return sp.Rational(int(hi.p), int(hi.q))


def _num(c: sp.Expr) -> tuple[sp.Expr, sp.Expr]:
    """A real constant as a rational interval (outward-rounded ball when irrational)."""
    if c.is_Rational:
        return c, c
    if c.is_real is False or c.is_extended_real is False:
        raise NoEnclosure(f"{c} is not real")
    try:
        ball = arb_eval(c, flint.arb(0))
        return _down(ball), _up(ball)
    except ValueError as err:
        raise NoEnclosure(f"cannot enclose the constant {c}: {err}") from None


def _mul(a, b):
    # finite reals times finite reals: a zero endpoint times an infinite one contributes 0
    prods = [sp.Integer(0) if (x == 0 or y == 0) else x * y for x in a for y in b]
    return min(prods), max(prods)


def _monotone(f, lo, hi, at_inf):
    """Image of [lo, hi] under an increasing f (f(+-oo) given by at_inf)."""
    def one(x, down):
        if x in (_INF, -_INF):
            return at_inf[x]
        ball = f(flint.arb(flint.fmpq(int(x.p), int(x.q))))
        return _down(ball) if down else _up(ball)
    return one(lo, True), one(hi, False)


def interval_enclosure(expr: sp.Expr, t: sp.Symbol, lo: sp.Expr = sp.Integer(0),
                       hi: sp.Expr = sp.oo) -> tuple[sp.Expr, sp.Expr]:
    """An interval ``[a, b]`` (rational or infinite endpoints) containing ``expr`` for every t in [lo, hi].

    Sound interval arithmetic, piece by piece, for the reference whitelist including its
    discontinuous functions (the bounds (19) of signals such as ``abs(sin(t))``,
    ``3 + sign(sin(t))`` or the square wave ``floor(t) - 2 floor(t/2)``):

    * ``t`` is ``[lo, hi]`` (``[0, oo]`` by default); constants are outward-rounded balls;
    * ``+``, ``*`` (with ``0 * oo = 0``: the values are finite reals), integer powers, square
      roots, ``1/x`` only when the enclosure of x excludes 0;
    * ``sin``, ``cos`` of any real argument lie in ``[-1, 1]`` (``tanh``, ``atan`` are bounded and
      increasing, ``exp``, ``log``, ``sqrt``, ``sinh``, ``asin``, ``acos`` monotone);
    * ``abs([a, b])`` is ``[a, b]``, ``[-b, -a]`` or ``[0, max(-a, b)]``; ``sign([a, b])`` is ``{1}`` when
      a > 0, ``{-1}`` when b < 0, else a sub-interval of ``[-1, 1]``; ``floor([a, b]) = [floor a,
      floor b]`` (ceiling likewise); ``Min``/``Max`` take the min/max of the endpoints;
      ``Heaviside`` lies in ``[0, 1]`` (``{0}``/``{1}`` when the sign of its argument is fixed);
      ``DiracDelta(u)`` is 0 when the enclosure of u excludes 0 (otherwise no enclosure: an impulse);
    * a ``Piecewise`` whose last condition is ``True`` is the hull of its branches.

    The dependency problem only widens the result (``t - t`` is ``[-oo, oo]``), never narrows it.
    Raises :class:`NoEnclosure` naming the sub-expression it cannot enclose.
    """
    e = sp.sympify(expr)
    return _enclose(_cancel_floors(e, t), {t: (sp.sympify(lo), sp.sympify(hi))})


def _cancel_floors(e: sp.Expr, t: sp.Symbol) -> sp.Expr:
    """``floor(u) = u - {u}`` with the fractional part ``{u}`` a fresh symbol in [0, 1] (u polynomial in t).

    Lets the linear parts cancel before the interval evaluation: the square wave
    ``floor(t) - 2 floor(t/2)`` becomes ``2 f2 - f1`` in ``[-1, 2]`` instead of ``[-oo, oo]``.
    Sound because the identity holds for every t and each fresh symbol is enclosed in [0, 1]
    (the fractional parts are treated as independent, which only widens the enclosure).
    """
    if e.has(sp.Derivative, sp.Subs):
        return e
    floors = [f for f in e.atoms(sp.floor) if f.args[0].is_polynomial(t) and f.args[0].has(t)]
    if not floors:
        return e
    sub = {f: f.args[0] - _Frac(k) for k, f in enumerate(floors)}
    return sp.expand(e.xreplace(sub))


class _Frac(sp.Symbol):
    """The fractional part ``u - floor(u)`` of one floor in :func:`_cancel_floors`: ranges over [0, 1]."""

    def __new__(cls, k: int):
        return super().__new__(cls, f"frac_{k}", real=True, nonnegative=True)


def _enclose(e: sp.Expr, ranges: dict) -> tuple[sp.Expr, sp.Expr]:
    t = next(iter(ranges))
    lo, hi = ranges[t]
    if e in ranges:
        return ranges[e]
    if isinstance(e, _Frac):
        return sp.Integer(0), sp.Integer(1)
    if not e.free_symbols:
        return _num(e)
    rec = lambda x: _enclose(x, ranges)  # noqa: E731
    if e.is_Add:
        a, b = sp.Integer(0), sp.Integer(0)
        for arg in e.args:
            x, y = rec(arg)
            a, b = a + x, b + y
        if a is sp.nan or b is sp.nan:
            return -_INF, _INF
        return a, b
    if e.is_Mul:
        out = (sp.Integer(1), sp.Integer(1))
        for arg in e.args:
            out = _mul(out, rec(arg))
        return out
    if e.is_Pow:
        a, b = rec(e.base)
        if e.exp.is_Integer:
            n = int(e.exp)
            if n < 0:
                if a <= 0 <= b:
                    raise NoEnclosure(f"{e.base} may vanish in {e}")
                a, b = (1 / b, 1 / a)
                n = -n
            cands = [a**n, b**n]
            if n % 2 == 0 and a < 0 < b:
                cands.append(sp.Integer(0))
            return min(cands), max(cands)
        if e.exp == sp.Rational(1, 2):
            if a < 0:
                raise NoEnclosure(f"sqrt of a possibly negative {e.base}")
            return _monotone(lambda x: x.sqrt(), a, b, {_INF: _INF})
        raise NoEnclosure(f"power {e}")
    if isinstance(e, (sp.sin, sp.cos)):
        if e.args[0].is_real is not True:
            raise NoEnclosure(f"{e}: argument not real")
        return sp.Integer(-1), sp.Integer(1)
    if isinstance(e, sp.Abs):
        a, b = rec(e.args[0])
        if a >= 0:
            return a, b
        if b <= 0:
            return -b, -a
        return sp.Integer(0), max(-a, b)
    if isinstance(e, sp.sign):
        a, b = rec(e.args[0])
        if a > 0:
            return sp.Integer(1), sp.Integer(1)
        if b < 0:
            return sp.Integer(-1), sp.Integer(-1)
        return (sp.Integer(0) if a >= 0 else sp.Integer(-1)), (sp.Integer(0) if b <= 0 else sp.Integer(1))
    if isinstance(e, (sp.floor, sp.ceiling)):
        a, b = rec(e.args[0])
        f = sp.floor if isinstance(e, sp.floor) else sp.ceiling
        return (a if a == -_INF else f(a)), (b if b == _INF else f(b))
    if isinstance(e, (sp.Min, sp.Max)):
        boxes = [rec(arg) for arg in e.args]
        pick = min if isinstance(e, sp.Min) else max
        return pick(x for x, _ in boxes), pick(y for _, y in boxes)
    if isinstance(e, sp.Heaviside):
        a, b = rec(e.args[0])
        if a > 0:
            return sp.Integer(1), sp.Integer(1)
        if b < 0:
            return sp.Integer(0), sp.Integer(0)
        return sp.Integer(0), sp.Integer(1)
    if isinstance(e, sp.DiracDelta):
        a, b = rec(e.args[0])
        if a > 0 or b < 0:
            return sp.Integer(0), sp.Integer(0)
        raise NoEnclosure(f"{e} is an impulse: the signal jumps where {e.args[0]} = 0")
    if isinstance(e, sp.Piecewise):
        if e.args[-1].cond is not sp.true:
            raise NoEnclosure(f"{e} is not defined everywhere")
        boxes = [rec(arg.expr) for arg in e.args]
        return min(x for x, _ in boxes), max(y for _, y in boxes)
    if isinstance(e, (sp.Derivative, sp.Subs)):
        raise NoEnclosure(f"{e}: the derivative of a discontinuous function (a jump)")
    if len(e.args) == 1 and type(e) in _MONOTONE:
        a, b = rec(e.args[0])
        f, at_inf, domain = _MONOTONE[type(e)]
        if (domain[0] is not None and a < domain[0]) or (domain[1] is not None and b > domain[1]):
            raise NoEnclosure(f"{e}: argument may leave the domain")
        return _monotone(f, a, b, at_inf)
    raise NoEnclosure(f"no interval rule for {type(e).__name__}")


#: increasing unary functions: (ball function, values at -oo/+oo, closed domain bounds or None)
_MONOTONE = {
    sp.exp: (lambda x: x.exp(), {-_INF: sp.Integer(0), _INF: _INF}, (None, None)),
    sp.log: (lambda x: x.log(), {_INF: _INF}, (sp.Rational(1, 10**30), None)),
    sp.tanh: (lambda x: x.tanh(), {-_INF: sp.Integer(-1), _INF: sp.Integer(1)}, (None, None)),
    sp.sinh: (lambda x: x.sinh(), {-_INF: -_INF, _INF: _INF}, (None, None)),
    sp.atan: (lambda x: x.atan(), {-_INF: sp.Rational(-8, 5), _INF: sp.Rational(8, 5)}, (None, None)),  # pi/2 < 8/5
    sp.asin: (lambda x: x.asin(), {}, (sp.Integer(-1), sp.Integer(1))),
}


def _oscillation_bound(expr: sp.Expr, t: sp.Symbol) -> sp.Expr | None:
    """A rational upper bound of |expr| when t occurs only inside sin/cos (each enclosed in [-1, 1]).

    Every oscillation atom ``sin(u)``/``cos(u)`` (u real) becomes the ball ``[-1, 1]`` and the
    remaining +, *, integer powers are evaluated in ball arithmetic (arb); repeated atoms are
    treated as independent, which only over-approximates.  None when t occurs elsewhere.
    """
    atoms = {f for f in expr.atoms(sp.sin, sp.cos) if f.args[0].is_real}
    if not atoms:
        return None
    unit = flint.arb(0, 1)

    def ev(e):
        if e in atoms:
            return unit
        if not e.has(t):
            return arb_eval(e, flint.arb(0))
        if e.is_Add or e.is_Mul:
            out = flint.arb(0) if e.is_Add else flint.arb(1)
            for a in e.args:
                out = out + ev(a) if e.is_Add else out * ev(a)
            return out
        if e.is_Pow and e.exp.is_Integer and e.exp > 0:
            return ev(e.base) ** int(e.exp)
        raise ValueError(e)

    try:
        val = ev(sp.sympify(expr))
        lo, hi = ball_bounds(val)
    except (ValueError, TypeError):
        return None
    top = max(abs(lo), abs(hi))
    return sp.Rational(int(top.p), int(top.q))


def _unbounded_along_sequence(expr: sp.Expr, t: sp.Symbol) -> str | None:
    """|expr| -> oo along a sequence where an oscillating factor is +-1 (e.g. 2 t cos(t^2))."""
    k = sp.Symbol("k", positive=True, integer=True)
    for f in expr.atoms(sp.sin, sp.cos):
        arg = f.args[0]
        target = 2 * sp.pi * k if isinstance(f, sp.cos) else 2 * sp.pi * k + sp.pi / 2
        try:
            sols = [s for s in sp.solve(sp.Eq(arg, target), t) if s.is_positive is not False]
        except (NotImplementedError, TypeError, ValueError):
            continue
        for s in sols:
            try:
                lim = sp.limit(sp.Abs(expr.subs(t, s)), k, sp.oo)
            except (NotImplementedError, ValueError, TypeError):
                continue
            if lim == sp.oo:
                return f"|.| -> oo along t_k = {s}"
    return None


def period_of(w0: sp.Expr, t: sp.Symbol) -> sp.Expr | None:
    """A positive exact period of ``w0``, checked by ``w0(t + T) - w0(t) == 0``, or None."""
    try:
        period = sp.periodicity(w0, t)
    except (NotImplementedError, ValueError, TypeError):
        return None
    if period is None or not period.is_positive:
        return None
    if sp.simplify(w0.subs(t, t + period) - w0) != 0:
        return None
    return period


def _trig_polynomial(expr: sp.Expr, t: sp.Symbol) -> bool:
    """Whether ``expr`` is a polynomial in sin/cos of arguments linear in t (its t-part only)."""
    if not expr.has(t):
        return True
    if isinstance(expr, (sp.sin, sp.cos)):
        arg = expr.args[0]
        return not sp.diff(arg, t).has(t)
    if isinstance(expr, (sp.Add, sp.Mul)):
        return all(_trig_polynomial(a, t) for a in expr.args)
    if isinstance(expr, sp.Pow):
        return expr.exp.is_Integer and expr.exp >= 0 and _trig_polynomial(expr.base, t)
    return False


def period_integral(w0: sp.Expr, t: sp.Symbol, period: sp.Expr) -> tuple[sp.Expr | None, sp.Expr]:
    """``int_0^P w0^2`` over a period P of ``w0``: ``(exact value or None, rigorous lower bound)``.

    Exact for a trigonometric polynomial: ``w0^2`` rewritten in ``exp(i omega t)`` has only
    frequencies that are multiples of ``2 pi / P`` (P is a period), so the integral is P times the
    constant term (no symbolic integration).  Otherwise sympy's ``integrate`` is *not* called (it
    does not end on e.g. ``exp(sin t) cos(3 t)``): the midpoint rule in ball arithmetic, widened by
    its error bound (:func:`_quadrature`), gives a rational lower bound (0 if it is not positive).
    """
    sq = sp.expand(sp.sympify(w0) ** 2)
    if _trig_polynomial(sq, t):
        z = sp.expand(sq.rewrite(sp.exp))
        const = sp.Add(*[term for term in sp.Add.make_args(z) if not term.has(t)])
        value = sp.simplify(period * const)
        return value, value
    P = arb_eval(period, flint.arb(0))
    try:
        lo = ball_bounds(_quadrature(sq, t, flint.arb(0), P))[0]
    except ValueError:  # not enclosable (e.g. a discontinuous function)
        return None, sp.Integer(0)
    if not lo > 0:
        return None, sp.Integer(0)
    short = rational_down(float(lo) * (1 - 1e-9), 6)  # a short rational, checked to stay below lo
    lo = short if 0 < short <= lo else lo
    return None, sp.Rational(int(lo.p), int(lo.q))


def growing_gaps(w0: sp.Expr, t: sp.Symbol) -> Check | None:
    """Refute PE of ``w0 = f(g(t))`` with f periodic, f(z*) = 0 and g' -> 0 (gaps grow).

    Argument: g is increasing and unbounded with ``g'(t) -> 0``, so for every k there
    is ``t_k -> oo`` with ``g(t_k) = z* + k P`` (P the period of f).  If f is Lipschitz
    with constant L (``|f'| <= L`` by enclosure), then on ``[t_k, t_k + T]``:
    ``|w0| <= L |g(tau) - g(t_k)| <= L T sup_{[t_k, t_k+T]} g'``, so
    ``int_{t_k}^{t_k+T} w0^2 <= L^2 T^3 (sup g')^2 -> 0``: (11) fails for every T.
    Example: ``sin(sqrt(t))`` (zeros at ``(k pi)^2``, gaps ``~ 2 k pi^2``).
    """
    z = sp.Symbol("z", real=True)
    for inner in sorted(w0.atoms(sp.Function, sp.Pow), key=sp.count_ops, reverse=True):
        for g in inner.args:
            if not g.has(t) or g == t or not _warp(g, t):
                continue
            f = w0.xreplace({g: z})
            if f.has(t):
                continue
            P = period_of(f, z)
            if P is None:
                continue
            try:
                zeros = [r for r in sp.solveset(f, z, sp.Interval(0, P)) if r.is_real]
            except (TypeError, ValueError, NotImplementedError):
                continue
            box = enclosure(sp.diff(f, z), z)
            if zeros and box is not None and box[0].is_finite and box[1].is_finite:
                return Check(REFUTED, f"w0 = f(g(t)) with f(z) = {f} periodic (period {P}), f({zeros[0]}) = 0, "
                                      f"g = {g} increasing, unbounded, g' -> 0: windows of any fixed length T "
                                      f"around g(t_k) = {zeros[0]} + k*{P} carry int w0^2 <= L^2 T^3 (sup g')^2 -> 0 "
                                      "(pulses with growing gaps): not PE")
    return None


def _warp(g: sp.Expr, t: sp.Symbol) -> bool:
    try:
        dg = sp.diff(g, t)
        return (sp.limit(g, t, sp.oo) == sp.oo and sp.limit(dg, t, sp.oo) == 0
                and (box := enclosure(dg, t, 0, sp.oo)) is not None and box[0].is_nonnegative is True)
    except (NotImplementedError, ValueError, TypeError):
        return False


@dataclass(frozen=True)
class PEResult:
    """Outcome of the PE analysis (11): the check, the pair ``(mu, T)`` used and how it was obtained.

    ``exact`` is True when ``mu`` is the exact infimum ``inf_t int_t^{t+T} w_0^2``; otherwise
    it is a validated lower bound (``method`` says which).
    """

    check: Check
    mu: sp.Expr | None = None
    T: sp.Expr | None = None
    exact: bool = False
    method: str = ""
    period: sp.Expr | None = None


def pe_constants(w0: sp.Expr, t: sp.Symbol) -> PEResult:
    """Decide (11) for ``w0`` and return the (mu, T) pair used (see the module docstring)."""
    w0 = sp.sympify(w0)
    if not w0.has(t):
        if w0 == 0:
            return PEResult(Check(REFUTED, "w0 = 0: int w0^2 = 0 over every window, not PE", residual=0))
        mu = sp.simplify(w0**2)
        return PEResult(Check(VERIFIED, f"w0 = {w0} constant: int_t^(t+1) w0^2 = {mu}; mu = {mu}, T = 1"),
                        mu, sp.Integer(1), True, "constant")
    period = period_of(w0, t)
    if period is not None:
        exact, lower = period_integral(w0, t, period)
        if exact is not None and exact.is_positive:
            return PEResult(Check(VERIFIED, f"w0 periodic (period {period}); int over any window of length "
                                            f"T = {period} equals {exact} > 0"), exact, period, True, "periodic",
                            period)
        if exact is not None and exact == 0:
            return PEResult(Check(REFUTED, "w0 periodic with int_0^T w0^2 = 0, so w0 = 0: not PE"))
        if exact is None and lower.is_positive:
            return PEResult(Check(VERIFIED, f"w0 periodic (period {period}); int over any window of length "
                                            f"T = {period} is at least {lower} > 0 (validated quadrature in ball "
                                            "arithmetic; lower bound)"), lower, period, False,
                            "periodic-quadrature", period)
    box = _trusted_enclosure(w0, t)
    if box is not None and box[0].is_finite and box[1].is_finite:
        lo, hi = box
        a = sp.Min(sp.Abs(lo), sp.Abs(hi)) if (lo.is_positive or hi.is_negative) else None
        if a is not None and a.is_positive:
            return PEResult(Check(VERIFIED, f"|w0| >= {a} > 0 for t >= 0 (enclosure [{lo}, {hi}]): "
                                            f"int_t^(t+1) w0^2 >= {a**2} =: mu, T = 1 (lower bound)"),
                            sp.simplify(a**2), sp.Integer(1), False, "enclosure")
    trig = trig_pe(w0, t)
    if trig is not None:
        return trig
    window = sp.integrate(w0.subs(t, _TAU) ** 2, (_TAU, t, t + 1))
    try:
        tail = sp.limit(window, t, sp.oo)
    except (NotImplementedError, ValueError, TypeError):
        tail = None
    if tail == 0:
        return PEResult(Check(REFUTED, "int_t^(t+1) w0^2 -> 0 as t -> oo (and so for every T: a window of "
                                       "length T is covered by ceil(T) unit windows): not PE", residual=window))
    gaps = growing_gaps(w0, t)
    if gaps is not None:
        return PEResult(gaps)
    return PEResult(Check(INCONCLUSIVE, "PE of w0 not decided: neither constant, periodic, bounded away from 0, "
                                        "a trigonometric polynomial with a validated torus bound, "
                                        "nor of a recognized non-PE form"))


def _trusted_enclosure(expr: sp.Expr, t: sp.Symbol) -> tuple[sp.Expr, sp.Expr] | None:
    """An enclosure of ``expr`` over t >= 0: sympy's AccumBounds, or the piecewise one for :data:`_PIECEWISE`."""
    if not expr.has(*_PIECEWISE):
        return enclosure(expr, t, 0, sp.oo)
    try:
        return interval_enclosure(expr, t)
    except NoEnclosure:
        return None


def persistently_exciting(w0: sp.Expr, t: sp.Symbol) -> tuple[Check, tuple[sp.Expr, sp.Expr] | None]:
    """Is w0 PE in the sense of (11): mu <= int_t^(t+T) w0^2 for all t >= 0? Returns (check, (mu, T))."""
    res = pe_constants(w0, t)
    return res.check, ((res.mu, res.T) if res.check.holds else None)


# -- the mu(T) curve ----------------------------------------------------------------
def mu_of_T(w0: sp.Expr, t: sp.Symbol, T: sp.Expr, *, grid: int = 400) -> tuple[float, bool]:
    """``mu(T) = inf_t int_t^{t+T} w0^2`` for periodic ``w0``: (value or lower bound, exact?).

    Exact when T is an integer multiple of the period (the window integral is then
    constant).  Otherwise ``F(t) = int_t^{t+T} w0^2`` is evaluated rigorously (arb) on a grid
    of ``grid`` points over one period; since ``|F'(t)| = |w0(t+T)^2 - w0(t)^2| <= B``
    with ``B = sup w0^2``, ``inf F >= min_k F(t_k) - B Delta / 2``.  ``F(t_k)`` comes from a
    verified sympy antiderivative, or from midpoint quadrature with error
    ``<= T h^2 sup|(w0^2)''| / 24``.  A non-periodic trigonometric polynomial gets the
    torus lower bound of :func:`trig_pe` (never exact).
    """
    w0, T = sp.sympify(w0), sp.sympify(T)
    if not w0.has(t):
        return float(w0**2 * T), True
    period = period_of(w0, t)
    if period is None:
        parsed = trig_terms(w0, t)
        if parsed is None or len(parsed[1]) > TRIG_MAX_FREQUENCIES:
            raise ValueError("mu(T) curves are computed for periodic w0 and trigonometric polynomials only")
        return _trig_mu(parsed, T), False
    full = sp.simplify(T / period)
    if full.is_Integer:
        exact, lower = period_integral(w0, t, period)
        return (float(full * exact), True) if exact is not None else (float(full * lower), False)
    sq = sp.expand(w0**2)
    antiderivative_ok = False
    if _trig_polynomial(sq, t):  # sympy's antiderivative is only tried where it ends quickly
        anti = sp.integrate(sq, t)
        antiderivative_ok = not anti.has(sp.Integral) and sp.simplify(sp.diff(anti, t) - sq) == 0
    T_arb = arb_eval(T, flint.arb(0))
    P_arb = arb_eval(period, flint.arb(0))
    B = _sup_on(sq, t, flint.arb(0).union(P_arb))
    values = []
    for k in range(grid):
        tk = P_arb * k / grid
        if antiderivative_ok:
            F = arb_eval(anti, tk + T_arb) - arb_eval(anti, tk)
        else:
            F = _quadrature(sq, t, tk, T_arb)
        values.append(ball_bounds(F)[0])
    delta = ball_bounds(P_arb / grid)[1]
    bound = min(values) - B * delta / 2
    return max(float(bound), 0.0), False


def _trig_mu(parsed, T) -> float:
    """Validated lower bound of ``mu(T)`` of a trigonometric polynomial (torus bound, see :func:`trig_pe`)."""
    est = torus_min_estimate(parsed[0], parsed[1], float(T))
    for frac in MU_CURVE_FRACTIONS:
        q = rational_down(frac * est, 6)
        mu = sp.Rational(int(q.p), int(q.q))
        if mu > 0 and torus_window_bound(parsed[0], parsed[1], T, mu):
            return float(mu)
    return 0.0


def _sup_on(expr: sp.Expr, t: sp.Symbol, ball) -> "object":
    """Rational upper bound of expr over a ball of t, by subdividing it into 64 pieces."""
    lo, hi = ball_bounds(ball)
    best = None
    for j in range(64):
        a = flint.arb(lo + (hi - lo) * j / 64)
        b = flint.arb(lo + (hi - lo) * (j + 1) / 64)
        up = ball_bounds(arb_eval(expr, a.union(b), t))[1]
        best = up if best is None or up > best else best
    return best


def _quadrature(sq: sp.Expr, t: sp.Symbol, start, length, pieces: int = 200):
    """Midpoint rule for int_start^{start+length} sq, widened by its error bound (an arb ball)."""
    h = length / pieces
    total = flint.arb(0)
    for j in range(pieces):
        total += arb_eval(sq, start + h * (j + flint.arb(1) / 2), t)
    total *= h
    d2 = _sup_on(sp.Abs(sp.diff(sq, t, 2)), t, start.union(start + length))
    err = ball_bounds(length * h * h / 24)[1] * d2
    return total + flint.arb(0, float(err) * (1 + 1e-9) + 1e-300)


def mu_curve(w0: sp.Expr, t: sp.Symbol, Ts: Sequence[float] | None = None, *, grid: int = 200) -> list[dict]:
    """``[{"T": T, "mu": mu(T), "exact": bool}, ...]`` for a periodic (or constant) ``w0``."""
    w0 = sp.sympify(w0)
    period = period_of(w0, t) if w0.has(t) else sp.Integer(1)
    if period is None:
        parsed = trig_terms(w0, t)
        if parsed is None:
            raise ValueError("mu(T) curves are computed for periodic w0 and trigonometric polynomials only")
        period = 2 * sp.pi / parsed[1][0][0]
    if Ts is None:
        Ts = [sp.Rational(k, 8) * period for k in range(1, 25)]
    out = []
    for T in Ts:
        T = sp.nsimplify(T) if isinstance(T, float) else sp.sympify(T)
        mu, exact = mu_of_T(w0, t, T, grid=grid)
        out.append({"T": float(T), "mu": mu, "exact": exact})
    return out


# -- trigonometric polynomials with arbitrary frequencies (quasi-periodic w0) --------------


def trig_terms(w0: sp.Expr, t: sp.Symbol) -> tuple[sp.Expr, list[tuple[sp.Expr, sp.Expr]]] | None:
    """``w0 = c0 + sum_k r_k sin(omega_k t + phi_k)`` with distinct ``omega_k > 0``: ``(c0, [(omega_k, r_k)])``.

    Recognized syntactically from ``sp.expand(w0)``: every summand is a constant, or a constant
    times ``sin``/``cos`` of an argument ``omega t + phi`` (omega, phi constants).  Summands of
    the same frequency are combined exactly (``a sin + b cos = r sin(. + phi)``,
    ``r = sqrt(a^2 + b^2)``).  Anything else (products of oscillations, other functions)
    returns None.  The phases are dropped: the torus bound below minimizes over all phases.
    """
    w0 = sp.expand(sp.sympify(w0))
    if not w0.has(t):
        return None
    c0 = sp.Integer(0)
    coef: dict[sp.Expr, list[sp.Expr]] = {}
    for term in sp.Add.make_args(w0):
        if not term.has(t):
            c0 += term
            continue
        const, rest = term.as_independent(t, as_Add=False)
        if not isinstance(rest, (sp.sin, sp.cos)):
            return None
        arg = sp.expand(rest.args[0])
        om = arg.coeff(t, 1)
        phi = sp.expand(arg - om * t)
        if om.has(t) or phi.has(t) or not (om.is_real and om.is_nonzero and const.is_real and phi.is_real):
            return None
        sign = 1
        if om.is_negative:
            om, phi = -om, -phi
            sign = -1 if isinstance(rest, sp.sin) else 1
        # const * sin(om t + phi) = const cos(phi) sin(om t) + const sin(phi) cos(om t); likewise cos
        if isinstance(rest, sp.sin):
            a, b = sign * const * sp.cos(phi), sign * const * sp.sin(phi)
        else:
            a, b = -const * sp.sin(phi), const * sp.cos(phi)
        ab = coef.setdefault(om, [sp.Integer(0), sp.Integer(0)])
        ab[0] += a
        ab[1] += b
    terms = []
    for om, (a, b) in coef.items():
        r = sp.sqrt(sp.simplify(a**2 + b**2))
        if r != 0:
            terms.append((om, r))
    if not terms:
        return None
    return sp.nsimplify(c0) if c0.is_Float else c0, sorted(terms, key=lambda p: float(p[0]))


class _ArbOps:
    """sin/cos for the torus formulas in ball arithmetic."""

    @staticmethod
    def sin(x):
        return x.sin()

    @staticmethod
    def cos(x):
        return x.cos()


def _window_integral(c0, terms, T, theta, ops):
    """``G(theta) = int_0^T (c0 + sum_k r_k sin(theta_k + omega_k s))^2 ds`` and its gradient.

    Closed form from ``sin A sin B = (cos(A-B) - cos(A+B)) / 2`` and
    ``sin A cos B = (sin(A+B) + sin(A-B)) / 2`` with
    ``int_0^T cos(al + be s) ds = (sin(al + be T) - sin al) / be`` (``T cos al`` for be = 0) and
    ``int_0^T sin(al + be s) ds = (cos al - cos(al + be T)) / be`` (``T sin al`` for be = 0).
    Works for floats/numpy arrays (``ops = numpy``) and for arb balls (``ops = _ArbOps``).
    """
    def C(al, be):
        return T * ops.cos(al) if be is None else (ops.sin(al + be * T) - ops.sin(al)) / be

    def S(al, be):
        return T * ops.sin(al) if be is None else (ops.cos(al) - ops.cos(al + be * T)) / be

    m = len(terms)
    G = c0 * c0 * T
    grad = []
    for k in range(m):
        om, r = terms[k]
        G = G + 2 * c0 * r * S(theta[k], om)
        for j in range(m):
            oj, rj = terms[j]
            diff = None if j == k else oj - om
            G = G + rj * r * (C(theta[j] - theta[k], diff) - C(theta[j] + theta[k], oj + om)) / 2
    for k in range(m):
        om, r = terms[k]
        d = c0 * C(theta[k], om)
        for j in range(m):
            oj, rj = terms[j]
            diff = None if j == k else oj - om
            d = d + rj * (S(theta[j] + theta[k], oj + om) + S(theta[j] - theta[k], diff)) / 2
        grad.append(2 * r * d)
    return G, grad


def _float_terms(c0, terms):
    return float(c0), [(float(om), float(r)) for om, r in terms]


def torus_min_estimate(c0, terms, T: float, n: int | None = None) -> float:
    """Grid minimum (floats) of ``G`` over the torus: an estimate, *not* a bound."""
    import numpy as np

    c0f, tf = _float_terms(c0, terms)
    m = len(tf)
    n = n or {1: 512, 2: 160, 3: 40}[m]
    axes = np.meshgrid(*[np.linspace(0, 2 * np.pi, n, endpoint=False)] * m, indexing="ij")
    G, _ = _window_integral(c0f, tf, float(T), axes, np)
    return float(np.min(G))


def torus_window_bound(c0, terms, T: sp.Expr, target: sp.Expr, *, budget: int = TORUS_BUDGET) -> bool:
    """Rigorous: ``G(theta) >= target`` for every theta of the torus ``[0, 2 pi)^m``.

    Branch and bound in ball arithmetic (arb): a box with centre c and half-widths h is
    accepted when the mean-value form ``G(c) + sum_k dG/dtheta_k(box) [-h_k, h_k]`` (the
    gradient enclosed on the whole box) lies above ``target``; it is split into ``2^m``
    halves otherwise.  Returns False when a centre has ``G(c) < target`` (the target is
    wrong) or the budget is exhausted -- never True unless every box was accepted.
    """
    zero = flint.arb(0)
    c0a = arb_eval(c0, zero)
    ta = [(arb_eval(om, zero), arb_eval(r, zero)) for om, r in terms]
    Ta = arb_eval(T, zero)
    tgt = arb_eval(target, zero)
    m = len(terms)
    two_pi = 2 * flint.arb.pi()
    n0 = 16
    width = two_pi / n0
    stack = [tuple(width * (i + flint.arb(1) / 2) for i in idx) + (width / 2,)
             for idx in itertools.product(range(n0), repeat=m)]
    evals = 0
    while stack:
        *centre, h = stack.pop()
        evals += 1
        if evals > budget:
            return False
        Gc, _ = _window_integral(c0a, ta, Ta, centre, _ArbOps)
        if Gc < tgt:
            return False
        box = [c.union(c - h).union(c + h) for c in centre]
        _, grad = _window_integral(c0a, ta, Ta, box, _ArbOps)
        lower = Gc
        for g in grad:
            lower = lower + g * flint.arb(0, 1) * h
        if lower > tgt:
            continue
        if not (lower.is_finite()):
            return False
        h2 = h / 2
        for signs in itertools.product((-1, 1), repeat=m):
            stack.append(tuple(c + s * h2 for c, s in zip(centre, signs)) + (h2,))
    return True


def trig_pe(w0: sp.Expr, t: sp.Symbol) -> "PEResult | None":
    """PE of a trigonometric polynomial with arbitrary (e.g. incommensurate) frequencies.

    Argument: ``w0(t + s) = c0 + sum_k r_k sin(theta_k(t) + omega_k s)`` with
    ``theta_k(t) = omega_k t + phi_k``, so ``int_t^{t+T} w0^2 = G(theta(t))`` and
    ``inf_{t >= 0} int_t^{t+T} w0^2 >= min_{theta in torus} G(theta)`` -- for *all* t >= 0
    (indeed all real t), because the orbit ``theta(t)`` lies in the torus; no finite
    horizon is involved.  The minimum is bounded from below rigorously by
    :func:`torus_window_bound`.  T is chosen among ``f * 2 pi / omega_min``,
    ``f in {1/2, 1, 3/2, 2, 3}``, maximizing the estimate ``mu^2 / T^4`` (the quantity the
    route-(d) decay bound grows with); mu is then the largest of ``0.95, 0.8, 0.5`` times the
    grid estimate that the branch and bound validates (rounded down to a rational).
    """
    parsed = trig_terms(w0, t)
    if parsed is None:
        return None
    c0, terms = parsed
    if len(terms) > TRIG_MAX_FREQUENCIES or not c0.is_real:
        return None
    om_min = terms[0][0]
    best = None
    for f in (sp.Rational(1, 2), 1, sp.Rational(3, 2), 2, 3):
        T = f * 2 * sp.pi / om_min
        est = torus_min_estimate(c0, terms, float(T))
        if est > 0 and (best is None or est**2 / float(T) ** 4 > best[0]):
            best = (est**2 / float(T) ** 4, T, est)
    if best is None:
        return None
    _, T, est = best
    for frac in TORUS_MU_FRACTIONS:
        q = rational_down(frac * est, 6)
        mu = sp.Rational(int(q.p), int(q.q))
        if mu > 0 and torus_window_bound(c0, terms, T, mu):
            desc = " + ".join(f"{r} sin({om} t + phi)" for om, r in terms)
            return PEResult(Check(VERIFIED, f"w0 = {c0} + {desc} (trigonometric polynomial, frequencies not "
                                            f"assumed commensurate): int_t^(t+T) w0^2 = G(theta(t)) with theta on "
                                            f"the torus, and min G >= {mu} (ball-arithmetic branch and bound): "
                                            f"mu = {mu}, T = {T} for every t >= 0 (lower bound)"),
                            mu, sp.sympify(T), False, "torus")
    return None


def window_bound_holds(w0: sp.Expr, t: sp.Symbol, T: sp.Expr, mu: sp.Expr) -> bool:
    """Independent re-check of ``int_t^{t+T} w0^2 >= mu`` for all t >= 0 (used by the checker).

    Exact for a constant (``w0^2 T``) and for a periodic w0 when T is a multiple of its
    period; by the torus bound for a trigonometric polynomial; False otherwise.
    """
    w0, T, mu = sp.sympify(w0), sp.sympify(T), sp.sympify(mu)
    if not (T.is_positive and mu.is_positive):
        return False
    if not w0.has(t):
        return bool(sp.simplify(w0**2 * T - mu) >= 0)
    period = period_of(w0, t)
    if period is not None:
        full = sp.simplify(T / period)
        if full.is_Integer and full > 0:
            exact, lower = period_integral(w0, t, period)
            return bool(sp.simplify(full * (lower if exact is None else exact) - mu) >= 0)
    parsed = trig_terms(w0, t)
    if parsed is None or len(parsed[1]) > TRIG_MAX_FREQUENCIES:
        return False
    return torus_window_bound(parsed[0], parsed[1], T, mu)
