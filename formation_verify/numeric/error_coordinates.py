"""The closed loop in error coordinates: the pair error dynamics (16)/(27) composed along the tree.

The formation errors converge, so an error-controlled integrator takes ever longer steps once
the transient is over, while the global poses keep turning with the reference (w0 = 3 rad/s
limits a global-coordinate step to a fraction of a second for all of the run).  The robots'
errors form a closed system driven only by the reference velocities v0(t), w0(t): robot i's
error dynamics (16)/(27) need its leader's velocities, which are what the leader sends (its
controller outputs (15), or its velocity states (24)), themselves functions of the leader's
errors and *its* leader's velocities.  R0's pose is not part of that system; it is integrated
on its own (:func:`reference_rhs`) and the global poses are reconstructed algebraically from it
and the errors, robot by robot along the tree, by the inverse of the error map (13)/(2)
(:func:`inverse_error_map`, solved by sympy from :func:`~formation_verify.symbolic.pair.pose_errors`
and checked by substitution in the tests).  Nothing here types an equation: every Function is
translated from the derivation (:mod:`formation_verify.symbolic`), the model's controller and
velocity recursion.

* :func:`error_link_function` - one robot: ``(leader_vel, e, par) -> (vel_out, e_dot)``;
* :func:`formation_error_rhs` - every robot: ``(t, e, p, d) -> e_dot`` (``d`` has no entries);
* :func:`formation_from_errors` - global states from R0's pose, the reference velocities and the errors;
* :func:`errors_from_formation` - the errors of global states (initial state, schedule switches);
* :func:`reference_rhs` - R0's kinematics (1) under v0(t), w0(t).

The layout of ``p`` is that of :func:`~formation_verify.numeric.compose.formation_rhs` (per robot:
offsets, gains, parameters); ``e`` holds each robot's error state (the model's ``error_state``),
robot-major.  Disturbances are not supported here (a disturbance on the global pose needs the
global heading); :mod:`formation_verify.simulation.run` integrates those in global coordinates.
"""
from __future__ import annotations

from functools import lru_cache
from typing import Any, Sequence

import casadi as ca
import sympy as sp

from formation_verify.defaults import CHAIN_BLOCK, FOLD_ABOVE
from formation_verify.numeric.compose import (ModelLike, _levels, _reference, is_chain, parameter_names,
                                              state_names)
from formation_verify.numeric.functions import LEADER_POSE, OFFSET, POSE, errors_in_globals, reference_plant_function
from formation_verify.numeric.model_view import NumericModel, numeric_model
from formation_verify.numeric.translate import TranslationError, sx_function
from formation_verify.symbolic.symbols import PAIR as P

__all__ = ["inverse_error_map", "error_link_function", "formation_error_rhs", "formation_from_errors",
           "formation_from_errors_wide", "wide_reconstruct_link", "wide_split_reconstruct_links",
           "inverse_error_map_trig",
           "errors_from_formation", "reference_rhs", "error_state_size"]

#: The leader's velocities as the pair symbols see them.
_LEADER_VEL = (P.vL, P.wL)


def error_state_size(model: ModelLike) -> int:
    """Entries of one robot's error state (the model's ``error_state``: 3 for (16), 5 for (27))."""
    return len(numeric_model(model).error_state)


def _global_unknowns(m: NumericModel) -> tuple[sp.Symbol, ...]:
    return tuple(POSE) + tuple(m.velocity_states)


@lru_cache(maxsize=None)
def inverse_error_map(model: NumericModel) -> dict[sp.Symbol, sp.Expr]:
    """See :func:`_inverse_error_map` (the map with cos and sin of the solved heading back-substituted)."""
    sol, trig = _inverse_error_map(model)
    if trig is None:
        return sol
    turned, C, S = trig
    back = {C: sp.cos(sol[turned]), S: sp.sin(sol[turned])}
    return {u: v.xreplace(back) for u, v in sol.items()}


@lru_cache(maxsize=None)
def inverse_error_map_trig(model: NumericModel) -> tuple[dict[sp.Symbol, sp.Expr], tuple[sp.Symbol, sp.Symbol, sp.Symbol]] | None:
    """The inverse error map with the cos and sin of the solved heading as symbols: ``(map, (heading, C, S))``
    (``C = cos(heading)``, ``S = sin(heading)``, the heading's own entry free of them), or None when the
    map has no such trigonometric part."""
    sol, trig = _inverse_error_map(model)
    return None if trig is None else (sol, trig)


