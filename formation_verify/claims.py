"""Claims about the paper and the generic checks that decide them.

A :class:`Claim` is one printed statement (transcribed literally), the equation
numbers it concerns, a verdict and its evidence. The checks here are exact
(sympy); a verdict is only ``verified`` when a residual simplifies to zero or a
sign is decided by sympy's assumptions, ``refuted`` only with a shown non-zero
residual or counterexample, and ``inconclusive`` whenever sympy cannot decide.
"""
from __future__ import annotations

import html
import random
from dataclasses import dataclass, field, replace
from enum import Enum
from itertools import combinations
from typing import Any, Iterable, Mapping, Sequence

import sympy as sp

from formation_verify.symbolic.latex import latex

__all__ = [
    "Verdict", "VERIFIED", "REFUTED", "CONDITIONAL", "INCONCLUSIVE", "VERDICTS",
    "Check", "BoundCheck", "GrowthCheck", "Claim", "claim",
    "identical", "independent_of", "vanishes", "positive_definite", "negative_definite",
    "negative_semidefinite", "hurwitz", "all_positive", "identity_conditions",
]


class Verdict(str, Enum):
    """The outcome of a check or claim; a ``str`` whose value is what tables and JSON show.

    ``Verdict.VERIFIED == "verified"``, ``str()``/``format()`` give the bare value, and
    ``json.dumps`` writes ``"verified"``: files and printed output are exactly as with
    plain strings, while code compares against the members.
    """

    VERIFIED = "verified"
    REFUTED = "refuted"
    CONDITIONAL = "conditional"
    INCONCLUSIVE = "inconclusive"

    def __str__(self) -> str:
        return self.value

    __format__ = str.__format__


# module-level aliases, the names the rest of the package uses
VERIFIED = Verdict.VERIFIED
REFUTED = Verdict.REFUTED
CONDITIONAL = Verdict.CONDITIONAL
INCONCLUSIVE = Verdict.INCONCLUSIVE
VERDICTS: tuple[Verdict, ...] = tuple(Verdict)


def _verdict(value: Any, what: str) -> Verdict:
    try:
        return Verdict(value)
    except ValueError:
        raise ValueError(f"{what}unknown verdict {value!r}") from None


def _text(obj: Any) -> str | None:
    if obj is None:
        return None
    if isinstance(obj, str):
        return obj
    return one_line(obj)


def one_line(obj: Any) -> str:
    """A sympy object (matrices included) as one line of text."""
    if isinstance(obj, sp.MatrixBase):
        obj = obj.tolist()
    return " ".join(sp.sstr(obj).split())


@dataclass(frozen=True)
class Check:
    """The outcome of one generic check, before it is attached to a printed statement.

    ``verdict`` is a :class:`Verdict` (a plain string such as ``"verified"`` is coerced);
    ``residual``/``witness`` back a refutation, ``condition`` states when a conditional
    identity holds. Subclasses carry a check's payload (:class:`BoundCheck`, :class:`GrowthCheck`).
    """

    verdict: Verdict
    evidence: str
    residual: Any = None
    condition: str | None = None
    witness: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "verdict", _verdict(self.verdict, ""))

    @property
    def holds(self) -> bool:
        return self.verdict is Verdict.VERIFIED


@dataclass(frozen=True)
class BoundCheck(Check):
    """A check that establishes an explicit bound, e.g. sup|v0| of (19): ``bound`` is its value.

    The typed form of a ``(Check, bound)`` pair: ``bound`` is given exactly when the verdict
    is verified, and is ``None`` otherwise.
    """

    bound: Any = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if (self.bound is not None) != self.holds:
            raise ValueError(f"a {self.verdict} bound check {'must' if self.holds else 'cannot'} carry a bound")


@dataclass(frozen=True)
class GrowthCheck(Check):
    """The linear growth condition (38), ``|g(t, x1, x2)| <= (theta1 + theta2 |x1|) |x2|``.

    The typed form of a ``(Check, theta1, theta2)`` triple: ``theta1``, ``theta2`` are given
    exactly when the verdict is verified. ``superlinear`` is the stable flag for "a term of
    g grows faster than linearly in x2, so no (38) bound exists" (logic tests the flag,
    never the evidence text).
    """

    theta1: Any = None
    theta2: Any = None
    superlinear: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        given = (self.theta1 is not None, self.theta2 is not None)
        if given != (self.holds, self.holds):
            raise ValueError(f"a {self.verdict} growth check {'must' if self.holds else 'cannot'} "
                             "carry theta1 and theta2")
        if self.superlinear and self.holds:
            raise ValueError("a verified growth check cannot be superlinear")


