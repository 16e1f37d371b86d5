"""Numeric layer: sympy -> CasADi translation and the per-robot CasADi Functions.

Every CasADi Function here is *translated* from the sympy derivation in
:mod:`formation_verify.symbolic` (models (1)/(22), errors (2)/(13), controllers
(15)/(26), closed loops (16)/(27)); no equation is typed in a second time. The only
definitions written here are the error definition (13) rotated by (2) (with the
rotation matrix taken from :func:`~formation_verify.symbolic.pair.frame_rotation`)
and the velocity errors (24), both *definitions* of the paper, not results.

The n-robot closed loop :func:`formation_rhs` is composed from calls of the
per-robot Functions along the tree (mapped over each depth level), so its graph
grows linearly with n and no symbolic expression grows with the depth of the tree.
"""
from __future__ import annotations

import math
import operator
from fractions import Fraction
from functools import lru_cache, reduce
from typing import Any, Callable, Mapping, Sequence, Union

import casadi as ca
import sympy as sp

from formation_verify.errors import FormationVerifyError, SpecError
from formation_verify.spec import Formation
from formation_verify.symbolic import pair as _pair
from formation_verify.symbolic.models import unicycle
from formation_verify.symbolic.symbols import PAIR, t as T_SYMBOL

__all__ = [
    "TranslationError",
    "SUPPORTED_FUNCTIONS",
    "MODELS",
    "STATE_NAMES",
    "PARAMETER_NAMES",
    "to_casadi",
    "pair_error_function",
    "kinematic_controller_function",
    "dynamic_controller_function",
    "kinematic_plant_function",
    "dynamic_plant_function",
    "kinematic_error_function",
    "dynamic_error_function",
    "formation_rhs",
]

Casadi = Union[ca.SX, ca.MX]
P = PAIR


class TranslationError(FormationVerifyError, ValueError):
    """A sympy expression that :func:`to_casadi` cannot translate faithfully."""


#: sympy function class -> CasADi function, all of one argument.
_UNARY: dict[type, Callable[[Any], Any]] = {
    sp.sin: ca.sin, sp.cos: ca.cos, sp.tan: ca.tan, sp.exp: ca.exp, sp.log: ca.log,
    sp.Abs: ca.fabs, sp.tanh: ca.tanh, sp.sinh: ca.sinh, sp.cosh: ca.cosh, sp.atan: ca.atan,
    sp.asin: ca.asin, sp.acos: ca.acos, sp.sign: ca.sign, sp.floor: ca.floor,
}
#: n-ary sympy functions folded with a binary CasADi function.
_FOLD: dict[type, Callable[[Any, Any], Any]] = {sp.Min: ca.fmin, sp.Max: ca.fmax}
#: Names of everything :func:`to_casadi` accepts besides symbols and numbers.
SUPPORTED_FUNCTIONS: tuple[str, ...] = tuple(
    sorted(f.__name__ for f in (*_UNARY, *_FOLD))) + ("Add", "Mul", "Pow", "sqrt", "pi", "E")

#: The two closed loops: (1) + (15) and (22) + (26).
MODELS = ("kinematic", "dynamic")
#: Per-robot global state of :func:`formation_rhs`.
STATE_NAMES: dict[str, tuple[str, ...]] = {
    "kinematic": ("x", "y", "th"),
    "dynamic": ("x", "y", "th", "v", "w"),
}
#: Per-robot parameters of :func:`formation_rhs`: offsets of (13), then gains.
PARAMETER_NAMES: dict[str, tuple[str, ...]] = {
    "kinematic": ("dx", "dy", "dth", "c1", "c2"),
    "dynamic": ("dx", "dy", "dth", "c3", "c4", "c5", "c6", "m", "j"),
}


# -- translation ---------------------------------------------------------------------
def _number(expr: sp.Expr) -> float:
    if isinstance(expr, sp.Integer):
        return float(int(expr))
    if isinstance(expr, sp.Rational):
        return float(Fraction(int(expr.p), int(expr.q)))  # correctly rounded
    if isinstance(expr, sp.Float):
        return float(expr)
    raise TranslationError(f"unsupported number {expr!r} (only real finite numbers translate)")