def _inverse_error_map(model: NumericModel) -> tuple[dict[sp.Symbol, sp.Expr], Any]:
    """The follower's global state in terms of its errors, its leader's pose and velocities: (13)/(2), (24) inverted.

    Solves ``e = errors_in_globals(model)`` for the follower's pose (and velocity states):
    the equations with a single unknown first (the heading from e_th, the velocities from
    (24)), then the remaining ones, linear in the position once the heading is known, with
    cos and sin of the solved heading as symbols ``C``, ``S`` and the result reduced modulo
    ``C^2 + S^2 - 1``.  Raises TranslationError if the map is not uniquely solvable that way.
    """
    m = model
    defs = errors_in_globals(m)
    unknowns = _global_unknowns(m)
    sol: dict[sp.Symbol, sp.Expr] = {}
    trig_part = None
    pending = [(e, defs[e]) for e in m.error_state]
    progress = True
    while pending and progress:
        progress = False
        for item in list(pending):
            e, expr = item
            free = [u for u in unknowns if u not in sol and expr.has(u)]
            if len(free) == 1 and not any(expr.has(f(free[0])) for f in (sp.cos, sp.sin)):
                roots = sp.solve(sp.Eq(e, expr.xreplace(sol)), free[0], dict=True)
                if len(roots) != 1:
                    raise TranslationError(f"{m.name}: cannot invert the error map for {free[0]}")
                sol[free[0]] = roots[0][free[0]]
                pending.remove(item)
                progress = True
    if pending:
        C, S = sp.symbols("C S", real=True)
        turned = [u for u in sol if any(expr.has(f(u)) for _, expr in pending for f in (sp.cos, sp.sin))]
        if len(turned) != 1:
            raise TranslationError(f"{m.name}: the error map is not linear in the position after the heading")
        trig = {sp.cos(turned[0]): C, sp.sin(turned[0]): S}
        trig_part = (turned[0], C, S)
        rest = [u for u in unknowns if u not in sol]
        eqs = [sp.expand(expr.xreplace(trig)) - e for e, expr in pending]
        A, b = sp.linear_eq_to_matrix(eqs, rest)
        if A.free_symbols & set(rest) or len(eqs) != len(rest):
            raise TranslationError(f"{m.name}: the error map is not linear in {rest}")
        ideal = [C ** 2 + S ** 2 - 1]
        for u, v in zip(rest, A.LUsolve(b)):
            num, den = sp.fraction(sp.cancel(sp.together(v)))
            num_r = sp.reduced(sp.expand(num), ideal, C, S)[1]
            den_r = sp.reduced(sp.expand(den), ideal, C, S)[1]
            sol[u] = sp.expand(num_r / den_r)
    missing = set(unknowns) - set(sol)
    if missing:
        raise TranslationError(f"{m.name}: no inverse of the error map for {sorted(map(str, missing))}")
    return sol, trig_part


def _gain_symbols(m: NumericModel) -> tuple[sp.Symbol, ...]:
    return tuple(P.gain(g) for g in m.gains)


def _par_symbols(m: NumericModel) -> tuple[sp.Symbol, ...]:
    """One robot's parameter vector of :func:`~formation_verify.numeric.compose.formation_rhs` as pair symbols."""
    return tuple(OFFSET) + _gain_symbols(m) + tuple(P.gain(p) for p in m.parameters)


@lru_cache(maxsize=None)
def _sent_velocities(m: NumericModel) -> tuple[sp.Expr, sp.Expr]:
    """What a robot sends its followers, in its errors and its leader's velocities: its velocity
    states (the inverse of (24)) or, without velocity states, its controller outputs (15)."""
    if m.velocity_states:
        inv = inverse_error_map(m)
        return tuple(inv[s] for s in m.velocity_states)  # type: ignore[return-value]
    ctl = m.controller()
    out = tuple(ctl[u] for u in m.inputs)
    allowed = set(m.error_state) | set(_LEADER_VEL) | set(_gain_symbols(m))
    stray = set().union(*(e.free_symbols for e in out)) - allowed
    if stray:
        raise TranslationError(f"{m.name}: the controller needs {sorted(map(str, stray))} in error coordinates")
    return out  # type: ignore[return-value]


