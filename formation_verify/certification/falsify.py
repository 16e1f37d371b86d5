"""Falsification beside the certified bounds: the closed-loop error simulation and the necessity demo.

Nothing here proves anything.  :func:`simulate_errors` integrates every robot's closed-loop error
dynamics (16)/(27) through the numeric layer (CVODES), with an optional velocity disturbance; the
tests and benchmarks hold the certified envelopes and ultimate bounds against it (a certified
bound that a simulation leaves is a bug).  :func:`necessity_demo` illustrates the paper's
"only if" (Propositions 3.1/3.2) numerically.
"""
from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
import sympy as sp

from formation_verify.certification.robustness import disturbance_columns
from formation_verify.defaults import (FALSIFY_ABSTOL, FALSIFY_RELTOL, NECESSITY_CONVERGED, NECESSITY_DT,
                                       NECESSITY_T_END)
from formation_verify.expr import T as t
from formation_verify.models import get_model
from formation_verify.numeric import to_casadi
from formation_verify.spec import Spec
from formation_verify.symbolic.pair import closed_loop
from formation_verify.symbolic.symbols import PAIR

__all__ = ["simulate_errors", "necessity_demo", "error_size"]


def error_size(model: str) -> int:
    """Number of error components of one robot: the model's error state ((2)/(13), then (24) if any)."""
    return len(get_model(model).error_state)


def _needs_time(spec: Spec) -> bool:
    return spec.reference.v0_expr.has(t) or spec.reference.w0_expr.has(t)


