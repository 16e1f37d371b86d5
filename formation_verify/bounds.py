"""Growth bounds for the interconnection term g, eq. (38), and the lemmas they use.

The bound is *derived*, not guessed: :func:`majorize` replaces every factor of a
monomial by an upper bound of its absolute value (triangle inequality), using

* |e| <= |x1| for a component of x1 and |e| <= |x2| for a component of x2,
* |sin x| <= |x| and |cos x - 1| <= |x| (proved by :func:`trig_lemmas`),
* |v_0|, |w_0| <= b_mu (hypothesis (19)),
* |w_k - w_0| <= S_k |x2| and |v_k - v_0| <= T_k |x1| along the tree (from the recursions).

Summing the rows gives |g| <= |g|_1 <= theta1(|x2|) + theta2(|x2|) |x1| with explicit
polynomials theta1, theta2; a superlinear term in |x1| means no such bound exists,
which :func:`superlinear_witness` then proves along a ray.
"""
from __future__ import annotations

import random
from typing import Mapping, Sequence

import sympy as sp

from formation_verify.claims import INCONCLUSIVE, REFUTED, VERIFIED, Check

__all__ = ["S", "R", "B_MU", "majorize", "growth_bound", "theta_check", "superlinear_witness", "trig_lemmas",
           "monotone_nonnegative", "enclosure", "ACCUMBOUNDS_UNSOUND"]

S = sp.Symbol("s", nonnegative=True)      # |x2|
R = sp.Symbol("r", nonnegative=True)      # |x1|
B_MU = sp.Symbol("b_mu", nonnegative=True)  # the bound of (19)


#: Functions on which sympy's AccumBounds arithmetic is not a sound enclosure: it evaluates
#: floor(t) - floor(t/2) over [0, oo) to the number 0, for instance. :func:`enclosure` refuses them;
#: the piecewise enclosure of ``certification.reference`` handles them.
ACCUMBOUNDS_UNSOUND = (sp.floor, sp.ceiling, sp.frac, sp.sign, sp.Heaviside, sp.Min, sp.Max, sp.Abs, sp.Piecewise,
                       sp.DiracDelta, sp.Derivative, sp.Subs)


def enclosure(expr: sp.Expr, x: sp.Symbol, lo=-sp.oo, hi=sp.oo):
    """Interval enclosure of expr for x in [lo, hi] (sympy AccumBounds: sound, maybe loose), or None.

    None when ``expr`` contains a function of :data:`ACCUMBOUNDS_UNSOUND` (no enclosure is claimed).
    """
    expr = sp.sympify(expr)
    if expr.has(*ACCUMBOUNDS_UNSOUND):
        return None
    val = expr.subs(x, sp.AccumBounds(lo, hi))
    if isinstance(val, sp.AccumBounds):
        return val.min, val.max
    if val.is_number:
        return val, val
    return None


def monotone_nonnegative(f: sp.Expr, x: sp.Symbol, *, label: str) -> Check:
    """f(x) >= 0 for x >= 0, by f(0) = 0 and f'(x) >= 0 on [0, oo) (interval enclosure).

    If the derivative cannot be shown non-negative, a numeric search for x with
    f(x) < 0 decides ``refuted``; otherwise the lemma is ``inconclusive``.
    """
    f0 = sp.simplify(f.subs(x, 0))
    box = enclosure(sp.diff(f, x), x, 0, sp.oo)
    if f0 == 0 and box is not None and box[0].is_nonnegative:
        return Check(VERIFIED, f"{label}: f(0) = 0 and f'(x) in [{box[0]}, {box[1]}] for x >= 0")
    for k in range(1, 200):
        xv = sp.Rational(k, 20)
        val = sp.N(f.subs(x, xv), 30)
        if val < 0:
            return Check(REFUTED, f"{label}: f({xv}) = {sp.N(val, 6)} < 0", residual=val,
                         witness={str(x): str(xv)})
    return Check(INCONCLUSIVE, f"{label}: f(0) = {f0}, derivative enclosure {box} not >= 0")


def trig_lemmas() -> list[tuple[str, Check]]:
    """|sin x| <= |x| and |cos x - 1| <= |x| for real x, step by step.

    (a) x - sin x >= 0 and x + sin x >= 0 for x >= 0 (monotone, derivative 1 -+ cos x in [0, 2]);
        sin is odd, so |sin x| <= |x| for all real x.
    (b) 1 - cos x = 2 sin(x/2)^2 <= 2 |sin(x/2)| <= |x|, using |sin| <= 1 and (a).
    """
    x = sp.Symbol("x", real=True)
    out = [("sin-upper", monotone_nonnegative(x - sp.sin(x), x, label="x - sin x >= 0")),
           ("sin-lower", monotone_nonnegative(x + sp.sin(x), x, label="x + sin x >= 0"))]
    odd = sp.simplify(sp.sin(-x) + sp.sin(x)) == 0
    out.append(("sin-odd", Check(VERIFIED if odd else REFUTED, "sin(-x) = -sin(x)")))
    half = sp.simplify(sp.expand_trig(1 - sp.cos(x) - 2 * sp.sin(x / 2) ** 2)) == 0
    out.append(("cos-half-angle", Check(VERIFIED if half else REFUTED, "1 - cos x - 2 sin(x/2)^2 = 0")))
    box = enclosure(sp.sin(x / 2), x)
    ok = box is not None and box[0] >= -1 and box[1] <= 1
    out.append(("sin-bounded", Check(VERIFIED if ok else INCONCLUSIVE, f"sin(x/2) in [{box[0]}, {box[1]}]")))
    return out