def error_link_function(model: ModelLike) -> ca.Function:
    """One robot in error coordinates: ``(leader_vel, e, par) -> (vel_out, e_dot)``, eqs. (16)/(27).

    ``e_dot`` is the derived closed-loop pair error dynamics (16)/(27); ``vel_out`` what the
    robot sends to its followers (:func:`_sent_velocities`); ``par`` the robot's block of ``p``.
    """
    return _error_link(numeric_model(model))


@lru_cache(maxsize=None)
def _error_link(m: NumericModel) -> ca.Function:
    ed = m.closed_loop()
    if ed.residual_global:
        raise TranslationError(f"{ed.name} still depends on global coordinates {ed.residual_global}")
    par = _par_symbols(m)
    allowed = set(ed.state) | set(_LEADER_VEL) | set(par)
    rhs = [ed.rhs[s] for s in ed.state]
    stray = set().union(*(e.free_symbols for e in rhs)) - allowed
    if stray:
        raise TranslationError(f"{ed.name} needs {sorted(map(str, stray))} besides the errors and the leader's velocities")
    return sx_function(f"error_link_{m.name}", [("leader_vel", _LEADER_VEL), ("e", ed.state), ("par", par)],
                       [("vel_out", list(_sent_velocities(m))), ("e_dot", rhs)])


@lru_cache(maxsize=None)
def _reconstruct_link(m: NumericModel) -> ca.Function:
    """``(leader_pose, leader_vel, e, par) -> (pose_out, vel_out, state)``: the inverse map, one robot."""
    inv = inverse_error_map(m)
    state = [inv[s] for s in POSE] + [inv[s] for s in m.velocity_states]
    return sx_function(f"from_errors_{m.name}",
                       [("leader_pose", LEADER_POSE), ("leader_vel", _LEADER_VEL), ("e", m.error_state),
                        ("par", _par_symbols(m))],
                       [("pose_out", state[:3]), ("vel_out", list(_sent_velocities(m))), ("state", state)])


@lru_cache(maxsize=None)
def _to_errors_link(m: NumericModel) -> ca.Function:
    """``(leader_pose, leader_vel, state, par) -> (pose_out, vel_out, e)``: the error map (13)/(2), (24), one robot."""
    defs = errors_in_globals(m)
    e = [defs[s] for s in m.error_state]
    sent = [sp.sympify(v).xreplace(defs) for v in _sent_velocities(m)]
    return sx_function(f"to_errors_{m.name}",
                       [("leader_pose", LEADER_POSE), ("leader_vel", _LEADER_VEL),
                        ("state", tuple(POSE) + tuple(m.velocity_states)), ("par", _par_symbols(m))],
                       [("pose_out", list(POSE)), ("vel_out", sent), ("e", e)])


@lru_cache(maxsize=None)
def _block(link: ca.Function, k: int, size: int) -> ca.Function:
    """``size`` consecutive ``link`` along a chain (the first ``k`` outputs feed the next link's first ``k``
    inputs), expanded into one SX Function; outputs: the last robot's ``k`` data, then the other outputs of all."""
    acc = link.mapaccum(f"{link.name()}_acc", size, list(range(k)), list(range(k)))
    ins = [ca.SX.sym(link.name_in(i), link.size1_in(i), 1 if i < k else size) for i in range(link.n_in())]
    out = acc.call(ins)
    outs = [o[:, -1] for o in out[:k]] + list(out[k:])
    return ca.Function(f"{link.name()}_block{size}", ins, outs, link.name_in(), link.name_out(), {"cse": True})


