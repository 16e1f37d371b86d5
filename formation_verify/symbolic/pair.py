"""Error dynamics of one leader-follower pair, derived from a robot model (Sections 2 and 3).

Nothing here is typed in from the paper: :func:`open_loop` differentiates the error
definitions (2)/(13) (and the velocity errors (24) when the model's velocities are states)
along the model's plant rules ((1) or (22)), eliminates the global coordinates, and
:func:`closed_loop` substitutes the model's controller ((15) or (26)). The paper's
printed equations are held against these results in :mod:`formation_verify.proofs`.

Every function takes a :class:`~formation_verify.models.RobotModel` (or its registered
name). All results are cached: they are derived once per model and instantiated per robot.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import sympy as sp

from formation_verify.models import KINEMATIC, RobotModel, get_model, unicycle
from formation_verify.symbolic.symbols import PAIR, t

__all__ = [
    "ErrorDynamics",
    "frame_rotation",
    "pose_errors",
    "open_loop",
    "controller",
    "closed_loop",
    "leader_error_dynamics",
    "leader_closed_loop",
]

P = PAIR


@dataclass(frozen=True)
class ErrorDynamics:
    """Right-hand sides ``rhs[s]`` = ds/dt of the error states ``state``.

    ``global_symbols`` are the follower's global pose coordinates that the
    derivation had to eliminate; ``residual_global`` lists any that survived
    (empty when the error dynamics are autonomous in error coordinates).
    """

    name: str
    equations: tuple[str, ...]
    state: tuple[sp.Symbol, ...]
    rhs: dict[sp.Symbol, sp.Expr]
    global_symbols: tuple[sp.Symbol, ...] = ()
    residual_global: tuple[sp.Symbol, ...] = ()

    def vector(self) -> sp.Matrix:
        """The right-hand side as a column, in the order of ``state``."""
        return sp.Matrix([self.rhs[s] for s in self.state])

    def subs(self, mapping: dict) -> "ErrorDynamics":
        """Substitute into every right-hand side (e.g. a controller or dth = 0)."""
        return ErrorDynamics(self.name, self.equations, self.state,
                             {s: _tidy(e.subs(mapping)) for s, e in self.rhs.items()},
                             self.global_symbols, self.residual_global)


def frame_rotation(th: sp.Expr) -> sp.Matrix:
    """Rotation of global errors into the follower's frame, the matrix of eq. (2)."""
    return sp.Matrix([[sp.cos(th), sp.sin(th), 0], [-sp.sin(th), sp.cos(th), 0], [0, 0, 1]])


def pose_errors(leader_pose, follower_pose, offset=(P.dx, P.dy, P.dth)) -> sp.Matrix:
    """Follower-frame formation errors (e_x, e_y, e_th): the offsets (13) rotated by (2).

    ``leader_pose``, ``follower_pose`` are (x, y, th) triples (symbols or functions of t),
    ``offset`` the desired (dx, dy, dth) of (13). The one definition of the error map:
    the derivation, the numeric layer and the C export all use it.
    """
    (xL, yL, thL), (x, y, th) = leader_pose, follower_pose
    dx, dy, dth = offset
    p = sp.Matrix([xL - x - dx, yL - y - dy, thL - th - dth])  # (13)
    return frame_rotation(th) * p  # (2)


def _tidy(expr: sp.Expr) -> sp.Expr:
    """Canonical form: trig sums expanded and recombined, so that equal things print alike."""
    return sp.collect(sp.trigsimp(sp.expand(sp.expand_trig(expr))), [P.vL, P.v, P.w], evaluate=True)


