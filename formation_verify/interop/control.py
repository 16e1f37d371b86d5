"""python-control interop: a robot's error dynamics as ``control`` systems (optional dependency).

* :func:`nominal_state_space` - the linearized nominal error system (20)/(32) of robot i for a
  *constant* reference, ``x1' = A(w0) x1 + B d`` with ``A(w0) = A0 + w0 A1`` the derived family
  (:func:`formation_verify.certification.family.family`), ``B`` the derived input column of a
  velocity disturbance on robot i (:func:`formation_verify.certification.robustness.disturbance_gains`,
  at ``e_th = 0``) and ``C = I``.
* :func:`error_system` - the time-varying closed-loop error dynamics (16)/(27) of robot i as a
  ``control.NonlinearIOSystem``; its state holds the errors of every robot on the path R0 -> ... -> Ri
  (robot i's rows need its leader's velocities, which the velocity recursion (15)/(24) computes from
  the leader's errors), input the velocity disturbance on robot i, outputs robot i's errors.  The
  rows are the numeric layer's :func:`formation_verify.numeric.error_function` (translated from the
  derivation), ``v0(t)``, ``w0(t)`` the spec's parsed reference translated by
  :func:`formation_verify.numeric.to_casadi`.

Nothing here certifies anything: these are views of the derived equations for control design and
simulation with python-control.  Requires ``control>=0.10`` (``pip install "formation-verify[control]"``).
"""
from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
import sympy as sp

try:
    import control as _ct
except ImportError as err:  # pragma: no cover - exercised only without the extra
    raise ImportError("formation_verify.interop.control needs python-control: "
                      "pip install \"formation-verify[control]\" (or pip install \"control>=0.10\")") from err

from formation_verify.certification.family import family
from formation_verify.certification.robustness import disturbance_columns, disturbance_gains
from formation_verify.errors import SpecError
from formation_verify.expr import T as _t
from formation_verify.expr import parse_constant
from formation_verify.models import get_model
from formation_verify.numeric import error_function, numeric_model, to_casadi
from formation_verify.numeric.translate import sx_function
from formation_verify.spec import Spec, paper_spec
from formation_verify.symbolic.symbols import PAIR

__all__ = ["nominal_state_space", "error_system"]


def _spec(spec_or_model: Spec | str, key: str = "spec") -> Spec:
    if isinstance(spec_or_model, Spec):
        return spec_or_model
    if isinstance(spec_or_model, str):
        return paper_spec(spec_or_model)  # raises a SpecError naming `model` for an unknown name
    raise SpecError(key, f"expected a Spec or a model name, got {type(spec_or_model).__name__}")


def _robot(spec: Spec, robot: Any) -> int:
    if isinstance(robot, bool) or not isinstance(robot, (int, np.integer)) or not 1 <= int(robot) <= spec.robots:
        raise SpecError("robot", f"expected an integer in 1..{spec.robots}, got {robot!r}")
    return int(robot)


def _state_name(name: str) -> str:
    """``ex`` -> ``e_x``, ``eth`` -> ``e_th`` (the family's names without the robot index)."""
    return f"e_{name[1:]}" if name.startswith("e") and not name.startswith("e_") and len(name) > 1 else name


def nominal_state_space(spec_or_model: Spec | str, robot: int = 1, w0: Any = None):
    """The linearized nominal error system of ``robot`` for a constant reference, as a ``control.StateSpace``.

    Parameters
    ----------
    spec_or_model : Spec or str
        A validated spec, or a registered model's name (then the paper's set-up of that model,
        :func:`formation_verify.spec.paper_spec`).
    robot : int
        1-based robot index; its gains are used.
    w0 : number or str, optional
        The constant reference angular velocity; by default the spec's ``reference.w0``, which must
        then be constant (a time-varying ``w0`` has no single linearization: SpecError naming
        ``reference.w0``).

    Returns ``control.StateSpace(A(w0), B, I, 0)`` with states named after the model's x1 (``e_x``,
    ``e_y``, ...), input ``d`` (velocity disturbance of the robot) and outputs equal to the states.
    """
    spec = _spec(spec_or_model)
    i = _robot(spec, robot)
    if w0 is None:
        expr = spec.reference.w0_expr
        if expr.has(_t):
            raise SpecError("reference.w0", f"{spec.reference.w0} depends on t; nominal_state_space needs a "
                                            "constant reference (use error_system for the time-varying one)")
        w = float(expr)
    else:
        w = float(parse_constant(w0 if isinstance(w0, (int, float)) else str(w0), key="w0"))
    gains = {g: spec.gains.of(g, i) for g in get_model(spec.model).gains}
    fam = family(spec.model, "nominal", gains)
    A = fam.numeric(w)
    B = np.array(disturbance_gains(spec.model)[0], dtype=float).reshape(-1, 1)
    names = [_state_name(s) for s in fam.state]
    return _ct.ss(A, B, np.eye(fam.size), np.zeros((fam.size, 1)), states=names, inputs=["d"], outputs=names,
                  name=f"{spec.model}_nominal_{i}")


