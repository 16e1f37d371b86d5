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
    "DISTURBANCE_CHANNELS",
    "formation_observation",
    "formation_outputs",
    "RK_METHODS",
    "butcher_tableau",
    "runge_kutta_step",
    "ADAPTIVE_METHODS",
    "dop853_error_weights",
    "dop853_dense_coefficients",
    "embedded_runge_kutta_step",
    "CompiledFunction",
    "compile_function",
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


#: Additive disturbance channels of each model, per robot, in the order of the ``d``
#: input of :func:`formation_rhs`: ``x``, ``y``, ``th`` add to the pose derivatives of
#: (1)/(22a-c); ``v``, ``w`` add to the velocities that drive the kinematics (1)/(22a-c);
#: ``v_dot``, ``w_dot`` (dynamic only) add to (22d-e).
DISTURBANCE_CHANNELS: dict[str, tuple[str, ...]] = {
    "kinematic": ("x", "y", "th", "v", "w"),
    "dynamic": ("x", "y", "th", "v", "w", "v_dot", "w_dot"),
}


@lru_cache(maxsize=None)
def _link_function(model: str) -> ca.Function:
    """One robot of the loop, as a step of a fold along a chain.

    Kinematic: ``(leader_pose, leader_vel, pose, par, d) -> (pose_out, vel_out, pose_dot, u)``,
    the controller (15) feeding the plant (1).  Dynamic: ``(leader_pose, leader_vel,
    leader_acc, state, par, d) -> (pose_out, vel_out, acc_out, state_dot, u)``, the
    controller (26) feeding the plant (22).  ``pose_out``, ``vel_out``, ``acc_out`` are
    what the robot sends to its followers: its pose, its velocities (kinematic: the
    commanded (v, w) of (15); dynamic: the measured state v, w) and its acceleration
    (22d-e) *without* the disturbance, which the robot does not know.
    """
    nd = len(DISTURBANCE_CHANNELS[model])
    lp, lv, d = ca.SX.sym("leader_pose", 3), ca.SX.sym("leader_vel", 2), ca.SX.sym("d", nd)
    zero_pose = ca.DM.zeros(3, 1)
    if model == "kinematic":
        pose, par = ca.SX.sym("pose", 3), ca.SX.sym("par", 5)
        vw = kinematic_controller_function()(lp, lv, pose, par[0:3], par[3:5])
        pose_dot = kinematic_plant_function()(pose, vw + d[3:5]) + d[0:3]
        return ca.Function("link_kinematic", [lp, lv, pose, par, d], [pose, vw, pose_dot, vw],
                           ["leader_pose", "leader_vel", "pose", "par", "d"],
                           ["pose_out", "vel_out", "pose_dot", "u"], {"cse": True})
    la, state, par = ca.SX.sym("leader_acc", 2), ca.SX.sym("state", 5), ca.SX.sym("par", 9)
    u = dynamic_controller_function()(lp, lv, la, state[0:3], state[3:5], par[0:3], par[3:7], par[7:9])
    plant = dynamic_plant_function()
    sd = plant(state, u, par[7:9])
    sd_kin = plant(state + ca.vertcat(zero_pose, d[3:5]), u, par[7:9])  # (22a-c) driven by v + d_v, w + d_w
    state_dot = ca.vertcat(sd_kin[0:3] + d[0:3], sd[3:5] + d[5:7])
    return ca.Function("link_dynamic", [lp, lv, la, state, par, d], [state[0:3], state[3:5], sd[3:5], state_dot, u],
                       ["leader_pose", "leader_vel", "leader_acc", "state", "par", "d"],
                       ["pose_out", "vel_out", "acc_out", "state_dot", "u"], {"cse": True})


#: Robots per block of the chain fold: :func:`_chain_block` expands this many links into one
#: SX Function, which is then folded along the chain (fewer calls and copies per robot).
CHAIN_BLOCK = 10