def _power(base: Any, exponent: sp.Expr) -> Any:
    if isinstance(exponent, sp.Integer):
        n = int(exponent)
        if n >= 0:
            return base ** n
        return 1 / (base ** -n)
    if isinstance(exponent, sp.Rational):
        if exponent == sp.Rational(1, 2):
            return ca.sqrt(base)
        if exponent == sp.Rational(-1, 2):
            return 1 / ca.sqrt(base)
        return ca.power(base, _number(exponent))  # real only for base >= 0
    raise TranslationError(
        f"unsupported exponent {exponent} (only integer and rational exponents translate)")


def _translate(expr: sp.Basic, mapping: Mapping[sp.Basic, Any], memo: dict) -> Any:
    if expr in memo:
        return memo[expr]
    if expr in mapping:
        out = mapping[expr]
    elif expr.is_Symbol:
        raise TranslationError(f"symbol {expr} has no entry in the mapping")
    elif expr is sp.pi:
        out = math.pi
    elif expr is sp.E:
        out = math.e
    elif expr.is_Number:
        out = _number(expr)
    elif isinstance(expr, sp.Add):
        out = reduce(operator.add, (_translate(a, mapping, memo) for a in expr.args))
    elif isinstance(expr, sp.Mul):
        out = reduce(operator.mul, (_translate(a, mapping, memo) for a in expr.args))
    elif isinstance(expr, sp.Pow):
        out = _power(_translate(expr.base, mapping, memo), expr.exp)
    elif type(expr) in _UNARY and len(expr.args) == 1:
        out = _UNARY[type(expr)](_translate(expr.args[0], mapping, memo))
    elif type(expr) in _FOLD:
        out = reduce(_FOLD[type(expr)], (_translate(a, mapping, memo) for a in expr.args))
    else:
        raise TranslationError(
            f"cannot translate {type(expr).__name__} ({expr}); supported: "
            f"{', '.join(SUPPORTED_FUNCTIONS)}, numbers and mapped symbols")
    memo[expr] = out
    return out


def to_casadi(expr: Any, mapping: Mapping[sp.Basic, Casadi]) -> Any:
    """Translate a sympy expression (or Matrix) into a CasADi expression.

    Parameters
    ----------
    expr : sympy.Expr or sympy.MatrixBase
        Built from mapped symbols, numbers, ``pi``, ``E``, ``Add``, ``Mul``, ``Pow``
        with an integer or rational exponent, and the functions in
        :data:`SUPPORTED_FUNCTIONS`.  Rationals become the correctly rounded double.
    mapping : dict
        sympy symbol (or any sub-expression, e.g. an applied function ``x(t)``) ->
        CasADi SX/MX.  Matched before anything else.

    Returns
    -------
    casadi.SX or casadi.MX or float
        A float when ``expr`` is a number; a Matrix gives a CasADi matrix of its shape
        (needs at least one symbolic entry).

    Raises
    ------
    TranslationError
        For an unmapped symbol, a symbolic or float exponent, a complex or infinite
        number, or any function outside :data:`SUPPORTED_FUNCTIONS`.
    """
    memo: dict = {}
    if isinstance(expr, sp.MatrixBase):
        rows = [[_translate(sp.sympify(expr[r, c]), mapping, memo) for c in range(expr.cols)]
                for r in range(expr.rows)]
        return ca.vertcat(*[ca.horzcat(*row) for row in rows])
    return _translate(sp.sympify(expr), mapping, memo)


# -- per-robot Functions -----------------------------------------------------------
def _function(name: str, inputs: Sequence[tuple[str, Sequence[sp.Symbol]]],
              outputs: Sequence[tuple[str, Sequence[sp.Expr]]]) -> ca.Function:
    """An SX Function with named vector inputs (one sympy symbol per entry)."""
    mapping: dict[sp.Basic, ca.SX] = {}
    args = []
    for in_name, syms in inputs:
        arg = ca.SX.sym(in_name, len(syms))
        mapping.update({s: arg[k] for k, s in enumerate(syms)})
        args.append(arg)
    outs = []
    for out_name, exprs in outputs:
        exprs = [sp.sympify(e) for e in exprs]
        stray = set().union(*(e.free_symbols for e in exprs)) - set(mapping)
        if stray:
            raise TranslationError(f"{name}.{out_name} depends on {sorted(map(str, stray))}, "
                                   "which are not inputs")
        outs.append(ca.SX(to_casadi(sp.Matrix(exprs), mapping)) if exprs else ca.SX(0, 1))
    return ca.Function(name, args, outs, [n for n, _ in inputs], [n for n, _ in outputs])


