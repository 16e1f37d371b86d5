"""The cascade decomposition (4) of the derived closed loop, robot by robot.

x1 = (e_x, e_y) [kinematic, (20)] or (e_x, e_v, e_y) [dynamic, (32)];
x2 = e_th [(17b)] or (e_th, e_w) [(30)]. From the *derived* stack:
f1 := the linearization in x1 of the x1 rows at x1 = 0, x2 = 0 (the paper's f1 is linear),
g := x1 rows - f1, f2 := the x2 rows. So g(t, x1, 0) = 0 is a real check: it fails when
the rows at x2 = 0 are not linear in x1 (e.g. a heading offset dth != 0 leaves
v_L (cos dth - 1), and the origin is then no equilibrium).
Also builds the bound table that :func:`formation_verify.bounds.growth_bound`
needs for (38), with the tree's accumulated gains.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Callable, Mapping, Sequence

import flint
import sympy as sp

from formation_verify.bounds import B_MU, R, S, majorize
from formation_verify.models import RobotModel, get_model
from formation_verify.symbolic import pair as _pair
from formation_verify.symbolic.stacked import Stack, SubstitutionClass, robot
from formation_verify.symbolic.symbols import PAIR, declared_gain_names
from formation_verify.tree import breadth_first

__all__ = ["pair_f1", "pair_f1_rows", "pair_g_rows", "pair_f2_rows", "f1_rows", "g_rows", "f2_rows",
           "bound_table", "deviation_form", "deviation_rows", "pair_deviation_rows", "deviation_atoms",
           "growth_majorant", "GrowthMajorant"]


_DW, _DV = sp.Symbol("dw_L", real=True), sp.Symbol("dv_L", real=True)
_K, _S = sp.Symbol("K", real=True), sp.Symbol("S_", real=True)


@lru_cache(maxsize=None)
def _split(model: RobotModel) -> tuple[tuple[sp.Expr, ...], tuple[sp.Expr, ...], tuple[sp.Expr, ...]]:
    """(f1, g, g in deviation form) of the generic pair, derived once per model."""
    ed = _pair.closed_loop(model)
    x1 = model.x1
    # x2 = 0: the model's x2 vanishes and every w_k = w_0 (induction down the tree)
    x2_zero = {**{s: 0 for s in model.x2}, PAIR.wL: PAIR.w0}
    origin = {s: 0 for s in x1}
    f1, g, dev = [], [], []
    for s in x1:
        row = ed.rhs[s]
        at_x2 = row.xreplace(x2_zero)
        lin = sp.expand(sum(sp.diff(at_x2, x).xreplace(origin) * x for x in x1))
        f1.append(lin)
        g.append(sp.expand(row - lin))
        d = (row - lin).xreplace({PAIR.wL: PAIR.w0 + _DW, PAIR.vL: PAIR.v0 + _DV, PAIR.dth: 0})
        dev.append(sp.expand(d.xreplace({sp.cos(PAIR.e_th): 1 + _K, sp.sin(PAIR.e_th): _S})))
    return tuple(f1), tuple(g), tuple(dev)


def pair_f1(model: str | RobotModel) -> dict[sp.Symbol, sp.Expr]:
    """f1 of the generic pair, x1 symbol -> row: (8)/(20) kinematic, (32) dynamic, derived."""
    model = get_model(model)
    return dict(zip(model.x1, _split(model)[0]))


def pair_f1_rows(model: str | RobotModel) -> list[sp.Expr]:
    """The pair's rows of f1, in the order of the model's x1."""
    return list(_split(get_model(model))[0])


def pair_g_rows(model: str | RobotModel) -> list[sp.Expr]:
    """The pair's rows of g = x1 rows - f1, in the order of the model's x1."""
    return list(_split(get_model(model))[1])


def pair_f2_rows(stack: Stack) -> list[sp.Expr]:
    """The pair's rows of f2: the x2 rows of the pair closed loop (17b)/(30)."""
    cl = stack.pair_closed_loop()
    return [cl[s] for s in stack.robot_model.x2]