@lru_cache(maxsize=None)
def _chain_block(model: str, size: int, controls: bool = True) -> ca.Function:
    """``size`` consecutive links of a chain (:func:`_link_function` folded), expanded to one SX Function.

    Inputs as the link, with the robot inputs (state, par, d) for ``size`` robots side
    by side; outputs: what the last robot sends (pose, velocities[, acceleration]),
    then the state derivatives and (``controls``) controller outputs of the ``size`` robots.
    """
    link = _link_function(model)
    k = 3 if model == "dynamic" else 2  # accumulated leader data: pose, vel[, acc]
    acc = link.mapaccum(f"{link.name()}_acc", size, list(range(k)), list(range(k)))
    ins = [ca.SX.sym(link.name_in(i), link.size1_in(i), 1 if i < k else size) for i in range(link.n_in())]
    out = acc.call(ins)
    outs = [o[:, -1] for o in out[:k]] + [out[-2], out[-1]]  # last robot's data, then all robots' xdot, u
    names = link.name_out()[:k] + link.name_out()[-2:]
    if not controls:  # without u: no dead outputs to compute and copy
        outs, names = outs[:-1], names[:-1]
    return ca.Function(f"{link.name()}_block{size}{'' if controls else '_x'}", ins, outs, link.name_in(), names,
                       {"cse": True})


def _fold_chain(model: str, lead: list[Any], X: Any, Pm: Any, D: Any, controls: bool = True) -> tuple[Any, Any]:
    """Fold the links along a chain: blocks of :data:`CHAIN_BLOCK` robots, then the remainder.

    Returns the state derivatives (ns x n) and controller outputs (2 x n; None without ``controls``).
    """
    n = X.size2()
    k = len(lead)
    q, r = divmod(n, CHAIN_BLOCK)
    parts_dot, parts_u = [], []
    if q:
        block = _chain_block(model, CHAIN_BLOCK, controls)
        acc = block.mapaccum(f"chain_{model}_blocks{'' if controls else '_x'}", q, list(range(k)), list(range(k)))
        m = q * CHAIN_BLOCK
        out = acc(*lead, X[:, :m], Pm[:, :m], D[:, :m])
        lead = [o[:, -1] for o in out[:k]]
        parts_dot.append(out[k])
        if controls:
            parts_u.append(out[-1])
    if r:
        link = _link_function(model)
        acc = link.mapaccum(f"chain_{model}", r, list(range(k)), list(range(k)))
        m = q * CHAIN_BLOCK
        out = acc(*lead, X[:, m:], Pm[:, m:], D[:, m:])
        parts_dot.append(out[-2])
        parts_u.append(out[-1])
    return ca.horzcat(*parts_dot), (ca.horzcat(*parts_u) if controls else None)


def _is_chain(leaders: Sequence[int]) -> bool:
    return all(leader == i for i, leader in enumerate(leaders))