@dataclass(frozen=True)
class Claim:
    """A printed statement of the paper with its verdict and evidence.

    ``correction`` is the corrected statement for a refuted or conditional claim and
    ``correction_verified`` says whether the tool verified that correction itself.
    ``expressions`` gives API users the sympy objects behind the verdict.
    """

    id: str
    equations: tuple[str, ...]
    statement: str
    verdict: Verdict
    evidence: str
    residual: str | None = None
    condition: str | None = None
    correction: str | None = None
    correction_verified: bool | None = None
    assumptions: tuple[str, ...] = ()
    expressions: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "verdict", _verdict(self.verdict, f"claim {self.id}: "))

    @property
    def decided(self) -> bool:
        """Verified, or refuted/conditional with a correction the tool verified.

        A refuted hypothesis of the user's own set-up (no correction) is not decided
        in this sense: ``prove`` then exits with status 1 and names it.
        """
        if self.verdict == VERIFIED:
            return True
        return self.verdict in (REFUTED, CONDITIONAL) and bool(self.correction_verified)

    def _fields(self) -> list[tuple[str, str]]:
        rows = [("statement", self.statement), ("evidence", self.evidence)]
        for name in ("residual", "condition", "correction"):
            if getattr(self, name) is not None:
                rows.append((name, getattr(self, name)))
        if self.correction is not None:
            rows.append(("correction verified", "yes" if self.correction_verified else "no"))
        if self.assumptions:
            rows.append(("assumptions", ", ".join(self.assumptions)))
        return rows

    def _repr_html_(self) -> str:
        """A notebook view: verdict, statement, full evidence, and the sympy expressions as LaTeX."""
        head = (f"<b>{html.escape(self.id)}</b> {html.escape(' '.join(self.equations))}: "
                f"<b>{html.escape(self.verdict.value)}</b>")
        rows = "".join(f"<tr><th style='text-align:left'>{html.escape(k)}</th><td style='text-align:left'>"
                       f"{html.escape(str(v))}</td></tr>" for k, v in self._fields())
        rows += "".join(f"<tr><th style='text-align:left'>{html.escape(str(k))}</th><td style='text-align:left'>"
                        f"$${latex(v)}$$</td></tr>" for k, v in self.expressions.items())
        return f"<div>{head}<table>{rows}</table></div>"

    def _repr_latex_(self) -> str:
        """The claim in LaTeX: a header line, then each sympy expression behind the verdict."""
        def text(value: str) -> str:
            return r"\text{" + "".join(_LATEX_ESCAPES.get(ch, ch) for ch in value) + "}"

        lines = [text(f"{self.id} {' '.join(self.equations)}: {self.verdict.value}")]
        lines += [text(f"{k}: ") + latex(v) for k, v in self.expressions.items()]
        return "$\\displaystyle \\begin{array}{l}" + r" \\ ".join(lines) + r"\end{array}$"

    def as_json(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "equations": list(self.equations),
            "statement": self.statement,
            "verdict": self.verdict.value,
            "evidence": self.evidence,
            "residual": self.residual,
            "condition": self.condition,
            "correction": self.correction,
            "correction_verified": self.correction_verified,
            "assumptions": list(self.assumptions),
        }


#: Characters that \\text{} needs escaped in :meth:`Claim._repr_latex_`.
_LATEX_ESCAPES = {"_": r"\_", "%": r"\%", "&": r"\&", "#": r"\#", "$": r"\$", "{": r"\{", "}": r"\}",
                  "^": r"\^{}", "~": r"\~{}", "\\": r"\textbackslash{}"}