def simulate_errors(spec: Spec, e0: np.ndarray, t_end: float, *, dt: float = 0.02,
                    disturbance: Any = None, t0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Integrate every robot's closed-loop error dynamics (16)/(27) through the numeric layer.

    ``e0`` has one row per robot (:func:`error_size` errors, in the order of the model's
    ``error_state``).  The right-hand sides are the derived closed loop
    (:func:`formation_verify.symbolic.pair.closed_loop`) of the registered model and its
    velocity recursion (15)/(24) (``velocity_recursion()``), translated to CasADi.
    ``disturbance(t) -> array(n)`` is an additive disturbance on each robot's linear
    velocity, held constant over each step ``dt``; it enters robot i's rows through the
    derived columns ``E_F`` and its followers' through ``E_L(e_th)``.
    Returns ``(times, errors)`` with ``errors[k, i, :]``.
    """
    declared, n = get_model(spec.model), spec.robots
    ed = closed_loop(declared)
    state_syms = tuple(declared.error_state)
    vel = declared.velocity_recursion()
    ns = len(state_syms)
    gnames = tuple(declared.all_gains)
    tt = ca.SX.sym("t")
    x = ca.SX.sym("x", n * ns)
    d = ca.SX.sym("d", n)
    mapping = {t: tt}
    v0 = to_casadi(spec.reference.v0_expr, mapping) if spec.reference.v0_expr.has(t) else float(spec.reference.v0_expr)
    w0 = to_casadi(spec.reference.w0_expr, mapping) if spec.reference.w0_expr.has(t) else float(spec.reference.w0_expr)
    EF, EL = disturbance_columns()
    vw: dict[int, tuple[Any, Any]] = {0: (v0, w0)}
    rhs = [None] * n
    for i in spec.formation.order:
        L = spec.formation.leaders[i - 1]
        e = x[(i - 1) * ns: i * ns]
        dth = float(spec.formation.offset(i)[2])
        vL, wL = vw[L]
        m = {s: e[k] for k, s in enumerate(state_syms)}
        m.update({PAIR.vL: vL, PAIR.wL: wL, PAIR.dth: dth})
        m.update({PAIR.gain(g): float(spec.gains.of(g, i)) for g in gnames})
        edot = ca.vertcat(*[to_casadi(ed.rhs[s], m) for s in state_syms])
        col_f = ca.vertcat(*[to_casadi(sp.sympify(c), m) if sp.sympify(c).free_symbols else float(c) for c in EF])
        col_l = ca.vertcat(*[to_casadi(sp.sympify(c), m) if sp.sympify(c).free_symbols else float(c) for c in EL])
        pad = lambda c: ca.vertcat(c[0], c[1], *([0] * (ns - 2)))  # noqa: E731  rows (e_x, e_y, 0...)
        edot = edot + pad(col_f) * d[i - 1] + (pad(col_l) * d[L - 1] if L > 0 else 0)
        rhs[i - 1] = edot
        vw[i] = (to_casadi(vel[PAIR.v], m), to_casadi(vel[PAIR.w], m))
    ode = ca.vertcat(*rhs)
    steps = int(round((t_end - t0) / dt))
    grid = t0 + dt * np.arange(steps + 1)
    tol = {"abstol": FALSIFY_ABSTOL, "reltol": FALSIFY_RELTOL}
    F = ca.integrator("F", "cvodes", {"x": x, "p": d, "t": tt, "ode": ode}, 0.0, dt, tol)
    out = np.zeros((steps + 1, n, ns))
    xk = np.asarray(e0, dtype=float).reshape(n * ns)
    out[0] = xk.reshape(n, ns)
    if disturbance is None and _needs_time(spec):
        # time-varying reference, no disturbance: one integrator with an output grid
        Fg = ca.integrator("F", "cvodes", {"x": x, "p": d, "t": tt, "ode": ode}, float(grid[0]), list(grid[1:]), tol)
        xs = np.asarray(Fg(x0=xk, p=np.zeros(n))["xf"])
        out[1:] = xs.T.reshape(steps, n, ns)
        return grid, out
    for k in range(steps):
        dk = np.zeros(n) if disturbance is None else np.asarray(disturbance(grid[k]), dtype=float)
        Fk = ca.integrator("F", "cvodes", {"x": x, "p": d, "t": tt, "ode": ode}, float(grid[k]), float(grid[k + 1]),
                           tol) if _needs_time(spec) else F
        xk = np.asarray(Fk(x0=xk, p=dk)["xf"]).ravel()
        out[k + 1] = xk.reshape(n, ns)
    return grid, out


def necessity_demo(spec: Spec, t_end: float = NECESSITY_T_END, dt: float = NECESSITY_DT) -> dict:
    """The paper's "only if", numerically: robot 1 starts with a lateral error ``e_y = 1`` (all else 0).

    With a reference that is not PE the nominal lateral error need not converge: for
    ``w0 = 0`` and ``e_th = 0``, (8) gives ``e_y' = -w0 e_x = 0``, so ``e_y`` stays at 1; for
    ``exp(-t)`` it settles at a non-zero value.  This is a simulation (:func:`simulate_errors`),
    an illustration and not a proof; the refusal itself rests on the PE analysis.
    """
    ns = error_size(spec.model)
    e0 = np.zeros((spec.robots, ns))
    e0[0, 1] = 1.0
    out = {"robot": 1, "component": "e_y", "e0": e0[0].tolist(), "t_end": t_end, "w0": spec.reference.as_dict()["w0"],
           "note": "numeric illustration of the 'only if' of Propositions 3.1/3.2 (simulation, not a proof)"}
    try:
        times, E = simulate_errors(spec, e0, t_end, dt=dt)
    except Exception as err:  # noqa: BLE001 -- a demonstration must never break certify
        out["error"] = f"simulation failed: {err}"
        return out
    n0, n1 = float(np.linalg.norm(E[0, 0])), float(np.linalg.norm(E[-1, 0]))
    half = len(times) // 2
    out.update({"e_y": [float(E[0, 0, 1]), float(E[-1, 0, 1])], "norm": [n0, n1],
                "norm_second_half_min": float(np.min(np.linalg.norm(E[half:, 0], axis=1))),
                "converged": bool(n1 <= NECESSITY_CONVERGED * n0)})
    return out