def formation_rhs(leaders: Sequence[int], model: str, *, v0: Any, w0: Any, disturbance: bool = False,
                  composition: str = "auto", controls: bool = True) -> ca.Function:
    """Closed loop of n robots in global coordinates: (1)+(15) or (22)+(26) on a tree.

    Composed from :func:`kinematic_controller_function` / :func:`dynamic_controller_function`
    and the plants (1)/(22), called per depth level of the tree (``Function.map``), or,
    for a chain R0 -> R1 -> ... -> Rn, folded along the chain (``Function.mapaccum``) so
    that the graph has a constant size.  Robot i's leader data are its leader's
    controller outputs (kinematic) or state and plant acceleration (dynamic); for R0
    they are ``v0, w0`` and their derivatives.

    Parameters
    ----------
    leaders : sequence of int
        ``leaders[i-1]`` is robot i's leader, 0 = the reference R0.
    model : {"kinematic", "dynamic"}
    v0, w0 : number, sympy expression in ``t``, or callable ``t -> casadi expression``
        Reference velocities of R0 (time derivatives by sympy or CasADi differentiation).
    disturbance : bool
        Add a fourth input ``d`` (``len(DISTURBANCE_CHANNELS[model]) * n``, robot-major):
        additive disturbances on the channels :data:`DISTURBANCE_CHANNELS`.  The
        disturbance acts on the plant only; what a robot sends to its followers is
        undisturbed (see :func:`_link_function`).
    composition : {"auto", "levels", "fold"}
        ``"fold"`` needs a chain; ``"auto"`` folds chains of more than 8 robots.
    controls : bool
        ``False``: only the output ``xdot`` (for integrators: the controller outputs are
        then neither stored nor copied).

    Returns
    -------
    casadi.Function
        ``formation_rhs(t, x, p[, d]) -> (xdot, u)``.  ``x`` = R0's pose (x0, y0, th0) then
        each robot's :data:`STATE_NAMES` block; ``p`` = each robot's
        :data:`PARAMETER_NAMES` block; ``u`` (2 x n) = each robot's controller output,
        (v, w) of (15) or (u1, u2) of (26).
    """
    if model not in MODELS:
        raise SpecError("model", f"expected 'kinematic' or 'dynamic', got {model!r}")
    if composition not in ("auto", "levels", "fold"):
        raise ValueError(f"composition must be 'auto', 'levels' or 'fold', got {composition!r}")
    leaders = tuple(int(v) for v in getattr(leaders, "leaders", leaders))
    levels = _levels(leaders)
    chain = _is_chain(leaders)
    if composition == "fold" and not chain:
        raise ValueError("composition='fold' needs a chain R0 -> R1 -> ... -> Rn")
    fold = chain and (composition == "fold" or (composition == "auto" and len(leaders) > 8))
    n, ns, npar = len(leaders), len(STATE_NAMES[model]), len(PARAMETER_NAMES[model])
    nd = len(DISTURBANCE_CHANNELS[model])
    t, x, p = ca.MX.sym("t"), ca.MX.sym("x", 3 + n * ns), ca.MX.sym("p", n * npar)
    d = ca.MX.sym("d", n * nd) if disturbance else ca.MX.zeros(n * nd, 1)
    (v0e, v0d), (w0e, w0d) = _reference(v0, t, "reference.v0"), _reference(w0, t, "reference.w0")
    ref_vel, ref_acc = ca.vertcat(v0e, w0e), ca.vertcat(v0d, w0d)
    link = _link_function(model)
    r0_dot = kinematic_plant_function()(x[0:3], ref_vel)
    dynamic = model == "dynamic"
    if fold:
        X, Pm, D = ca.reshape(x[3:], ns, n), ca.reshape(p, npar, n), ca.reshape(d, nd, n)
        lead = [x[0:3], ref_vel] + ([ref_acc] if dynamic else [])
        xdot_cols, u_cols = _fold_chain(model, lead, X, Pm, D, controls)
        xdot, u = ca.vertcat(r0_dot, ca.vec(xdot_cols)), u_cols
    else:
        state = [x[0:3]] + [x[3 + (i - 1) * ns: 3 + i * ns] for i in range(1, n + 1)]
        par = [None] + [p[(i - 1) * npar: i * npar] for i in range(1, n + 1)]
        dis = [None] + [d[(i - 1) * nd: i * nd] for i in range(1, n + 1)]
        dot: list[Any] = [r0_dot] + [None] * n
        uu: list[Any] = [None] * (n + 1)
        vel: list[Any] = [ref_vel] + [None] * n
        accel: list[Any] = [ref_acc] + [None] * n
        for level in levels:
            L = [leaders[i - 1] for i in level]
            columns = [[state[l][0:3] for l in L], [vel[l] for l in L]]
            if dynamic:
                columns.append([accel[l] for l in L])
            columns += [[state[i] for i in level], [par[i] for i in level], [dis[i] for i in level]]
            out = _call(link, columns)
            for k, i in enumerate(level):
                vel[i], dot[i], uu[i] = out[1][:, k], out[-2][:, k], out[-1][:, k]
                if dynamic:
                    accel[i] = out[2][:, k]
        xdot, u = ca.vertcat(*dot), ca.horzcat(*uu[1:])
    inputs, names = [t, x, p] + ([d] if disturbance else []), ["t", "x", "p"] + (["d"] if disturbance else [])
    if not controls:
        return ca.Function(f"formation_rhs_{model}_x", inputs, [xdot], names, ["xdot"])
    return ca.Function(f"formation_rhs_{model}", inputs, [xdot, u], names, ["xdot", "u"])