def majorize(expr: sp.Expr, atoms: Mapping[sp.Symbol, sp.Expr]) -> sp.Expr | None:
    """An upper bound of |expr| as a polynomial with non-negative coefficients, or None.

    ``expr`` is expanded into monomials; each factor must be a number or a symbol of
    ``atoms`` (raised to a power), whose majorant it is replaced by.
    """
    terms = []
    for term in sp.Add.make_args(sp.expand(expr)):
        factors = []
        for factor in sp.Mul.make_args(term):
            base, exp = factor.as_base_exp()
            if factor.is_number:
                factors.append(sp.Abs(factor))
            elif base in atoms and exp.is_Integer and exp > 0:
                factors.append(atoms[base] ** exp)
            else:
                return None
        terms.append(sp.Mul(*factors))
    return sp.expand(sp.Add(*terms))


def growth_bound(rows: Sequence[sp.Expr], atoms: Mapping[sp.Symbol, sp.Expr]) -> tuple[Check, sp.Expr | None, sp.Expr | None]:
    """(38) for the rows of g: explicit theta1(s), theta2(s), or the reason there are none."""
    majorants = []
    for k, row in enumerate(rows):
        m = majorize(row, atoms)
        if m is None:
            return Check(INCONCLUSIVE, f"row {k} of g has a factor outside the bound table: {sp.sstr(row)}"), None, None
        majorants.append(m)
    return theta_check(sp.Add(*majorants))  # one Add: summing in a loop re-flattens, O(n^2)


def theta_check(majorant: sp.Expr) -> tuple[Check, sp.Expr | None, sp.Expr | None]:
    """(38) from the summed majorant of the rows of g (a polynomial in |x1| = r, |x2| = s, b_mu):
    theta1 = its part of degree 0 in r, theta2 = its coefficient of r; degree > 1 in r or
    theta1(0) != 0 means no such bound."""
    poly = sp.Poly(majorant, R)
    if poly.degree() > 1:
        return Check(INCONCLUSIVE, f"the majorant has degree {poly.degree()} in |x1|"), None, None
    theta1 = sp.expand(poly.coeff_monomial(1))
    theta2 = sp.expand(poly.coeff_monomial(R)) if poly.degree() == 1 else sp.Integer(0)
    if sp.simplify(theta1.subs(S, 0)) != 0:
        return Check(REFUTED, f"theta1(0) = {theta1.subs(S, 0)} != 0: g does not vanish with x2"), theta1, theta2
    return (Check(VERIFIED, f"|g| <= theta1(|x2|) + theta2(|x2|)|x1| with theta1(s) = {sp.sstr(theta1)}, "
                            f"theta2(s) = {sp.sstr(theta2)}"), theta1, theta2)


def superlinear_witness(rows: Sequence[sp.Expr], x1: Sequence[sp.Symbol], x2: Sequence[sp.Symbol],
                        fixed: Mapping[sp.Symbol, sp.Expr] | None = None, seed: int = 1) -> Check:
    """Refute (38) along a ray: with x2 and the signals fixed, |g(lambda u)| / lambda -> oo.

    Any continuous theta1, theta2 give |g| <= theta1(|x2|) + theta2(|x2|) lambda |u| along
    the ray, so an unbounded ratio proves that no such functions exist.
    """
    rng = random.Random(seed)
    lam = sp.Symbol("lambda", positive=True)
    point = {s: sp.Rational(rng.randint(1, 9), 10) for s in x2}
    point.update({s: lam * sp.Rational(rng.randint(1, 9), 7) for s in x1})
    point.update(fixed or {})
    rest = set().union(*(sp.sympify(r).free_symbols for r in rows)) - set(point) - {lam}
    point.update({s: sp.Rational(rng.randint(1, 9), 5) for s in rest})
    sq = sum((sp.sympify(r).xreplace(point)) ** 2 for r in rows)
    ratio = sp.limit(sq / lam**2, lam, sp.oo)
    if ratio == sp.oo:
        return Check(REFUTED, "no theta1, theta2 exist: along x1 = lambda*u with x2 fixed, "
                              "|g|/|x1| -> oo", witness={str(k): str(v) for k, v in point.items()})
    return Check(INCONCLUSIVE, f"|g|^2/lambda^2 -> {ratio} along the ray tried")