def _pose(tag: str) -> tuple[sp.Symbol, sp.Symbol, sp.Symbol]:
    return sp.symbols(f"x_{tag} y_{tag} th_{tag}", real=True)


_LEADER, _FOLLOWER = _pose("L"), _pose("F")


def _pair_error() -> sp.Matrix:
    """Follower-frame error, eqs. (13) rotated by (2), in global poses and offsets."""
    (xL, yL, thL), (x, y, th) = _LEADER, _FOLLOWER
    p = sp.Matrix([xL - x - P.dx, yL - y - P.dy, thL - th - P.dth])  # (13)
    return _pair.frame_rotation(th) * p  # (2)


def _errors_in_globals(dynamic: bool) -> dict[sp.Symbol, sp.Expr]:
    e = _pair_error()
    out = {P.e_x: e[0], P.e_y: e[1], P.e_th: e[2]}
    if dynamic:
        out.update({P.e_v: P.v - P.vL, P.e_w: P.w - P.wL})  # velocity errors, eq. (24)
    return out


@lru_cache(maxsize=None)
def pair_error_function() -> ca.Function:
    """Follower-frame formation error from global poses, eqs. (13) and (2).

    Inputs ``leader_pose`` (x, y, th of R(i-1)), ``pose`` (of R_i), ``offset``
    (dx, dy, dth of (13), global frame); output ``e`` = (e_x, e_y, e_th).
    """
    return _function("pair_error", [("leader_pose", _LEADER), ("pose", _FOLLOWER),
                                    ("offset", (P.dx, P.dy, P.dth))], [("e", list(_pair_error()))])


@lru_cache(maxsize=None)
def kinematic_controller_function() -> ca.Function:
    """Kinematic controller, eq. (15), with the errors (13)/(2) from global poses.

    Inputs ``leader_pose`` [3], ``leader_vel`` (v_(i-1), w_(i-1)) [2], ``pose`` [3],
    ``offset`` (dx, dy, dth) [3], ``gains`` (c1, c2) [2]; output ``vw`` = (v_i, w_i).
    """
    ctl = _pair.kinematic_controller()
    err = _errors_in_globals(dynamic=False)
    out = [ctl[P.v].xreplace(err), ctl[P.w].xreplace(err)]
    return _function("kinematic_controller",
                     [("leader_pose", _LEADER), ("leader_vel", (P.vL, P.wL)), ("pose", _FOLLOWER),
                      ("offset", (P.dx, P.dy, P.dth)), ("gains", (P.c1, P.c2))], [("vw", out)])


@lru_cache(maxsize=None)
def dynamic_controller_function() -> ca.Function:
    """Dynamic controller, eq. (26), with the errors (13)/(2) and velocity errors (24).

    Inputs ``leader_pose`` [3], ``leader_vel`` (v_(i-1), w_(i-1)) [2], ``leader_acc``
    (v'_(i-1), w'_(i-1)) [2], ``pose`` [3], ``vel`` (v_i, w_i) [2], ``offset`` [3],
    ``gains`` (c3, c4, c5, c6) [4], ``inertia`` (m, j) [2]; output ``u`` = (u1, u2).
    """
    ctl = _pair.dynamic_controller()
    err = _errors_in_globals(dynamic=True)
    out = [ctl[P.u1].xreplace(err), ctl[P.u2].xreplace(err)]
    return _function("dynamic_controller",
                     [("leader_pose", _LEADER), ("leader_vel", (P.vL, P.wL)),
                      ("leader_acc", (P.vL_dot, P.wL_dot)), ("pose", _FOLLOWER), ("vel", (P.v, P.w)),
                      ("offset", (P.dx, P.dy, P.dth)), ("gains", (P.c3, P.c4, P.c5, P.c6)),
                      ("inertia", (P.m, P.j))], [("u", out)])


def _plant(dynamic: bool) -> tuple[tuple[sp.Symbol, ...], list[sp.Expr]]:
    """Global-frame plant from the model's derivative rules, eq. (1) or (22)."""
    R = unicycle("R")
    rules = R.force_controlled(P.u1, P.u2, P.m, P.j) if dynamic else R.kinematics()
    coords = [R.x, R.y, R.th] + ([R.v, R.w] if dynamic else [])
    names = dict(zip([R.x, R.y, R.th, R.v, R.w], _FOLLOWER + (P.v, P.w)))
    return tuple(names[c] for c in coords), [rules[sp.Derivative(c, T_SYMBOL)].xreplace(names) for c in coords]


