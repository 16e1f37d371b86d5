"""Per-robot CasADi Functions, translated from the sympy derivation of :mod:`formation_verify.symbolic`.

Every Function here is generic over a registered model (:mod:`formation_verify.models`,
seen through :func:`~formation_verify.numeric.model_view.numeric_model`): the plant
(1)/(22) from the model's derivative rules, the controller (15)/(26) with the formation
errors written in global coordinates, and the closed-loop pair error dynamics (16)/(27)
derived by :func:`formation_verify.symbolic.pair.closed_loop`.  No equation is typed in a
second time: the error map (13)/(2) is :func:`formation_verify.symbolic.pair.pose_errors`,
and the velocity errors (24) are the model's velocity recursion solved for the error symbols.

Each Function is cached per model declaration (a name registered again with another
declaration gets new Functions).
"""
from __future__ import annotations

from functools import lru_cache

import casadi as ca
import sympy as sp

from formation_verify.models import RobotModel, unicycle
from formation_verify.numeric.model_view import POSE_NAMES, NumericModel, numeric_model
from formation_verify.numeric.translate import TranslationError, sx_function
from formation_verify.symbolic.pair import pose_errors
from formation_verify.symbolic.symbols import PAIR as P, t as T_SYMBOL

__all__ = [
    "LEADER_POSE", "POSE", "OFFSET", "errors_in_globals",
    "pair_error_function", "controller_function", "plant_function", "reference_plant_function",
    "error_function", "controller_inputs", "state_group",
]


def _pose(tag: str) -> tuple[sp.Symbol, sp.Symbol, sp.Symbol]:
    return sp.symbols(" ".join(f"{c}_{tag}" for c in POSE_NAMES), real=True)


#: Global poses of the leader R(i-1) and of the follower R_i, and the offsets of (13).
LEADER_POSE, POSE = _pose("L"), _pose("F")
OFFSET = (P.dx, P.dy, P.dth)


def errors_in_globals(model: NumericModel) -> dict[sp.Symbol, sp.Expr]:
    """The model's error symbols in global quantities: (13)/(2), then the velocity errors (24).

    The velocity errors are the model's ``velocity_recursion`` (24) solved for the error
    symbols (e.g. e_v = v - v_L).
    """
    e = pose_errors(LEADER_POSE, POSE, OFFSET)
    out = dict(zip(model.error_state[:3], e))
    for state, expr in model.velocity_recursion().items():
        unknown = [s for s in model.error_state[3:] if expr.has(s)]
        if len(unknown) != 1:
            raise TranslationError(f"{model.name}: velocity recursion of {state} must contain exactly one "
                                   f"velocity error, got {unknown}")
        sol = sp.solve(sp.Eq(state, expr), unknown[0], dict=True)
        if len(sol) != 1:
            raise TranslationError(f"{model.name}: cannot solve the velocity recursion of {state}")
        out[unknown[0]] = sol[0][unknown[0]]
    missing = set(model.error_state) - set(out)
    if missing:
        raise TranslationError(f"{model.name}: no definition of the errors {sorted(map(str, missing))}")
    return out


def state_group(model: NumericModel, leader: bool = False) -> str:
    """Name of a robot's plant-state input: ``pose`` without velocity states, else ``state``."""
    name = "state" if model.velocity_states else "pose"
    return f"leader_{name}" if leader else name


@lru_cache(maxsize=None)
def pair_error_function() -> ca.Function:
    """Follower-frame formation error from global poses, eqs. (13) and (2).

    Inputs ``leader_pose`` (x, y, th of R(i-1)), ``pose`` (of R_i), ``offset``
    (dx, dy, dth of (13), global frame); output ``e`` = (e_x, e_y, e_th).
    """
    return sx_function("pair_error", [("leader_pose", LEADER_POSE), ("pose", POSE), ("offset", OFFSET)],
                       [("e", list(pose_errors(LEADER_POSE, POSE, OFFSET)))])


def controller_inputs(model: NumericModel) -> list[tuple[str, tuple[sp.Symbol, ...]]]:
    """Named inputs of :func:`controller_function`, in order."""
    out = [("leader_pose", LEADER_POSE), ("leader_vel", (P.vL, P.wL))]
    if model.uses_leader_acceleration:
        out.append(("leader_acc", (P.vL_dot, P.wL_dot)))
    out.append(("pose", POSE))
    if model.velocity_states:
        out.append(("vel", model.velocity_states))
    out += [("offset", OFFSET), ("gains", tuple(P.gain(g) for g in model.gains))]
    if model.parameters:
        out.append((model.parameter_group, tuple(P.gain(p) for p in model.parameters)))
    return out