def claim(id: str, equations: Sequence[str], statement: str, check: Check, *,
          correction: str | None = None, correction_check: Check | None = None,
          assumptions: Sequence[str] = (), expressions: Mapping[str, Any] | None = None,
          evidence: str | None = None) -> Claim:
    """Attach a check to a printed statement.

    A correction is only kept for a claim that is not verified; its own check decides
    ``correction_verified``. A refuted claim without a correction (typically a
    hypothesis that the user's set-up fails, e.g. a non-positive gain) stays refuted
    but is not *decided* in the sense of the exit status.
    """
    verdict = check.verdict
    corr, corr_ok = None, None
    ev = evidence or check.evidence
    if verdict in (REFUTED, CONDITIONAL):
        if correction is not None:
            corr = correction
            corr_ok = correction_check is not None and correction_check.holds
            if correction_check is not None and not corr_ok:
                ev = f"{ev}; correction NOT verified: {correction_check.evidence}"
    ev = " ".join(str(ev).split())
    return Claim(id, tuple(equations), statement, verdict, ev, _text(check.residual), check.condition,
                 corr, corr_ok, tuple(assumptions), dict(expressions or {}))


# --------------------------------------------------------------------------- helpers

def _simplify(expr):
    if isinstance(expr, sp.MatrixBase):
        return expr.applyfunc(_simplify)
    e = sp.expand(sp.expand_trig(sp.sympify(expr)))
    if e == 0:
        return e
    return sp.simplify(e)


def _is_zero(expr) -> bool:
    if isinstance(expr, sp.MatrixBase):
        return all(x == 0 for x in expr)
    return expr == 0


def _witness(residual, rng: random.Random, tries: int = 12) -> dict | None:
    """A rational point where the residual is numerically far from 0 (50 digits), or None."""
    exprs = list(residual) if isinstance(residual, sp.MatrixBase) else [residual]
    syms = sorted(set().union(*(sp.sympify(e).free_symbols for e in exprs)), key=str)
    for _ in range(tries):
        point = {}
        for s in syms:
            lo = 0 if s.is_positive or s.is_nonnegative else -3
            val = sp.Rational(rng.randint(1, 29), 7) if lo == 0 else sp.Rational(rng.randint(-21, 21), 7)
            point[s] = val
        for e in exprs:
            value = sp.N(sp.sympify(e).xreplace(point), 50)
            if value.is_number and value.is_finite is not False and abs(value) > sp.Float("1e-30"):
                return {str(k): str(v) for k, v in point.items()} | {"value": str(sp.N(value, 8))}
    return None


def identity_conditions(residual: sp.Expr, free: Iterable[sp.Symbol]) -> list[sp.Expr]:
    """Coefficient equations that make ``residual`` vanish identically in the ``free`` variables.

    The residual is reduced to a polynomial in the free variables and in cos(x), sin(x)
    of the free variables, with sin(x)**2 replaced by 1 - cos(x)**2; those monomials
    are linearly independent functions, so the residual is identically zero **iff**
    every returned coefficient is zero.
    """
    free = list(free)
    r = sp.expand(sp.expand_trig(residual))
    trig = {s: (sp.cos(s), sp.sin(s)) for s in free if r.has(sp.cos(s)) or r.has(sp.sin(s))}
    for s, (c, sn) in trig.items():
        r = sp.expand(r.subs(sn**2, 1 - c**2))
        # odd powers of sin: sin**3 = sin (1 - cos**2), repeat until only degree <= 1 remains
        for _ in range(4):
            r = sp.expand(r.replace(lambda e: e.is_Pow and e.base == sn and e.exp.is_Integer and e.exp > 1,
                                    lambda e: sn ** (e.exp - 2) * (1 - c**2)))
    gens = [s for s in free if r.has(s) and s not in trig] + [g for pair in trig.values() for g in pair]
    if not gens:
        return [sp.simplify(r)] if r != 0 else []
    try:
        poly = sp.Poly(r, *gens)
    except sp.PolynomialError:
        return [sp.simplify(r)]
    coeffs = [sp.simplify(c) for c in poly.coeffs()]
    return [c for c in coeffs if c != 0]


# --------------------------------------------------------------------------- the checks