def formation_observation(leaders: Sequence[int], model: str) -> ca.Function:
    """Formation errors (13) rotated by (2), of every robot, from the global state.

    Built by mapping :func:`pair_error_function` over the robots.

    Returns
    -------
    casadi.Function
        ``(x, p) -> e`` with ``x`` and ``p`` as in :func:`formation_rhs` and ``e`` (3 x n),
        column i-1 = (e_x, e_y, e_th) of robot i.
    """
    if model not in MODELS:
        raise SpecError("model", f"expected 'kinematic' or 'dynamic', got {model!r}")
    leaders = tuple(int(v) for v in getattr(leaders, "leaders", leaders))
    _levels(leaders)
    n, ns, npar = len(leaders), len(STATE_NAMES[model]), len(PARAMETER_NAMES[model])
    x, p = ca.MX.sym("x", 3 + n * ns), ca.MX.sym("p", n * npar)
    poses = ca.horzcat(x[0:3], ca.reshape(x[3:], ns, n)[0:3, :])  # column 0 = R0
    own = poses[:, 1:]
    lead = poses[:, list(leaders)]  # column l = R_l's pose, l = 0 is R0
    offsets = ca.reshape(p, npar, n)[0:3, :]
    e = pair_error_function().map(n)(lead, own, offsets)
    return ca.Function(f"formation_errors_{model}", [x, p], [e], ["x", "p"], ["e"])


@lru_cache(maxsize=None)
def _observation_link(model: str) -> ca.Function:
    """:func:`_link_function` with the robot's formation error (:func:`pair_error_function`) as an
    extra output: ``(...) -> (what the robot sends, e, u)`` (shares the trigonometry with the controller)."""
    link = _link_function(model)
    k = 3 if model == "dynamic" else 2
    ins = [ca.SX.sym(link.name_in(i), link.sparsity_in(i)) for i in range(link.n_in())]
    out = link.call(ins)
    e = pair_error_function()(ins[0], ins[k][0:3], ins[k + 1][0:3])
    return ca.Function(f"observe_link_{model}", ins, out[:k] + [e, out[-1]], link.name_in(),
                       link.name_out()[:k] + ["e", "u"], {"cse": True})


@lru_cache(maxsize=None)
def _observation_block(model: str, size: int) -> ca.Function:
    """``size`` consecutive :func:`_observation_link` folded and expanded (as :func:`_chain_block`)."""
    link = _observation_link(model)
    k = 3 if model == "dynamic" else 2
    acc = link.mapaccum(f"{link.name()}_acc", size, list(range(k)), list(range(k)))
    ins = [ca.SX.sym(link.name_in(i), link.size1_in(i), 1 if i < k else size) for i in range(link.n_in())]
    out = acc.call(ins)
    outs = [o[:, -1] for o in out[:k]] + [out[-2], out[-1]]
    return ca.Function(f"{link.name()}_block{size}", ins, outs, link.name_in(), link.name_out(), {"cse": True})