def _compose(link: ca.Function, k: int, leaders: tuple[int, ...], lead: list[Any], robot_inputs: list[Any],
             block: int = CHAIN_BLOCK) -> list[Any]:
    """Evaluate ``link`` for every robot of the tree; returns its outputs after the first ``k`` (columns = robots).

    ``lead`` are R0's ``k`` data; ``robot_inputs`` the per-robot inputs as matrices with one column
    per robot.  A chain of more than :data:`~formation_verify.defaults.FOLD_ABOVE` robots is folded
    in expanded blocks of ``block`` links (constant graph size); any other tree is evaluated level by
    level (``Function.map``)."""
    n = len(leaders)
    n_extra = link.n_out() - k
    if is_chain(leaders) and n > FOLD_ABOVE:
        q, r = divmod(n, block) if block > 1 else (0, n)
        parts: list[list[Any]] = [[] for _ in range(n_extra)]
        lo = 0
        for count, fn, width in ((q, _block(link, k, block) if q else None, block), (r, link, 1)):
            if not count:
                continue
            acc = fn.mapaccum(f"{fn.name()}_chain{count}", count, list(range(k)), list(range(k)))
            hi = lo + count * width
            out = acc(*lead, *[a[:, lo:hi] for a in robot_inputs])
            lead = [o[:, -1] for o in out[:k]]
            for j in range(n_extra):
                parts[j].append(out[k + j])
            lo = hi
        return [ca.horzcat(*p) for p in parts]
    data: list[list[Any]] = [list(lead)] + [[None] * k for _ in range(n)]
    cols: list[list[Any]] = [[None] * (n + 1) for _ in range(n_extra)]
    for level in _levels(leaders):
        L = [leaders[i - 1] for i in level]
        args = [ca.horzcat(*[data[l][j] for l in L]) for j in range(k)]
        args += [ca.horzcat(*[a[:, i - 1] for i in level]) for a in robot_inputs]
        f = link if len(level) == 1 else link.map(len(level))
        out = f(*args)
        out = [out] if link.n_out() == 1 else list(out)
        for c, i in enumerate(level):
            data[i] = [o[:, c] for o in out[:k]]
            for j in range(n_extra):
                cols[j][i] = out[k + j][:, c]
    return [ca.horzcat(*c[1:]) for c in cols]


def _reference_velocities(v0: Any, w0: Any, t: Any) -> Any:
    (v0e, _), (w0e, _) = _reference(v0, t, "reference.v0"), _reference(w0, t, "reference.w0")
    return ca.vertcat(v0e, w0e)


def formation_error_rhs(leaders: Sequence[int], model: ModelLike, *, v0: Any, w0: Any) -> ca.Function:
    """The closed loop of n robots in error coordinates: every robot's (16)/(27) along the tree.

    Returns ``(t, e, p, d) -> e_dot`` (``d`` is an empty input, for the integrators' signature);
    R0 sends ``(v0(t), w0(t))``.  Composition as :func:`~formation_verify.numeric.compose.formation_rhs`.
    """
    m = numeric_model(model)
    leaders = tuple(int(v) for v in getattr(leaders, "leaders", leaders))
    n, ne, npar = len(leaders), error_state_size(m), len(parameter_names(m))
    t, e, p, d = ca.MX.sym("t"), ca.MX.sym("e", ne * n), ca.MX.sym("p", npar * n), ca.MX.sym("d", 0, 1)
    (e_dot,) = _compose(error_link_function(m), 1, leaders, [_reference_velocities(v0, w0, t)],
                        [ca.reshape(e, ne, n), ca.reshape(p, npar, n)])
    return ca.Function(f"formation_error_rhs_{m.name}", [t, e, p, d], [ca.vec(e_dot)], ["t", "e", "p", "d"],
                       ["e_dot"])


@lru_cache(maxsize=None)
def _split_reconstruct_links(m: NumericModel) -> tuple[ca.Function, ca.Function] | None:
    """:func:`_reconstruct_link` in two parts around the cos and sin of the solved heading (None without them):
    ``(leader_pose, leader_vel, e, par) -> heading`` and ``(leader_pose, leader_vel, e, par, cs) -> (pose_out,
    vel_out, state)`` with ``cs = (cos, sin)`` of that heading (computed in between, by the caller)."""
    parts = inverse_error_map_trig(m)
    if parts is None:
        return None
    sol, (heading, C, S) = parts
    state = [sol[s] for s in POSE] + [sol[s] for s in m.velocity_states]
    sent = [sp.sympify(v).xreplace(inverse_error_map(m)) for v in _sent_velocities(m)]
    if any(e.has(sp.cos, sp.sin) for e in state + sent) or sol[heading].has(C, S):
        return None
    ins = [("leader_pose", LEADER_POSE), ("leader_vel", _LEADER_VEL), ("e", m.error_state), ("par", _par_symbols(m))]
    head = sx_function(f"heading_{m.name}", ins, [("heading", [sol[heading]])])
    rest = sx_function(f"from_errors_cs_{m.name}", ins + [("cs", (C, S))],
                       [("pose_out", state[:3]), ("vel_out", sent), ("state", state)])
    return head, rest