@lru_cache(maxsize=None)
def kinematic_plant_function() -> ca.Function:
    """Kinematic unicycle, eq. (1): inputs ``pose`` [3], ``vel`` (v, w) [2]; output ``pose_dot``."""
    _, rhs = _plant(dynamic=False)
    return _function("kinematic_plant", [("pose", _FOLLOWER), ("vel", (P.v, P.w))], [("pose_dot", rhs)])


@lru_cache(maxsize=None)
def dynamic_plant_function() -> ca.Function:
    """Force-controlled unicycle, eq. (22).

    Inputs ``state`` (x, y, th, v, w) [5], ``u`` (u1, u2) [2], ``inertia`` (m, j) [2];
    output ``state_dot`` [5].
    """
    state, rhs = _plant(dynamic=True)
    return _function("dynamic_plant", [("state", state), ("u", (P.u1, P.u2)), ("inertia", (P.m, P.j))],
                     [("state_dot", rhs)])


def _closed_loop_function(name: str, ed: _pair.ErrorDynamics, gains: tuple[sp.Symbol, ...]) -> ca.Function:
    if ed.residual_global:
        raise TranslationError(f"{ed.name} still depends on global coordinates {ed.residual_global}")
    return _function(name, [("e", ed.state), ("leader_vel", (P.vL, P.wL)), ("gains", gains), ("dth", (P.dth,))],
                     [("e_dot", [ed.rhs[s] for s in ed.state])])


@lru_cache(maxsize=None)
def kinematic_error_function() -> ca.Function:
    """Closed-loop kinematic error dynamics, eq. (16), of one robot.

    Inputs ``e`` (e_x, e_y, e_th) [3], ``leader_vel`` (v_(i-1), w_(i-1)) [2], ``gains``
    (c1, c2) [2], ``dth`` [1]; output ``e_dot`` [3].
    """
    return _closed_loop_function("kinematic_error", _pair.kinematic_closed_loop(), (P.c1, P.c2))


@lru_cache(maxsize=None)
def dynamic_error_function() -> ca.Function:
    """Closed-loop dynamic error dynamics, eq. (27), of one robot.

    Inputs ``e`` (e_x, e_y, e_th, e_v, e_w) [5], ``leader_vel`` [2], ``gains``
    (c3, c4, c5, c6) [4], ``dth`` [1]; output ``e_dot`` [5].
    """
    return _closed_loop_function("dynamic_error", _pair.dynamic_closed_loop(), (P.c3, P.c4, P.c5, P.c6))


# -- the n-robot closed loop ---------------------------------------------------------
def _reference(value: Any, t: ca.MX, name: str) -> tuple[Any, Any]:
    """A reference velocity and its time derivative as CasADi expressions of ``t``."""
    if isinstance(value, sp.Basic):
        stray = value.free_symbols - {T_SYMBOL}
        if stray:
            raise SpecError(name, f"may depend on t only, got {sorted(map(str, stray))}")
        mapping = {T_SYMBOL: t}
        return to_casadi(value, mapping), to_casadi(sp.diff(value, T_SYMBOL), mapping)
    expr = value(t) if callable(value) else value
    if isinstance(expr, (int, float)):
        return float(expr), 0.0
    return expr, ca.jacobian(expr, t)


def _levels(leaders: Sequence[int]) -> list[list[int]]:
    """Robots grouped by depth in the tree (leaders before followers); the tree is validated."""
    Formation(tuple(leaders), tuple((0, 0, 0) for _ in leaders))
    depth = {0: 0}
    for start in range(1, len(leaders) + 1):
        chain, i = [], start
        while i not in depth:
            chain.append(i)
            i = leaders[i - 1]
        for k in reversed(chain):
            depth[k] = depth[leaders[k - 1]] + 1
    levels: dict[int, list[int]] = {}
    for i in range(1, len(leaders) + 1):
        levels.setdefault(depth[i], []).append(i)
    return [levels[k] for k in sorted(levels)]