def formation_outputs(leaders: Sequence[int], model: str, *, v0: Any, w0: Any) -> ca.Function:
    """Formation errors and controller outputs of every robot from the global state, in one pass.

    ``(t, x, p) -> (e, u)`` with ``e`` as :func:`formation_observation` (3 x n) and ``u``
    as the second output of :func:`formation_rhs` without disturbance (2 x n).  For a chain
    of more than 8 robots, one fold of :func:`_observation_link` along the chain (errors
    and controls share their trigonometry); otherwise the two Functions composed.
    """
    if model not in MODELS:
        raise SpecError("model", f"expected 'kinematic' or 'dynamic', got {model!r}")
    leaders = tuple(int(v) for v in getattr(leaders, "leaders", leaders))
    n, ns, npar = len(leaders), len(STATE_NAMES[model]), len(PARAMETER_NAMES[model])
    nd = len(DISTURBANCE_CHANNELS[model])
    t, x, p = ca.MX.sym("t"), ca.MX.sym("x", 3 + n * ns), ca.MX.sym("p", n * npar)
    if not (_is_chain(leaders) and n > 8):
        e = formation_observation(leaders, model)(x, p)
        u = formation_rhs(leaders, model, v0=v0, w0=w0)(t, x, p)[1]
        return ca.Function(f"formation_outputs_{model}", [t, x, p], [e, u], ["t", "x", "p"], ["e", "u"])
    _levels(leaders)
    (v0e, v0d), (w0e, w0d) = _reference(v0, t, "reference.v0"), _reference(w0, t, "reference.w0")
    lead = [x[0:3], ca.vertcat(v0e, w0e)] + ([ca.vertcat(v0d, w0d)] if model == "dynamic" else [])
    k = len(lead)
    X, Pm, D = ca.reshape(x[3:], ns, n), ca.reshape(p, npar, n), ca.MX.zeros(nd, n)
    q, r = divmod(n, CHAIN_BLOCK)
    es, us = [], []
    for count, fn, lo in ((q, _observation_block(model, CHAIN_BLOCK) if q else None, 0),
                          (r, _observation_link(model), q * CHAIN_BLOCK)):
        if not count:
            continue
        hi = lo + count * (CHAIN_BLOCK if fn.name().endswith(f"_block{CHAIN_BLOCK}") else 1)
        acc = fn.mapaccum(f"{fn.name()}_chain{count}", count, list(range(k)), list(range(k)))
        out = acc(*lead, X[:, lo:hi], Pm[:, lo:hi], D[:, lo:hi])
        lead = [o[:, -1] for o in out[:k]]
        es.append(out[-2])
        us.append(out[-1])
    return ca.Function(f"formation_outputs_{model}", [t, x, p], [ca.horzcat(*es), ca.horzcat(*us)],
                       ["t", "x", "p"], ["e", "u"])


# -- fixed-step Runge-Kutta -----------------------------------------------------------
#: Explicit Runge-Kutta methods of :func:`runge_kutta_step` and their order.  The
#: adaptive ones (:data:`ADAPTIVE_METHODS`) use the same propagation formula with an
#: embedded error estimate (:func:`embedded_runge_kutta_step`) and step-size control.
RK_METHODS: dict[str, int] = {"rk4": 4, "dop853": 8, "dop853-adaptive": 8}
#: Methods integrated with error control (:mod:`formation_verify.integrators`).
ADAPTIVE_METHODS: tuple[str, ...] = ("dop853-adaptive",)


def butcher_tableau(method: str) -> tuple[list[list[float]], list[float], list[float]]:
    """Coefficients ``(A, b, c)`` of an explicit Runge-Kutta method.

    ``"rk4"``: the classical fourth-order method.  ``"dop853"``: the eighth-order
    propagation formula of Dormand-Prince 8(5,3) (Hairer, Norsett & Wanner, *Solving
    ODEs I*, Section II.10), 12 stages, used here with a fixed step (no error
    estimate); the coefficients are read from SciPy's table
    ``scipy.integrate._ivp.dop853_coefficients``.
    """
    if method == "rk4":
        return [[0, 0, 0, 0], [0.5, 0, 0, 0], [0, 0.5, 0, 0], [0, 0, 1, 0]], [1 / 6, 1 / 3, 1 / 3, 1 / 6], \
            [0, 0.5, 0.5, 1]
    if method in ("dop853", "dop853-adaptive"):
        from scipy.integrate._ivp import dop853_coefficients as dop
        s = dop.N_STAGES
        return [[float(v) for v in row[:s]] for row in dop.A[:s]], [float(v) for v in dop.B], \
            [float(v) for v in dop.C[:s]]
    raise SpecError("simulation.method", f"expected one of {', '.join(RK_METHODS)}, got {method!r}")