def controller_function(name: str | RobotModel) -> ca.Function:
    """The model's controller, eq. (15) or (26), with the errors (13)/(2) (and (24)) from global states.

    Kinematic: inputs ``leader_pose`` [3], ``leader_vel`` (v_(i-1), w_(i-1)) [2], ``pose``
    [3], ``offset`` [3], ``gains`` (c1, c2) [2]; output ``vw``.  Dynamic: also
    ``leader_acc`` (after ``leader_vel``), ``vel`` (after ``pose``), gains (c3..c6) and
    ``inertia`` (m, j); output ``u`` = (u1, u2).  See :func:`controller_inputs`.
    """
    return _controller_function(numeric_model(name))


@lru_cache(maxsize=None)
def _controller_function(model: NumericModel) -> ca.Function:
    ctl = model.controller()
    err = errors_in_globals(model)
    out = [ctl[u].xreplace(err) for u in model.inputs]
    return sx_function(f"{model.name}_controller", controller_inputs(model), [(model.input_group, out)])


def _plant(model: NumericModel) -> tuple[tuple[sp.Symbol, ...], list[sp.Expr]]:
    """Global-frame plant from the model's derivative rules, eq. (1) or (22)."""
    R = unicycle("R")
    rules = model.plant_rules(R)
    coords = [getattr(R, c) for c in model.plant_state]
    names = dict(zip([R.x, R.y, R.th, R.v, R.w], POSE + (P.v, P.w)))
    return tuple(names[c] for c in coords), [rules[sp.Derivative(c, T_SYMBOL)].xreplace(names) for c in coords]


def plant_function(name: str | RobotModel) -> ca.Function:
    """The model's plant in global coordinates, eq. (1) or (22).

    Inputs ``pose``/``state`` (:func:`state_group`, the model's plant state), ``u`` (the
    controller outputs, which are (v, w) for (1)) and the parameters if any (``inertia``
    (m, j) for (22)); output ``state_dot``.
    """
    return _plant_function(numeric_model(name))


@lru_cache(maxsize=None)
def _plant_function(model: NumericModel) -> ca.Function:
    state, rhs = _plant(model)
    inputs = [(state_group(model), state), ("u", model.inputs)]
    if model.parameters:
        inputs.append((model.parameter_group, tuple(P.gain(p) for p in model.parameters)))
    return sx_function(f"{model.name}_plant", inputs, [("state_dot", rhs)])


@lru_cache(maxsize=None)
def reference_plant_function() -> ca.Function:
    """The reference vehicle R0, a kinematic unicycle (1): ``(pose, vel) -> pose_dot``."""
    R = unicycle("R")
    rules = R.kinematics()
    names = dict(zip([R.x, R.y, R.th, R.v, R.w], POSE + (P.v, P.w)))
    rhs = [rules[sp.Derivative(c, T_SYMBOL)].xreplace(names) for c in (R.x, R.y, R.th)]
    return sx_function("reference_plant", [("pose", POSE), ("vel", (P.v, P.w))], [("pose_dot", rhs)])


def error_function(name: str | RobotModel) -> ca.Function:
    """Closed-loop pair error dynamics of one robot, eq. (16) or (27), derived.

    Inputs ``e`` (the model's error state), ``leader_vel`` (v_(i-1), w_(i-1)) [2], ``gains``,
    ``dth`` [1]; output ``e_dot``.
    """
    return _error_function(numeric_model(name))


@lru_cache(maxsize=None)
def _error_function(model: NumericModel) -> ca.Function:
    ed = model.closed_loop()
    if ed.residual_global:
        raise TranslationError(f"{ed.name} still depends on global coordinates {ed.residual_global}")
    gains = tuple(P.gain(g) for g in model.gains)
    return sx_function(f"{model.name}_error", [("e", ed.state), ("leader_vel", (P.vL, P.wL)), ("gains", gains),
                                         ("dth", (P.dth,))], [("e_dot", [ed.rhs[s] for s in ed.state])])