def identical(printed, derived, *, free: Iterable[sp.Symbol] = (), label: str = "printed - derived",
              seed: int = 0) -> Check:
    """Is ``printed`` identical to ``derived`` (scalars or matrices of equal shape)?

    verified: the residual simplifies to 0. Otherwise, with ``free`` the variables in
    which the identity must hold (states and signals), the residual's coefficients
    give the exact condition on the remaining parameters: ``conditional`` when that
    condition can hold, ``refuted`` when it cannot or when no parameters are left.
    A non-zero residual is always backed by a numeric witness (50 digits).
    """
    if isinstance(printed, sp.MatrixBase) or isinstance(derived, sp.MatrixBase):
        printed, derived = sp.Matrix(printed), sp.Matrix(derived)
        if printed.shape != derived.shape:
            return Check(REFUTED, f"shapes differ: printed {printed.shape}, derived {derived.shape}",
                         residual=f"shape {printed.shape} vs {derived.shape}")
    residual = _simplify(sp.sympify(printed) - sp.sympify(derived))
    if _is_zero(residual):
        return Check(VERIFIED, f"{label} simplifies to 0", residual=0)
    witness = _witness(residual, random.Random(seed))
    if witness is None:
        return Check(INCONCLUSIVE, f"{label} = {one_line(residual)} did not simplify to 0, "
                                   "but no non-zero witness was found", residual=residual)
    entries = list(residual) if isinstance(residual, sp.MatrixBase) else [residual]
    free = list(free)
    conds = []
    for e in entries:
        conds.extend(identity_conditions(e, free) if free else [e])
    params = sorted(set().union(*(c.free_symbols for c in conds)) - set(free), key=str) if conds else []
    if conds and params and all(c.free_symbols <= set(params) for c in conds):
        try:
            solutions = sp.solve(conds, params, dict=True)
        except (NotImplementedError, ValueError):
            solutions = None
        cond_text = " and ".join(f"{sp.sstr(c)} = 0" for c in dict.fromkeys(conds))
        if solutions:
            sol = "; ".join(", ".join(f"{k} = {v}" for k, v in s.items()) for s in solutions)
            return Check(CONDITIONAL, f"{label} = {one_line(residual)}; holds for every state iff "
                                      f"{cond_text} (solution: {sol})", residual=residual,
                         condition=f"{cond_text} (solution: {sol})", witness=witness)
        if solutions == []:
            return Check(REFUTED, f"{label} = {one_line(residual)}; the condition {cond_text} has no "
                                  "admissible solution", residual=residual, witness=witness)
    return Check(REFUTED, f"{label} = {one_line(residual)} != 0 (e.g. {witness})", residual=residual,
                 witness=witness)


def independent_of(expr, variables: Iterable[sp.Symbol], *, label: str = "expression") -> Check:
    """Does ``expr`` (after simplification) not depend on any of ``variables``?"""
    variables = set(variables)
    simp = _simplify(sp.sympify(expr) if not isinstance(expr, sp.MatrixBase) else expr)
    found = sorted(simp.free_symbols & variables, key=str)
    if not found:
        return Check(VERIFIED, f"{label} is free of {', '.join(sorted(map(str, variables)))}")
    grads = {str(v): sp.sstr(sp.diff(simp, v)) for v in found}
    return Check(REFUTED, f"{label} depends on {', '.join(map(str, found))}: derivatives {grads}",
                 residual=grads)


def vanishes(expr, at: Mapping[sp.Symbol, Any], *, label: str = "expression") -> Check:
    """Is ``expr`` identically zero once ``at`` is substituted (e.g. Psi(t, x1, 0) == 0)?"""
    sub = expr.subs(at)
    zero = sp.zeros(*sub.shape) if isinstance(sub, sp.MatrixBase) else 0
    # must vanish for every value of every remaining symbol: no parameter is free to adjust
    return identical(sub, zero, free=sorted(sp.sympify(sub).free_symbols, key=str),
                     label=f"{label} at {', '.join(f'{k}={v}' for k, v in at.items())}")


def all_positive(values: Mapping[str, Any], *, label: str = "") -> Check:
    """Is every value positive? (sympy's assumption system decides; None -> inconclusive)."""
    bad, unknown = [], []
    for name, val in values.items():
        p = sp.sympify(val).is_positive
        if p is False:
            bad.append(f"{name} = {val}")
        elif p is None:
            unknown.append(name)
    if bad:
        return Check(REFUTED, f"not positive: {', '.join(bad)}", residual=", ".join(bad))
    if unknown:
        return Check(INCONCLUSIVE, f"sign undecided for {', '.join(unknown)}")
    return Check(VERIFIED, f"{label or 'all'} > 0 ({len(values)} values)")