def f1_rows(stack: Stack, i: int) -> list[sp.Expr]:
    """Robot i's rows of f1(t, x1): the linear part in x1 of its x1 rows at x2 = 0 (every w_k = w_0).

    Computed once for the generic pair and instantiated for robot i (a renaming).
    """
    return stack.memo(("f1", i), lambda: [stack.instantiate(e, i) for e in _split(stack.robot_model)[0]])


def g_rows(stack: Stack, i: int) -> list[sp.Expr]:
    """Robot i's rows of the interconnection g(t, x) = x1 rows - f1."""
    return stack.memo(("g", i), lambda: [stack.instantiate(e, i) for e in _split(stack.robot_model)[1]])


def f2_rows(stack: Stack, i: int) -> list[sp.Expr]:
    """Robot i's rows of f2(t, x2): (17b) or (30), derived."""
    cl = stack.closed_loop(i)
    return [cl[s] for s in stack.x2(i)]


def _dev(kind: str, k: int) -> sp.Symbol:
    return sp.Symbol(f"d{kind}_{k}", real=True)


def deviation_rows(stack: Stack, i: int) -> list[sp.Expr]:
    """Robot i's g rows with w_L = w_0 + dw_L, v_L = v_0 + dv_L, cos e_th = 1 + K_i, sin e_th = S_i.

    Instantiated from the pair when robot i has no heading offset; otherwise rewritten
    directly (its rows then keep cos(e_th + dth), which no bound of (38) covers).
    """
    if stack.instantiate(PAIR.dth, i) != 0:
        return [deviation_form(g, stack, i) for g in g_rows(stack, i)]
    lead = stack.leader(i)
    extra = {_DW: _dev("w", lead) if lead else 0, _DV: _dev("v", lead) if lead else 0,
             _K: sp.Symbol(f"K_{i}", real=True), _S: sp.Symbol(f"S_{i}", real=True)}
    ren = {**stack.renaming(i), **extra}
    return [e.xreplace(ren) for e in _split(stack.robot_model)[2]]


def deviation_form(expr: sp.Expr, stack: Stack, i: int) -> sp.Expr:
    """Rewrite with w_k = w_0 + dw_k, v_k = v_0 + dv_k, cos e_th = 1 + K, sin e_th = S_."""
    sub = {}
    for k in {i, stack.leader(i)} - {0}:
        r = robot(k)
        sub[r.w] = PAIR.w0 + _dev("w", k)
        sub[r.v] = PAIR.v0 + _dev("v", k)
    r = robot(i)
    out = sp.sympify(expr).xreplace(sub)
    out = out.xreplace({sp.cos(r.e_th): 1 + sp.Symbol(f"K_{i}", real=True), sp.sin(r.e_th): sp.Symbol(f"S_{i}", real=True)})
    return sp.expand(out)


def bound_table(stack: Stack, gains: dict) -> dict[sp.Symbol, sp.Expr]:
    """Majorants of every atom of the deviation form, accumulated down the tree, robot by robot.

    The definition that :func:`growth_majorant` computes in one pass (the proofs use that one;
    this symbolic table is kept as its reference and for inspecting a small tree).

    |w_k - w_0| <= SW_k |x2| and |v_k - v_0| <= SV_k |x1| follow from the one-step
    recursions (15)/(24) by majorizing them in topological order.
    """
    table: dict[sp.Symbol, sp.Expr] = {PAIR.v0: B_MU, PAIR.w0: B_MU}
    for i in stack.robots:
        r = robot(i)
        for s in stack.x1(i):
            table[s] = R
        for s in stack.x2(i):
            table[s] = S
        table[sp.Symbol(f"K_{i}", real=True)] = S  # |cos x - 1| <= |x|
        table[sp.Symbol(f"S_{i}", real=True)] = S  # |sin x| <= |x|
    for k in breadth_first(stack.leaders):
        r = robot(k)
        lead = stack.leader(k)
        defs = stack.velocity_definition(k)
        sub = {robot(lead).w: PAIR.w0 + (_dev("w", lead) if lead else 0),
               robot(lead).v: PAIR.v0 + (_dev("v", lead) if lead else 0)}
        for kind, sym in (("w", r.w), ("v", r.v)):
            base = PAIR.w0 if kind == "w" else PAIR.v0
            dev = sp.expand(defs[sym].xreplace(sub).xreplace(gains) - base)
            table[_dev(kind, k)] = majorize(dev, table)
    return table


