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

from functools import lru_cache

import sympy as sp

from formation_verify.bounds import B_MU, R, S, majorize
from formation_verify.models import RobotModel, get_model
from formation_verify.symbolic import pair as _pair
from formation_verify.symbolic.stacked import Stack, robot
from formation_verify.symbolic.symbols import PAIR
from formation_verify.tree import breadth_first

__all__ = ["pair_f1", "f1_rows", "g_rows", "f2_rows", "bound_table", "deviation_form", "deviation_rows"]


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
    """Majorants of every atom of the deviation form, accumulated down the tree.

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