def _call(f: ca.Function, columns: list[list[Any]]) -> list[Any]:
    """Evaluate ``f`` on k robots at once (``columns[arg][robot]``), mapped when k > 1."""
    k = len(columns[0])
    if k == 1:
        return [f(*[c[0] for c in columns])] if f.n_out() == 1 else list(f(*[c[0] for c in columns]))
    out = f.map(k)(*[ca.horzcat(*c) for c in columns])
    return [out] if f.n_out() == 1 else list(out)


def formation_rhs(leaders: Sequence[int], model: str, *, v0: Any, w0: Any) -> ca.Function:
    """Closed loop of n robots in global coordinates: (1)+(15) or (22)+(26) on a tree.

    Composed from :func:`kinematic_controller_function` / :func:`dynamic_controller_function`
    and the plants (1)/(22), called per depth level of the tree (``Function.map``).
    Robot i's leader data are its leader's controller outputs (kinematic) or state
    and plant acceleration (dynamic); for R0 they are ``v0, w0`` and their derivatives.

    Parameters
    ----------
    leaders : sequence of int
        ``leaders[i-1]`` is robot i's leader, 0 = the reference R0.
    model : {"kinematic", "dynamic"}
    v0, w0 : number, sympy expression in ``t``, or callable ``t -> casadi expression``
        Reference velocities of R0 (time derivatives by sympy or CasADi differentiation).

    Returns
    -------
    casadi.Function
        ``formation_rhs(t, x, p) -> (xdot, u)``.  ``x`` = R0's pose (x0, y0, th0) then
        each robot's :data:`STATE_NAMES` block; ``p`` = each robot's
        :data:`PARAMETER_NAMES` block; ``u`` (2 x n) = each robot's controller output,
        (v, w) of (15) or (u1, u2) of (26).
    """
    if model not in MODELS:
        raise SpecError("model", f"expected 'kinematic' or 'dynamic', got {model!r}")
    leaders = tuple(int(v) for v in getattr(leaders, "leaders", leaders))
    n, ns, npar = len(leaders), len(STATE_NAMES[model]), len(PARAMETER_NAMES[model])
    t, x, p = ca.MX.sym("t"), ca.MX.sym("x", 3 + n * ns), ca.MX.sym("p", n * npar)
    (v0e, v0d), (w0e, w0d) = _reference(v0, t, "reference.v0"), _reference(w0, t, "reference.w0")
    ref_vel, ref_acc = ca.vertcat(v0e, w0e), ca.vertcat(v0d, w0d)
    state = [x[0:3]] + [x[3 + (i - 1) * ns: 3 + i * ns] for i in range(1, n + 1)]
    par = [None] + [p[(i - 1) * npar: i * npar] for i in range(1, n + 1)]
    dot: list[Any] = [kinematic_plant_function()(state[0], ref_vel)] + [None] * n
    u: list[Any] = [None] * (n + 1)
    vel: list[Any] = [ref_vel] + [None] * n
    acc: list[Any] = [ref_acc] + [None] * n
    for level in _levels(leaders):
        L = [leaders[i - 1] for i in level]
        if model == "kinematic":
            (vw,) = _call(kinematic_controller_function(),
                          [[state[l] for l in L], [vel[l] for l in L], [state[i] for i in level],
                           [par[i][0:3] for i in level], [par[i][3:5] for i in level]])
            (sd,) = _call(kinematic_plant_function(),
                          [[state[i] for i in level], [vw[:, k] for k in range(len(level))]])
        else:
            (uu,) = _call(dynamic_controller_function(),
                          [[state[l][0:3] for l in L], [vel[l] for l in L], [acc[l] for l in L],
                           [state[i][0:3] for i in level], [state[i][3:5] for i in level],
                           [par[i][0:3] for i in level], [par[i][3:7] for i in level],
                           [par[i][7:9] for i in level]])
            vw = uu
            (sd,) = _call(dynamic_plant_function(),
                          [[state[i] for i in level], [uu[:, k] for k in range(len(level))],
                           [par[i][7:9] for i in level]])
        for k, i in enumerate(level):
            u[i], dot[i] = vw[:, k], sd[:, k]
            if model == "kinematic":
                vel[i] = vw[:, k]
            else:
                vel[i], acc[i] = state[i][3:5], sd[3:5, k]
    return ca.Function(f"formation_rhs_{model}", [t, x, p], [ca.vertcat(*dot), ca.horzcat(*u[1:])],
                       ["t", "x", "p"], ["xdot", "u"])