# ---------------------------------------------------------------- growth bound (38), linear in n
# Placeholders in pair-level deviation rows: robot i's own w_i - w_0, v_i - v_0 (needed only when
# dth != 0 keeps them), and the majorants of the leader's and the own deviations.
_DWO, _DVO = sp.Symbol("dw_own", real=True), sp.Symbol("dv_own", real=True)
_MW, _MV = sp.Symbol("M_wL", nonnegative=True), sp.Symbol("M_vL", nonnegative=True)
_MWO, _MVO = sp.Symbol("M_w", nonnegative=True), sp.Symbol("M_v", nonnegative=True)
_PLACEHOLDERS = (_MW, _MV, _MWO, _MVO)
_GENS = (R, S, B_MU)


def deviation_atoms(model: RobotModel) -> dict[sp.Symbol, sp.Expr]:
    """The bound table for pair-level deviation rows: the preimage, under every robot's renaming,
    of :func:`bound_table`'s atoms (the leader's/own deviations become the placeholders M_*)."""
    table: dict[sp.Symbol, sp.Expr] = {PAIR.v0: B_MU, PAIR.w0: B_MU, _K: S, _S: S,
                                       _DW: _MW, _DV: _MV, _DWO: _MWO, _DVO: _MVO}
    table.update({s: R for s in model.x1})
    table.update({s: S for s in model.x2})
    return table


def pair_deviation_rows(stack: Stack, cls: SubstitutionClass) -> list[sp.Expr]:
    """The rows of :func:`deviation_rows` for the robots of ``cls``, in pair symbols.

    Robot i's deviation rows are these under sigma_i with dw_L, dv_L -> the leader's dw_k, dv_k,
    dw_own, dv_own -> robot i's, K, S_ -> K_i, S_i (``deviation_rows`` rewrites robot i's own
    rows the same way, symbol for symbol).
    """
    model = stack.robot_model
    if cls.dth is not None and cls.dth == 0:
        rows = _split(model)[2]
        if cls.root_leader:
            rows = tuple(r.xreplace({_DW: 0, _DV: 0}) for r in rows)
        return list(rows)
    sub = {PAIR.w: PAIR.w0 + _DWO, PAIR.v: PAIR.v0 + _DVO}
    if not cls.root_leader:
        sub.update({PAIR.wL: PAIR.w0 + _DW, PAIR.vL: PAIR.v0 + _DV})
    trig = {sp.cos(PAIR.e_th): 1 + _K, sp.sin(PAIR.e_th): _S}
    return [sp.expand(cls.pair(g).xreplace(sub).xreplace(trig)) for g in _split(model)[1]]


# Polynomials in (|x1|, |x2|, b_mu) = (R, S, B_MU) with exact coefficients: {(a, b, c): coeff}.
_Poly = dict


def _number(c: sp.Expr):
    """Exact coefficient: a flint rational when rational (fast), else the sympy number itself."""
    return flint.fmpq(int(c.p), int(c.q)) if c.is_Rational else c


def _padd(acc: _Poly, p: _Poly, scale=1) -> None:
    for m, c in p.items():
        acc[m] = acc.get(m, 0) + scale * c


def _pmul(p: _Poly, q: _Poly) -> _Poly:
    out: _Poly = {}
    for (a1, b1, c1), x in p.items():
        for (a2, b2, c2), y in q.items():
            m = (a1 + a2, b1 + b2, c1 + c2)
            out[m] = out.get(m, 0) + x * y
    return out


def _compile(majorant: sp.Expr) -> list[tuple[object, tuple[int, int, int], tuple[int, ...]]]:
    """A majorant in R, S, B_MU and the placeholders as terms (coeff, gens' exponents, placeholders' exponents)."""
    poly = sp.Poly(majorant, *_GENS, *_PLACEHOLDERS)
    return [(_number(c), m[:3], m[3:]) for m, c in poly.terms()]