def _wide(link: ca.Function, width: int, shared: tuple[int, ...]) -> ca.Function:
    """``link`` at ``width`` times, one SX Function; inputs and outputs the column-major vectors of
    (entries x times), the inputs ``shared`` taken once for all the times."""
    ins = [ca.SX.sym(link.name_in(k), link.size1_in(k) * (1 if k in shared else width)) for k in range(link.n_in())]
    mapped = link.map(f"{link.name()}_map", "serial", width, list(shared), [])
    outs = mapped(*[a if k in shared else ca.reshape(a, link.size1_in(k), width) for k, a in enumerate(ins)])
    outs = [outs] if link.n_out() == 1 else outs
    return ca.Function(f"{link.name()}_w{width}", ins, [ca.vec(o) for o in outs], link.name_in(), link.name_out(),
                       {"cse": True})


@lru_cache(maxsize=None)
def wide_split_reconstruct_links(model: ModelLike, width: int) -> tuple[ca.Function, ca.Function] | None:
    """:func:`_split_reconstruct_links` at ``width`` times each (as :func:`wide_reconstruct_link`; ``par``
    shared), or None: the compiled reconstruction evaluates the heading's cos and sin of all the times in
    between, in one loop that the C compiler vectorizes (:mod:`formation_verify.numeric.reconstruct`)."""
    links = _split_reconstruct_links(numeric_model(model))
    return None if links is None else tuple(_wide(f, width, (3,)) for f in links)  # type: ignore[return-value]


def wide_reconstruct_link(model: ModelLike, width: int) -> ca.Function:
    """One robot's inverse error map at ``width`` times, one SX Function (see :func:`_wide_reconstruct_link`);
    the link that :func:`formation_from_errors_wide` composes along the tree and that the compiled
    reconstruction (:mod:`formation_verify.numeric.reconstruct`) calls from its C loop."""
    return _wide_reconstruct_link(numeric_model(model), width)


@lru_cache(maxsize=None)
def _wide_reconstruct_link(m: NumericModel, width: int) -> ca.Function:
    """:func:`_reconstruct_link` at ``width`` times at once, one SX Function: ``(leader_pose (3 width),
    leader_vel (2 width), e (n_e width), par) -> (pose_out, vel_out, state (n_s width))``, each input and
    output the column-major vector of (entries x times); ``par`` shared by the times."""
    link = _reconstruct_link(m)
    ins = [ca.SX.sym(link.name_in(k), link.size1_in(k) * (width if k < 3 else 1)) for k in range(4)]
    mapped = link.map(f"{link.name()}_map", "serial", width, [3], [])
    outs = mapped(*[ca.reshape(a, link.size1_in(k), width) if k < 3 else a for k, a in enumerate(ins)])
    return ca.Function(f"{link.name()}_w{width}", ins, [ca.vec(o) for o in outs], link.name_in(), link.name_out(),
                       {"cse": True})