def _sign_of(expr) -> bool | None:
    e = sp.simplify(sp.sympify(expr))
    return e.is_positive


def positive_definite(M: sp.Matrix, *, label: str = "P") -> Check:
    """Sylvester's criterion: every leading principal minor of the symmetric M is positive."""
    M = sp.Matrix(M)
    if not _is_zero(_simplify(M - M.T)):
        return Check(REFUTED, f"{label} is not symmetric", residual=_simplify(M - M.T))
    for k in range(1, M.shape[0] + 1):
        minor = sp.factor(M[:k, :k].det())
        sign = _sign_of(minor)
        if sign is False:
            return Check(REFUTED, f"leading minor {k} of {label} is {sp.sstr(minor)}, not > 0", residual=minor)
        if sign is None:
            return Check(INCONCLUSIVE, f"sign of leading minor {k} of {label} = {sp.sstr(minor)} undecided")
    return Check(VERIFIED, f"{label} > 0: all {M.shape[0]} leading minors positive")


def negative_definite(M: sp.Matrix, *, label: str = "M") -> Check:
    """M < 0, i.e. -M positive definite (Sylvester)."""
    out = positive_definite(-sp.Matrix(M), label=f"-({label})")
    ev = out.evidence.replace(f"-({label}) > 0", f"{label} < 0")
    return replace(out, evidence=ev)


def negative_semidefinite(M: sp.Matrix, *, label: str = "M") -> Check:
    """M <= 0: every principal minor of -M is non-negative."""
    N = -sp.Matrix(M)
    n = N.shape[0]
    for k in range(1, n + 1):
        for idx in combinations(range(n), k):
            minor = sp.factor(N.extract(list(idx), list(idx)).det())
            nn = sp.simplify(minor).is_nonnegative
            if nn is False:
                return Check(REFUTED, f"principal minor {idx} of -({label}) is {sp.sstr(minor)} < 0", residual=minor)
            if nn is None:
                return Check(INCONCLUSIVE, f"sign of principal minor {idx} of -({label}) undecided")
    return Check(VERIFIED, f"{label} <= 0: all principal minors of -({label}) non-negative")


def hurwitz_determinants(poly: sp.Poly) -> list[sp.Expr]:
    """The Hurwitz determinants of a monic polynomial (Routh-Hurwitz criterion)."""
    a = poly.all_coeffs()
    a = [sp.simplify(c / a[0]) for c in a]
    n = len(a) - 1
    coef = lambda k: a[k] if 0 <= k <= n else 0  # noqa: E731
    H = sp.Matrix(n, n, lambda r, c: coef(2 * c - r + 1))
    return [sp.factor(H[:k, :k].det()) for k in range(1, n + 1)]


def hurwitz(M: sp.Matrix, *, label: str = "A", free: Iterable[sp.Symbol] = ()) -> Check:
    """Is the (constant) matrix M Hurwitz? Routh-Hurwitz on its characteristic polynomial.

    verified when every Hurwitz determinant is positive under the symbols' assumptions;
    ``conditional`` when they are positive exactly under a condition that sympy states.
    """
    s = sp.Symbol("s")
    cp = sp.Matrix(M).charpoly(s)
    dets = hurwitz_determinants(cp)
    undecided = []
    for k, d in enumerate(dets, 1):
        sign = _sign_of(d)
        if sign is False:
            return Check(REFUTED, f"Hurwitz determinant {k} of {label} is {sp.sstr(d)}, not > 0 "
                                  f"(char. poly {sp.sstr(cp.as_expr())})", residual=d)
        if sign is None:
            undecided.append(d)
    if not undecided:
        return Check(VERIFIED, f"{label} Hurwitz: char. poly {sp.sstr(cp.as_expr())}, "
                               f"all {len(dets)} Hurwitz determinants > 0")
    # drop factors that are positive anyway: c3*c4**2*w_0**2 > 0 reads w_0**2 > 0
    reduced = [sp.Mul(*[f for f in sp.Mul.make_args(sp.factor(d)) if f.is_positive is not True]) for d in undecided]
    cond = " and ".join(f"{sp.sstr(d)} > 0" for d in reduced)
    return Check(CONDITIONAL, f"{label} Hurwitz iff {cond} (char. poly {sp.sstr(cp.as_expr())})",
                 condition=cond, residual=undecided)