@lru_cache(maxsize=None)
def _open_loop(model: RobotModel) -> ErrorDynamics:
    L, F = unicycle("L"), unicycle("F")
    e = pose_errors(L.pose, F.pose)
    derived = list(e)
    if model.velocity_states:  # velocity errors (24): e_v = v - v_L, e_w = w - w_L
        derived += [F.v - L.v, F.w - L.w]
    rules = {**L.kinematics(), **model.plant_rules(F)}
    accel = {sp.Derivative(L.v, t): P.vL_dot, sp.Derivative(L.w, t): P.wL_dot}
    de = [sp.diff(x, t).subs(rules).subs(accel) for x in derived]
    xF, yF, thF = sp.symbols("x_F y_F th_F", real=True)
    # Invert (2)/(13): the leader's pose in terms of the follower's pose and the errors.
    c, s = sp.cos(F.th), sp.sin(F.th)
    leader = {
        L.x: F.x + P.dx + c * P.e_x - s * P.e_y,
        L.y: F.y + P.dy + s * P.e_x + c * P.e_y,
        L.th: F.th + P.dth + P.e_th,
    }
    names = {F.v: P.v, F.w: P.w, L.v: P.vL, L.w: P.wL}
    de = [d.subs(leader).subs(names).subs({F.x: xF, F.y: yF, F.th: thF}) for d in de]
    if model.velocity_states:  # (24) solved for v_i, w_i
        de = [d.subs({P.v: P.vL + P.e_v, P.w: P.wL + P.e_w}) for d in de]
    glob = (xF, yF, thF)
    rhs = {s: _tidy(d) for s, d in zip(model.error_state, de)}
    left = tuple(sorted({g for e in rhs.values() for g in e.free_symbols & set(glob)}, key=str))
    return ErrorDynamics(f"{model.name} open loop", model.open_loop_refs, model.error_state, rhs, glob, left)


def open_loop(model: str | RobotModel) -> ErrorDynamics:
    """Open-loop pair error dynamics, derived from the model's plant and (13)/(2) with all three offsets.

    Kinematic model: eq. (14) from (1); force-controlled model: eq. (25) from (22) and (24),
    the leader's accelerations appearing as the symbols ``vdot_L``, ``wdot_L``. Eq. (3) is
    the special case leader = R0 with zero offsets (see :func:`leader_error_dynamics`).
    """
    return _open_loop(get_model(model))


def controller(model: str | RobotModel) -> dict[sp.Symbol, sp.Expr]:
    """The model's control law in pair symbols: (15) for the kinematic model, (26) for the dynamic one."""
    return get_model(model).controller()


@lru_cache(maxsize=None)
def _closed_loop(model: RobotModel) -> ErrorDynamics:
    ed = _open_loop(model).subs(model.controller())
    return ErrorDynamics(f"{model.name} closed loop", model.closed_loop_refs, ed.state, ed.rhs,
                         ed.global_symbols, ed.residual_global)


def closed_loop(model: str | RobotModel) -> ErrorDynamics:
    """Closed-loop pair error dynamics: (16) = (14) with (15), (27) = (25) with (26)."""
    return _closed_loop(get_model(model))


def _as_leader_of_r1(ed: ErrorDynamics, name: str, equations: tuple[str, ...]) -> ErrorDynamics:
    """R1 tracking R0: the leader is the reference (v_0, w_0) and the offsets are zero, eq. (2)."""
    zero = {P.dx: 0, P.dy: 0, P.dth: 0, P.vL: P.v0, P.wL: P.w0}
    out = ed.subs(zero)
    return ErrorDynamics(name, equations, out.state, out.rhs, out.global_symbols, out.residual_global)


@lru_cache(maxsize=None)
def leader_error_dynamics() -> ErrorDynamics:
    """Error dynamics of the swarm leader R1 with respect to R0, eq. (3), from (1) and (2)."""
    return _as_leader_of_r1(open_loop(KINEMATIC), "leader open loop", ("(2)", "(3)"))


@lru_cache(maxsize=None)
def leader_closed_loop() -> ErrorDynamics:
    """Eq. (6): (3) in closed loop with (5), i.e. (15) with v_(i-1), w_(i-1) replaced by v_0, w_0."""
    return _as_leader_of_r1(closed_loop(KINEMATIC), "leader closed loop", ("(3)", "(5)", "(6)"))