def runge_kutta_step(rhs: ca.Function, h: float, method: str = "dop853",
                     tableau: tuple[Any, Any, Any] | None = None) -> ca.Function:
    """One explicit Runge-Kutta step of ``x' = rhs(t, x, p, d)`` with the time carried along.

    Parameters
    ----------
    rhs : casadi.Function
        ``(t, x, p, d) -> (xdot, ...)`` as :func:`formation_rhs` with ``disturbance=True``
        (only the first output is used; ``p`` and ``d`` are held over the step).
    h : float
        Step length [s].
    method : str
        A key of :data:`RK_METHODS`.
    tableau : (A, b, c), optional
        Explicit coefficients overriding ``method`` (used by the tests).

    Returns
    -------
    casadi.Function
        ``step(z, p, d) -> z_next`` with ``z = [t; x]``.  SX (inlined, with common
        subexpressions eliminated) when ``rhs`` is an SX Function, else MX.
    """
    A, b, c = tableau if tableau is not None else butcher_tableau(method)
    sym = ca.SX if rhs.is_a("SXFunction") else ca.MX
    nx = rhs.numel_in(1)
    z, p, d = sym.sym("z", nx + 1), sym.sym("p", rhs.numel_in(2)), sym.sym("d", rhs.numel_in(3))
    t, x = z[0], z[1:]
    k: list[Any] = []
    for s in range(len(b)):
        xs = x
        for j in range(s):
            if A[s][j] != 0:
                xs = xs + (h * A[s][j]) * k[j]
        k.append(rhs.call([t + c[s] * h, xs, p, d])[0])
    xn = x
    for s in range(len(b)):
        if b[s] != 0:
            xn = xn + (h * b[s]) * k[s]
    opts = {"cse": True} if sym is ca.SX else {}
    return ca.Function("rk_step", [z, p, d], [ca.vertcat(t + h, xn)], ["z", "p", "d"], ["z_next"], opts)


def dop853_error_weights() -> tuple[list[float], list[float]]:
    """Weights ``(E5, E3)`` (13 each, the last for f(t+h, x_next)) of DOP853's two error estimates.

    From SciPy's table ``scipy.integrate._ivp.dop853_coefficients`` (Hairer, Norsett &
    Wanner, *Solving ODEs I*, Section II.10).
    """
    from scipy.integrate._ivp import dop853_coefficients as dop
    return [float(v) for v in dop.E5], [float(v) for v in dop.E3]


def dop853_dense_coefficients() -> tuple[list[list[float]], list[float], list[list[float]]]:
    """DOP853's dense output: ``(A_extra, c_extra, D)`` of the 3 extra stages and the interpolant.

    From SciPy's table ``scipy.integrate._ivp.dop853_coefficients`` (``A[13:16]``,
    ``C[13:16]``, ``D``; Hairer, Norsett & Wanner, *Solving ODEs I*, Section II.10).  With
    the stages ``K`` (the 12 of the step, ``f(t+h, x_next)``, then the 3 extra ones,
    ``K_s = f(t + c_s h, x + h sum_j A_sj K_j)``), the 7 coefficient vectors of the
    interpolant are ``F0 = dx``, ``F1 = h K_0 - dx``, ``F2 = 2 dx - h (K_12 + K_0)``,
    ``F(3+r) = h sum_j D_rj K_j``, and ``x(t + th h) = x + th (F0 + (1-th) (F1 + th (F2 + ...))))``.
    """
    from scipy.integrate._ivp import dop853_coefficients as dop
    s = dop.N_STAGES + 1
    return ([[float(v) for v in row] for row in dop.A[s:]], [float(v) for v in dop.C[s:]],
            [[float(v) for v in row] for row in dop.D])