def _velocity_function(spec: Spec) -> ca.Function:
    """Robot k's velocities from its leader's and its own errors, the derived recursion (15)/(24)."""
    m = get_model(spec.model)
    vel = m.velocity_recursion()
    gains = tuple(PAIR.gain(g) for g in numeric_model(spec.model).gains)
    return sx_function(f"{spec.model}_velocity", [("e", tuple(m.error_state)), ("leader_vel", (PAIR.vL, PAIR.wL)),
                                                  ("gains", gains), ("dth", (PAIR.dth,))],
                       [("vel", [vel[PAIR.v], vel[PAIR.w]])])


def error_system(spec: Spec, robot: int = 1):
    """The time-varying closed-loop error system of ``robot`` as a ``control.NonlinearIOSystem``.

    State: the errors (the model's ``error_state``) of every robot on the path from R0 to ``robot``,
    in that order (robot ``robot`` last); input ``d``: an additive disturbance on the robot's linear
    velocity (entering through the derived column ``E_F(e_th)``); outputs: the robot's errors.
    Time is the spec's reference time ``t`` (``v0(t)``, ``w0(t)``).
    """
    if not isinstance(spec, Spec):
        raise SpecError("spec", f"expected a Spec, got {type(spec).__name__}")
    i = _robot(spec, robot)
    declared = get_model(spec.model)
    names = [str(s) for s in declared.error_state]
    ns = len(names)
    path = [i]
    while spec.formation.leaders[path[0] - 1] > 0:
        path.insert(0, spec.formation.leaders[path[0] - 1])
    gnames = numeric_model(spec.model).gains
    F, V = error_function(spec.model), _velocity_function(spec)
    tt, x, d = ca.SX.sym("t"), ca.SX.sym("x", ns * len(path)), ca.SX.sym("d")
    vL = to_casadi(spec.reference.v0_expr, {_t: tt}) if spec.reference.v0_expr.has(_t) \
        else float(spec.reference.v0_expr)
    wL = to_casadi(spec.reference.w0_expr, {_t: tt}) if spec.reference.w0_expr.has(_t) \
        else float(spec.reference.w0_expr)
    lv = ca.vertcat(vL, wL)
    rows = []
    for pos, k in enumerate(path):
        e = x[pos * ns:(pos + 1) * ns]
        g = ca.DM([float(spec.gains.of(name, k)) for name in gnames])
        dth = float(spec.formation.offset(k)[2])
        rows.append(F(e, lv, g, dth))
        lv = V(e, lv, g, dth)
    # the robot's own velocity disturbance enters its (e_x, e_y) rows through E_F (derived, (13)/(2))
    EF = disturbance_columns()[0]
    e_i = x[(len(path) - 1) * ns:]
    sub = {s: e_i[k] for k, s in enumerate(declared.error_state)}
    sub[PAIR.dth] = float(spec.formation.offset(i)[2])
    col = [to_casadi(sp.sympify(c), sub) if sp.sympify(c).free_symbols else float(c) for c in EF]
    rows[-1] = rows[-1] + ca.vertcat(col[0] * d, col[1] * d, *([0] * (ns - 2)))
    rhs = ca.Function(f"{spec.model}_error_system_{i}", [tt, x, d], [ca.vertcat(*rows)])
    lo = (len(path) - 1) * ns

    def updfcn(t, xs, u, params=None):
        return np.asarray(rhs(float(t), np.asarray(xs, dtype=float), float(np.ravel(u)[0]))).ravel()

    def outfcn(t, xs, u, params=None):
        return np.asarray(xs, dtype=float)[lo:]

    states = [f"{n}_{k}" for k in path for n in names]
    return _ct.nlsys(updfcn, outfcn, states=states, inputs=["d"], outputs=[f"{n}_{i}" for n in names],
                     name=f"{spec.model}_error_system_{i}")
