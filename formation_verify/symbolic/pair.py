"""Error dynamics of one leader-follower pair, derived from the models (Sections 2 and 3).

Nothing here is typed in from the paper: each function differentiates the error
definitions (2)/(13) along the models (1)/(22), eliminates the global coordinates,
and substitutes the controllers (15)/(26). The paper's printed equations are held
against these results in :mod:`formation_verify.proofs`.

All results are cached: they are derived once and instantiated per robot.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import sympy as sp

from formation_verify.symbolic.models import unicycle
from formation_verify.symbolic.symbols import PAIR, t

__all__ = [
    "ErrorDynamics",
    "frame_rotation",
    "kinematic_error_dynamics",
    "dynamic_error_dynamics",
    "kinematic_controller",
    "dynamic_controller",
    "kinematic_closed_loop",
    "dynamic_closed_loop",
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


def _tidy(expr: sp.Expr) -> sp.Expr:
    """Canonical form: trig sums expanded and recombined, so that equal things print alike."""
    return sp.collect(sp.trigsimp(sp.expand(sp.expand_trig(expr))), [P.vL, P.v, P.w], evaluate=True)


def _pose_errors_derivative(dynamic: bool) -> tuple[sp.Matrix, dict, tuple[sp.Symbol, ...]]:
    """d/dt of the follower-frame errors (13)->(2), with the global coordinates eliminated."""
    L, F = unicycle("L"), unicycle("F")
    p = sp.Matrix([L.x - F.x - P.dx, L.y - F.y - P.dy, L.th - F.th - P.dth])  # (13)
    e = frame_rotation(F.th) * p  # (2)
    rules = {**L.kinematics()}
    rules.update(F.force_controlled(P.u1, P.u2, P.m, P.j) if dynamic else F.kinematics())
    de = e.diff(t).subs(rules)
    xF, yF, thF = sp.symbols("x_F y_F th_F", real=True)
    # Invert (2)/(13): the leader's pose in terms of the follower's pose and the errors.
    c, s = sp.cos(F.th), sp.sin(F.th)
    leader = {
        L.x: F.x + P.dx + c * P.e_x - s * P.e_y,
        L.y: F.y + P.dy + s * P.e_x + c * P.e_y,
        L.th: F.th + P.dth + P.e_th,
    }
    names = {F.v: P.v, F.w: P.w, L.v: P.vL, L.w: P.wL}
    de = de.subs(leader).subs(names).subs({F.x: xF, F.y: yF, F.th: thF})
    return de, {"L": L, "F": F}, (xF, yF, thF)


@lru_cache(maxsize=None)
def kinematic_error_dynamics() -> ErrorDynamics:
    """Open-loop pair error dynamics, eq. (14), derived from (1) and (13) with all three offsets.

    Eq. (3) is the special case leader = R0 with zero offsets (see :func:`leader_error_dynamics`).
    """
    de, _, glob = _pose_errors_derivative(dynamic=False)
    rhs = {s: _tidy(d) for s, d in zip(P.kinematic_state, de)}
    left = tuple(sorted({g for e in rhs.values() for g in e.free_symbols & set(glob)}, key=str))
    return ErrorDynamics("kinematic open loop", ("(13)", "(14)"), P.kinematic_state, rhs, glob, left)


@lru_cache(maxsize=None)
def dynamic_error_dynamics() -> ErrorDynamics:
    """Open-loop pair error dynamics of the force-controlled model, eq. (25), from (22), (13), (24).

    The velocity errors (24) are e_v = v - v_L and e_w = w - w_L; the leader's
    accelerations appear as the symbols ``vdot_L``, ``wdot_L``.
    """
    de, robots, glob = _pose_errors_derivative(dynamic=True)
    L, F = robots["L"], robots["F"]
    ev_dot = sp.diff(F.v - L.v, t).subs(F.force_controlled(P.u1, P.u2, P.m, P.j))
    ew_dot = sp.diff(F.w - L.w, t).subs(F.force_controlled(P.u1, P.u2, P.m, P.j))
    accel = {sp.Derivative(L.v, t): P.vL_dot, sp.Derivative(L.w, t): P.wL_dot}
    velocity_errors = {P.v: P.vL + P.e_v, P.w: P.wL + P.e_w}  # (24) solved for v_i, w_i
    rhs = {s: _tidy(d.subs(velocity_errors)) for s, d in zip(P.kinematic_state, de)}
    rhs[P.e_v] = _tidy(ev_dot.subs(accel))
    rhs[P.e_w] = _tidy(ew_dot.subs(accel))
    left = tuple(sorted({g for e in rhs.values() for g in e.free_symbols & set(glob)}, key=str))
    return ErrorDynamics("dynamic open loop", ("(22)", "(24)", "(25)"), P.dynamic_state, rhs, glob, left)


def kinematic_controller() -> dict[sp.Symbol, sp.Expr]:
    """Follower velocities, eq. (15): w_i = w_(i-1) + c1 e_th, v_i = v_(i-1) + c2 e_x."""
    return {P.w: P.wL + P.c1 * P.e_th, P.v: P.vL + P.c2 * P.e_x}


def dynamic_controller() -> dict[sp.Symbol, sp.Expr]:
    """Follower forces, eq. (26): u1 = m (v'_(i-1) + c3 e_x - c4 e_v), u2 = j (w'_(i-1) + c5 e_th - c6 e_w)."""
    return {
        P.u1: P.m * (P.vL_dot + P.c3 * P.e_x - P.c4 * P.e_v),
        P.u2: P.j * (P.wL_dot + P.c5 * P.e_th - P.c6 * P.e_w),
    }


@lru_cache(maxsize=None)
def kinematic_closed_loop() -> ErrorDynamics:
    """Closed-loop pair error dynamics, eq. (16): (14) with the controller (15) substituted."""
    ed = kinematic_error_dynamics().subs(kinematic_controller())
    return ErrorDynamics("kinematic closed loop", ("(14)", "(15)", "(16)"), ed.state, ed.rhs,
                         ed.global_symbols, ed.residual_global)


@lru_cache(maxsize=None)
def dynamic_closed_loop() -> ErrorDynamics:
    """Closed-loop pair error dynamics, eq. (27): (25) with the controller (26) substituted."""
    ed = dynamic_error_dynamics().subs(dynamic_controller())
    return ErrorDynamics("dynamic closed loop", ("(25)", "(26)", "(27)"), ed.state, ed.rhs,
                         ed.global_symbols, ed.residual_global)


def _as_leader_of_r1(ed: ErrorDynamics, name: str, equations: tuple[str, ...]) -> ErrorDynamics:
    """R1 tracking R0: the leader is the reference (v_0, w_0) and the offsets are zero, eq. (2)."""
    zero = {P.dx: 0, P.dy: 0, P.dth: 0, P.vL: P.v0, P.wL: P.w0}
    out = ed.subs(zero)
    return ErrorDynamics(name, equations, out.state, out.rhs, out.global_symbols, out.residual_global)


@lru_cache(maxsize=None)
def leader_error_dynamics() -> ErrorDynamics:
    """Error dynamics of the swarm leader R1 with respect to R0, eq. (3), from (1) and (2)."""
    return _as_leader_of_r1(kinematic_error_dynamics(), "leader open loop", ("(2)", "(3)"))


@lru_cache(maxsize=None)
def leader_closed_loop() -> ErrorDynamics:
    """Eq. (6): (3) in closed loop with (5), i.e. (15) with v_(i-1), w_(i-1) replaced by v_0, w_0."""
    return _as_leader_of_r1(kinematic_closed_loop(), "leader closed loop", ("(3)", "(5)", "(6)"))