@lru_cache(maxsize=32)
def formation_from_errors_wide(leaders: tuple[int, ...], model: NumericModel, width: int) -> ca.Function:
    """:func:`formation_from_errors` at ``width`` times per call.

    ``(R0 (3 x width), V (2 x width), E (n_e n x width), p) -> X (n_s n x width)``: columns are
    times, ``E`` and ``X`` laid out as the integrators' records (robot-major); ``p`` as for
    :func:`formation_from_errors` (one parameter vector for all the times).  The tree is composed
    once per call, each robot's inverse map evaluated on all ``width`` times in one expanded SX
    block, so the composition's overhead is paid once per robot and call, not per time."""
    m = numeric_model(model)
    n, ne, ns, npar = len(leaders), error_state_size(m), len(state_names(m)), len(parameter_names(m))
    r0, vel = ca.MX.sym("R0", 3, width), ca.MX.sym("V", 2, width)
    e, p = ca.MX.sym("E", ne * n, width), ca.MX.sym("p", npar * n)
    # robot i's (n_e x width) block as column i: E[ne i + j, c] -> W[j + ne c, i]
    to_robot = [i + n * c for i in range(n) for c in range(width)]
    W = ca.reshape(ca.reshape(e, ne, n * width)[:, to_robot], ne * width, n)
    (S,) = _compose(_wide_reconstruct_link(m, width), 2, leaders, [ca.vec(r0), ca.vec(vel)],
                    [W, ca.reshape(p, npar, n)], block=1)
    to_time = [c + width * i for c in range(width) for i in range(n)]  # S[j + ns c, i] -> X[ns i + j, c]
    X = ca.reshape(ca.reshape(S, ns, width * n)[:, to_time], ns * n, width)
    return ca.Function(f"from_errors_w{width}_{m.name}", [r0, vel, e, p], [X], ["R0", "V", "E", "p"], ["X"])


def formation_from_errors(leaders: Sequence[int], model: ModelLike) -> ca.Function:
    """Global states from R0's pose, the reference velocities and the errors: (13)/(2), (24) inverted along the tree.

    ``(r0_pose, ref_vel, e, p) -> x`` with ``x`` laid out as the state of
    :func:`~formation_verify.numeric.compose.formation_rhs` (R0's pose, then each robot's plant state).
    """
    return _formation_from_errors(tuple(int(v) for v in getattr(leaders, "leaders", leaders)), numeric_model(model))


@lru_cache(maxsize=32)
def _formation_from_errors(leaders: tuple[int, ...], m: NumericModel) -> ca.Function:
    n, ne, npar = len(leaders), error_state_size(m), len(parameter_names(m))
    r0, vel, e, p = ca.MX.sym("r0_pose", 3), ca.MX.sym("ref_vel", 2), ca.MX.sym("e", ne * n), ca.MX.sym("p", npar * n)
    (states,) = _compose(_reconstruct_link(m), 2, leaders, [r0, vel], [ca.reshape(e, ne, n), ca.reshape(p, npar, n)])
    return ca.Function(f"from_errors_{m.name}", [r0, vel, e, p], [ca.vertcat(r0, ca.vec(states))],
                       ["r0_pose", "ref_vel", "e", "p"], ["x"])


def errors_from_formation(leaders: Sequence[int], model: ModelLike) -> ca.Function:
    """The error state of global states, (13)/(2) and (24) along the tree: ``(x, ref_vel, p) -> e``."""
    return _errors_from_formation(tuple(int(v) for v in getattr(leaders, "leaders", leaders)), numeric_model(model))


@lru_cache(maxsize=32)
def _errors_from_formation(leaders: tuple[int, ...], m: NumericModel) -> ca.Function:
    n, ns, npar = len(leaders), len(state_names(m)), len(parameter_names(m))
    x, vel, p = ca.MX.sym("x", 3 + ns * n), ca.MX.sym("ref_vel", 2), ca.MX.sym("p", npar * n)
    (errs,) = _compose(_to_errors_link(m), 2, leaders, [x[0:3], vel], [ca.reshape(x[3:], ns, n), ca.reshape(p, npar, n)])
    return ca.Function(f"to_errors_{m.name}", [x, vel, p], [ca.vec(errs)], ["x", "ref_vel", "p"], ["e"])


def reference_rhs(*, v0: Any, w0: Any) -> ca.Function:
    """R0's kinematics (1) under the reference velocities: ``(t, x0, p, d) -> x0_dot`` (``p``, ``d`` empty)."""
    t, x, p, d = ca.MX.sym("t"), ca.MX.sym("x", 3), ca.MX.sym("p", 0, 1), ca.MX.sym("d", 0, 1)
    rhs = reference_plant_function()(x, _reference_velocities(v0, w0, t))
    return ca.Function("reference_rhs", [t, x, p, d], [rhs], ["t", "x", "p", "d"], ["x_dot"])