def embedded_runge_kutta_step(rhs: ca.Function, method: str = "dop853-adaptive",
                              tableau: tuple[Any, Any, Any] | None = None,
                              error_weights: tuple[Any, Any] | None = None) -> ca.Function:
    """One DOP853 step with its error estimate, for step-size control; the step ``h`` is an input.

    ``x_next`` is the 8th-order propagation formula (as :func:`runge_kutta_step`); the
    error norm is DOP853's (as SciPy's ``DOP853``): with ``sc = atol + rtol *
    max(|x|, |x_next|)``, ``e5 = h sum_j E5_j k_j / sc``, ``e3 = h sum_j E3_j k_j / sc``,
    ``err = |e5|^2 / sqrt((|e5|^2 + 0.01 |e3|^2) * nx)`` (0 when both vanish), where
    ``k_12 = f(t + h, x_next)`` is also returned (first stage of the next step, FSAL).
    A step is acceptable when ``err <= 1``.

    Parameters
    ----------
    rhs : casadi.Function
        ``(t, x, p, d) -> (xdot, ...)`` as for :func:`runge_kutta_step`.
    method : str
        ``"dop853-adaptive"`` (the only embedded pair).
    tableau, error_weights : optional
        Overrides of ``(A, b, c)`` and ``(E5, E3)`` (used by the tests).

    Returns
    -------
    casadi.Function
        ``astep(z, p, d, h, k0, tol) -> (z_next, k_next, err)`` with ``z = [t; x]``,
        ``k0 = f(t, x)``, ``tol = [rtol, atol]``.  SX when ``rhs`` is an SX Function.
    """
    if method not in ADAPTIVE_METHODS:
        raise SpecError("simulation.method", f"expected one of {', '.join(ADAPTIVE_METHODS)}, got {method!r}")
    A, b, c = tableau if tableau is not None else butcher_tableau(method)
    E5, E3 = error_weights if error_weights is not None else dop853_error_weights()
    sym = ca.SX if rhs.is_a("SXFunction") else ca.MX
    nx = rhs.numel_in(1)
    z, p, d = sym.sym("z", nx + 1), sym.sym("p", rhs.numel_in(2)), sym.sym("d", rhs.numel_in(3))
    h, k0, tol = sym.sym("h"), sym.sym("k0", nx), sym.sym("tol", 2)
    t, x = z[0], z[1:]

    def combine(base: Any, weights: Sequence[float], ks: Sequence[Any]) -> Any:
        terms = [(h * float(w)) * kk for w, kk in zip(weights, ks) if w != 0]
        total = reduce(operator.add, terms) if terms else 0
        return total if base is None else base + total

    k: list[Any] = [k0]
    for s in range(1, len(b)):
        xs = combine(x, A[s][:s], k)
        k.append(rhs.call([t + float(c[s]) * h, xs, p, d])[0])
    xn = combine(x, b, k)
    kn = rhs.call([t + h, xn, p, d])[0]
    ks = k + [kn]
    scale = tol[1] + tol[0] * ca.fmax(ca.fabs(x), ca.fabs(xn))
    e5 = ca.sumsqr(combine(None, E5, ks) / scale)
    e3 = ca.sumsqr(combine(None, E3, ks) / scale)
    denom = e5 + 0.01 * e3
    err = ca.if_else(denom > 0, e5 / ca.sqrt(denom * nx), 0)
    opts = {"cse": True} if sym is ca.SX else {}
    return ca.Function("astep", [z, p, d, h, k0, tol], [ca.vertcat(t + h, xn), kn, err],
                       ["z", "p", "d", "h", "k0", "tol"], ["z_next", "k_next", "err"], opts)


