"""The sampled-data (zero-order hold) pair error dynamics, derived from the model declarations.

Every robot evaluates its controller ((15) or (26), the model's :meth:`controller`) at the
sample times ``t_k = k H`` from the errors measured then and holds the command until
``t_(k+1)``.  The held errors are the symbols ``<e>_k`` (:func:`held`); the open-loop error
dynamics (14)/(25) of :func:`formation_verify.symbolic.pair.open_loop` with the inputs replaced by the
controller evaluated at the held errors are the sampled closed loop (:func:`sampled_closed_loop`).

The leader's data in the controller (``v_L, w_L`` for (15), ``vdot_L, wdot_L`` for (26)) are
taken at ``t_k`` too.  With all robots sampled synchronously they equal their current values
on ``[t_k, t_(k+1))``: a follower's leader holds its own command over the same interval
(its velocities (15), or its accelerations ``u/m``, ``u/j`` (22d-e), are constant), and for
R1 the reference is constant -- which is why only a constant ``v_0, w_0`` is supported (with
a time-varying reference R0 moves on under the held command, ``e_th' = w_0(t) - w_0(t_k)``,
and ``e = 0`` is not an equilibrium of the sampled loop).

:func:`sampled_split` linearizes the cascade split (4) of the sampled loop:
``x1' = Ac x1 + Bs x1_k`` (x2 = x2_k = 0, every ``w_L = w_0``, no heading offset ``dth``, as (38) needs) and ``x2' = Ac x2 + Bs x2_k``,
and checks on the derivation, exactly, that (i) the x1 rows at x2 = x2_k = 0 are linear in
``(x1, x1_k)`` (the sampled interconnection vanishes there), (ii) the x2 rows are linear in
``(x2, x2_k)`` and free of x1, and (iii) ``Ac + Bs`` is the continuous-time matrix of
(20)/(32), (17b)/(30): holding the command is the only difference.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import sympy as sp

from formation_verify.models import RobotModel, get_model
from formation_verify.symbolic.pair import closed_loop, open_loop
from formation_verify.symbolic.symbols import PAIR

__all__ = ["held", "sampled_closed_loop", "SampledSplit", "sampled_split"]


def held(s: sp.Symbol) -> sp.Symbol:
    """The value of error ``s`` at the last sample time t_k (``e_x`` -> ``e_x_k``)."""
    return sp.Symbol(f"{s.name}_k", real=True)


@lru_cache(maxsize=None)
def _sampled(model: RobotModel) -> dict[sp.Symbol, sp.Expr]:
    ed = open_loop(model)
    hold = {e: held(e) for e in model.error_state}
    law = {u: sp.sympify(expr).xreplace(hold) for u, expr in model.controller().items()}
    return {s: sp.expand(ed.rhs[s].subs(law)) for s in ed.state}


def sampled_closed_loop(model: str | RobotModel) -> dict[sp.Symbol, sp.Expr]:
    """Sampled pair error dynamics: (14)/(25) under (15)/(26) evaluated at the held errors ``e_k``.

    Error symbol -> right-hand side in the errors, the held errors (:func:`held`), the
    leader's data and the gains.  Substituting ``e_k = e`` gives the continuous closed loop
    (16)/(27) (checked in :func:`sampled_split`).
    """
    return dict(_sampled(get_model(model)))


@dataclass(frozen=True)
class SampledSplit:
    """One subsystem of the linearized sampled loop: ``x' = Ac x + Bs x_k`` on ``[t_k, t_(k+1))``.

    ``Ac``, ``Bs`` are exact sympy matrices in the pair gain symbols and ``w_0``.
    """

    model: str
    subsystem: str
    state: tuple[sp.Symbol, ...]
    Ac: sp.Matrix
    Bs: sp.Matrix


@lru_cache(maxsize=None)
def _split(model: RobotModel, subsystem: str) -> SampledSplit:
    rhs = _sampled(model)
    x1, x2 = tuple(model.x1), tuple(model.x2)
    if subsystem == "nominal":
        state, other = x1, x2
        zero = {**{s: 0 for s in x2}, **{held(s): 0 for s in x2}, PAIR.wL: PAIR.w0, PAIR.dth: 0}
    elif subsystem == "heading":
        state, other = x2, x1
        zero = {PAIR.dth: 0}
    else:
        raise ValueError(f"subsystem must be 'nominal' or 'heading', got {subsystem!r}")
    rows = sp.Matrix([sp.expand(rhs[s].xreplace(zero)) for s in state])
    xs, xk = sp.Matrix(state), sp.Matrix([held(s) for s in state])
    Ac, Bs = rows.jacobian(xs), rows.jacobian(xk)
    if any(M.has(s) for M in (Ac, Bs) for s in list(xs) + list(xk)) or \
            sp.simplify(rows - Ac * xs - Bs * xk) != sp.zeros(len(state), 1):
        raise ValueError(f"{model.name} sampled {subsystem} rows are not linear in (x, x_k): {list(rows)}")
    if subsystem == "heading" and any(rows.has(s) or rows.has(held(s)) for s in other):
        raise ValueError(f"{model.name} sampled heading rows depend on x1: {list(rows)}")
    # holding the command is the only difference: with x_k = x the continuous matrix of the cascade split
    cl = closed_loop(model).rhs
    cont = sp.Matrix([sp.expand(cl[s].xreplace(zero)) for s in state]).jacobian(xs)
    if subsystem == "nominal":
        cont = cont.xreplace({s: 0 for s in state})
    if sp.simplify(Ac + Bs - cont) != sp.zeros(len(state), len(state)):
        raise ValueError(f"{model.name} sampled {subsystem}: Ac + Bs is not the continuous-time matrix")
    stray = (Ac.free_symbols | Bs.free_symbols) - set(PAIR.gains.values()) - {PAIR.w0}
    if stray:
        raise ValueError(f"{model.name} sampled {subsystem} matrix depends on {sorted(map(str, stray))}")
    return SampledSplit(model.name, subsystem, state, Ac, Bs)


def sampled_split(model: str | RobotModel, subsystem: str) -> SampledSplit:
    """The linearized sampled subsystem ``x' = Ac x + Bs x_k`` of the cascade split (4), checked (module docstring)."""
    return _split(get_model(model), subsystem)