def _compose(terms, entries: Sequence[_Poly | None]) -> _Poly | None:
    """Substitute the placeholders' polynomials (None: no bound known) into compiled terms."""
    out: _Poly = {}
    for c, mono, ph in terms:
        part: _Poly = {mono: c}
        for e, entry in zip(ph, entries):
            if e:
                if entry is None:
                    return None
                for _ in range(e):
                    part = _pmul(part, entry)
        _padd(out, part)
    return out


def _to_expr(p: _Poly) -> sp.Expr:
    def num(c):
        return sp.Rational(int(c.p), int(c.q)) if isinstance(c, flint.fmpq) else sp.sympify(c)
    return sp.expand(sp.Add(*(num(c) * R**a * S**b * B_MU**e for (a, b, e), c in p.items() if c != 0)))


@dataclass(frozen=True)
class GrowthMajorant:
    """Sum over every robot's rows of g of their majorants (``total``, in R, S, B_MU), or the
    first row (robot, row index) with a factor outside the bound table (``failed``)."""

    total: sp.Expr | None
    failed: tuple[int, int] | None


def growth_majorant(stack: Stack, gains_of: Callable[[int], Mapping[str, sp.Expr]]) -> GrowthMajorant:
    """The majorant of |g|_1 over the whole tree: what :func:`bound_table` + ``majorize`` of every
    robot's :func:`deviation_rows` + their sum give, in one pass in O(n).

    Robots with the same substitution class and the same gain values have deviation rows
    and recursions that are one pair expression under a one-to-one renaming
    (:func:`pair_deviation_rows`, :func:`formation_verify.proof.rows_identical` for the
    argument); ``majorize`` acts monomial by monomial and factor by factor, so it commutes
    with that renaming. Each such expression is majorized once, with the table entries of
    the leader (|w_L - w_0|, |v_L - v_0|) and of the robot itself as placeholders. Down the
    tree only the entries are propagated: polynomials in (|x1|, |x2|, b_mu) with exact
    numeric coefficients, of a size that does not grow with n; the row majorants are
    accumulated into one such polynomial. ``gains_of(i)``: robot i's gain values by name.
    """
    model = stack.robot_model
    atoms = deviation_atoms(model)
    names = declared_gain_names()
    rec = stack.pair_velocity_recursion()
    groups: dict = {}

    def group(i: int):
        values = gains_of(i)
        gk = tuple(values.get(n) for n in names)
        key = (stack.class_key(i), gk)
        if key not in groups:
            cls = stack.class_of(i)
            gsub = {PAIR.gain(n): v for n, v in zip(names, gk) if v is not None}
            step = {PAIR.wL: PAIR.w0 + _DW, PAIR.vL: PAIR.v0 + _DV} if not cls.root_leader else {}
            recs = []
            for sym, base in ((PAIR.w, PAIR.w0), (PAIR.v, PAIR.v0)):
                dev = sp.expand(cls.pair(rec[sym]).xreplace(step).xreplace(gsub) - base)
                m = majorize(dev, atoms)
                recs.append(None if m is None else _compile(m))
            rows = []
            for d in pair_deviation_rows(stack, cls):
                m = majorize(sp.expand(d.xreplace(gsub)), atoms)
                rows.append(None if m is None else _compile(m))
            groups[key] = (recs, rows)
        return groups[key]

    tw: dict[int, _Poly | None] = {0: {}}
    tv: dict[int, _Poly | None] = {0: {}}
    for k in breadth_first(stack.leaders):
        (rw, rv), _ = group(k)
        lead = stack.leader(k)
        entries = (tw[lead], tv[lead], None, None)  # a recursion never involves the robot's own deviation
        tw[k] = None if rw is None else _compose(rw, entries)
        tv[k] = None if rv is None else _compose(rv, entries)
    total: _Poly = {}
    for i in stack.robots:
        _, rows = group(i)
        lead = stack.leader(i)
        entries = (tw[lead], tv[lead], tw[i], tv[i])
        for j, terms in enumerate(rows):
            part = None if terms is None else _compose(terms, entries)
            if part is None:
                return GrowthMajorant(None, (i, j))
            _padd(total, part)
    return GrowthMajorant(_to_expr(total), None)