# -- compiled functions (CasADi C code generation + gcc + ctypes) ---------------------
class CompiledFunction:
    """A CasADi Function compiled from its generated C, called on numpy buffers.

    Every input and output is dense and passed as a Fortran-ordered float64 array of
    the Function's shape; no CasADi data types are involved in a call, so no
    conversion cost.  The C code is reentrant: :meth:`__call__` may run in several
    threads at once (ctypes releases the GIL during the call).

    Attributes
    ----------
    function : casadi.Function
        The Function that was compiled.
    library : pathlib.Path
        The shared object.
    external : casadi.Function
        The same library loaded by ``casadi.external`` (for ``map(..., "thread", k)``).
    """

    def __init__(self, function: ca.Function, library: Any):
        import ctypes
        import numpy as np
        self.function, self.library = function, library
        self._np = np
        lib = ctypes.CDLL(str(library))
        name = function.name()
        self._f = getattr(lib, name)
        work = getattr(lib, f"{name}_work")
        ci = ctypes.c_longlong
        sizes = [ci(0) for _ in range(4)]
        work(*[ctypes.byref(s) for s in sizes])
        self._sz = [int(s.value) for s in sizes]
        self._dptr = ctypes.POINTER(ctypes.c_double)
        self._f.argtypes = [ctypes.POINTER(self._dptr), ctypes.POINTER(self._dptr), ctypes.POINTER(ci),
                            self._dptr, ctypes.c_int]
        self._f.restype = ctypes.c_int
        self._ctypes, self._lib = ctypes, lib
        self._shapes_in = [function.size_in(i) for i in range(function.n_in())]
        self._shapes_out = [function.size_out(i) for i in range(function.n_out())]
        self.external = ca.external(name, str(library))

    def __call__(self, *args: Any) -> list[Any]:
        """Evaluate on array-likes of the input shapes; returns a list of output arrays."""
        np, ct = self._np, self._ctypes
        if len(args) != len(self._shapes_in):
            raise TypeError(f"{self.function.name()} takes {len(self._shapes_in)} inputs, got {len(args)}")
        ins = []
        for a, shape in zip(args, self._shapes_in):
            arr = np.asfortranarray(np.asarray(a, dtype=float).reshape(shape, order="F"))
            ins.append(arr)
        outs = [np.zeros(shape, order="F") for shape in self._shapes_out]
        arg = (self._dptr * max(self._sz[0], len(ins)))()
        res = (self._dptr * max(self._sz[1], len(outs)))()
        for k, a in enumerate(ins):
            arg[k] = a.ctypes.data_as(self._dptr)
        for k, o in enumerate(outs):
            res[k] = o.ctypes.data_as(self._dptr)
        iw = (ct.c_longlong * max(self._sz[2], 1))()
        w = np.zeros(max(self._sz[3], 1))
        status = self._f(arg, res, iw, w.ctypes.data_as(self._dptr), 0)
        if status:
            raise FormationVerifyError(f"compiled {self.function.name()} returned status {status}")
        return outs


_COMPILED: dict[str, CompiledFunction] = {}


def _cache_dir() -> Any:
    import os
    import tempfile
    from pathlib import Path
    root = os.environ.get("FORMATION_VERIFY_CACHE")
    path = Path(root) if root else Path(tempfile.gettempdir()) / f"formation-verify-{os.getuid()}"
    path.mkdir(parents=True, exist_ok=True)
    return path


def compile_function(function: ca.Function, *, flags: Sequence[str] = ("-O2",)) -> CompiledFunction:
    """Generate C for ``function`` (CasADi's code generator), compile it with gcc, load it.

    The shared object is cached under ``$FORMATION_VERIFY_CACHE`` (default: a
    ``formation-verify-<uid>`` folder in the temp dir), keyed by a hash of the
    generated source and the flags, so an unchanged Function is compiled once.
    Non-dense outputs are densified first.

    Raises
    ------
    FormationVerifyError
        When no C compiler is found or compilation fails.
    """
    import hashlib
    import os
    import shutil
    import subprocess
    import tempfile
    from pathlib import Path
    if not all(function.sparsity_out(i).is_dense() for i in range(function.n_out())):
        ins = [ca.MX.sym(function.name_in(i), function.sparsity_in(i)) for i in range(function.n_in())]
        outs = [ca.densify(o) for o in function.call(ins)]
        function = ca.Function(function.name(), ins, outs, function.name_in(), function.name_out())
    name = function.name()
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{name}.c", {"casadi_real": "double", "casadi_int": "long long int"})
        cg.add(function)
        cg.generate(tmp + os.sep)
        source = Path(tmp, f"{name}.c").read_text()
        key = hashlib.sha256((source + " ".join(flags)).encode()).hexdigest()[:24]
        if key in _COMPILED:
            return _COMPILED[key]
        cache = _cache_dir()
        library = cache / f"{name}_{key}.so"
        if not library.exists():
            cc = os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")
            if cc is None:
                raise FormationVerifyError("no C compiler (gcc/cc) found; set CC")
            partial = cache / f".{name}_{key}.{os.getpid()}.so"
            proc = subprocess.run([cc, *flags, "-shared", "-fPIC", "-o", str(partial), str(Path(tmp, f"{name}.c")),
                                   "-lm"], capture_output=True, text=True)
            if proc.returncode:
                raise FormationVerifyError(f"compiling {name} failed: {proc.stderr.strip()[:500]}")
            os.replace(partial, library)
    compiled = CompiledFunction(function, library)
    _COMPILED[key] = compiled
    return compiled
