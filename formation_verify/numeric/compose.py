"""The n-robot closed loop, composed from the per-robot Functions along the formation tree.

:func:`formation_rhs` calls the per-robot link (controller feeding plant) once per depth
level of the tree (``Function.map``), or, for a chain R0 -> R1 -> ... -> Rn, folds it
along the chain (``Function.mapaccum``), so the graph grows linearly with n (or stays
constant) and no symbolic expression grows with the depth of the tree.  Everything is
generic over the model's declaration (:mod:`formation_verify.numeric.model_view`).
"""
from __future__ import annotations

from functools import lru_cache
from typing import Any, Sequence, Union

import casadi as ca
import sympy as sp

from formation_verify.defaults import CHAIN_BLOCK, FOLD_ABOVE
from formation_verify.errors import SpecError
from formation_verify.models import RobotModel
from formation_verify.numeric.model_view import DRIVE_CHANNELS, POSE_NAMES, NumericModel, numeric_model
from formation_verify.numeric.functions import (controller_function, pair_error_function, plant_function,
                                                reference_plant_function, state_group)
from formation_verify.numeric.translate import to_casadi
from formation_verify.spec import Formation
from formation_verify.symbolic.symbols import t as T_SYMBOL

#: A model given by its registered name, its declaration or its numeric view.
ModelLike = Union[str, RobotModel, NumericModel]

__all__ = [
    "state_names", "parameter_names", "disturbance_channels", "link_function", "formation_rhs",
    "formation_observation", "formation_outputs", "is_chain",
]


def state_names(model: ModelLike) -> tuple[str, ...]:
    """Per-robot global state of :func:`formation_rhs`: the model's plant state (pose first)."""
    return tuple(numeric_model(model).plant_state)


def parameter_names(model: ModelLike) -> tuple[str, ...]:
    """Per-robot parameters of :func:`formation_rhs`: offsets of (13), gains, then the model's parameters."""
    m = numeric_model(model)
    return ("dx", "dy", "dth") + tuple(m.gains) + tuple(m.parameters)


def disturbance_channels(model: ModelLike) -> tuple[str, ...]:
    """Additive disturbance channels per robot, in the order of the ``d`` input of :func:`formation_rhs`.

    ``x``, ``y``, ``th`` add to the pose derivatives of (1)/(22a-c); ``v``, ``w`` add to
    the velocities that drive the kinematics (1)/(22a-c); ``<s>_dot`` add to the
    derivative of each velocity state s ((22d-e): ``v_dot``, ``w_dot``).
    """
    m = numeric_model(model)
    return POSE_NAMES + DRIVE_CHANNELS + tuple(f"{s}_dot" for s in m.plant_state[len(POSE_NAMES):])


def _leader_data(m: NumericModel) -> int:
    """Number of leader data a robot receives: pose, velocities[, acceleration]."""
    return 3 if m.uses_leader_acceleration else 2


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



def _call(f: ca.Function, columns: list[list[Any]]) -> list[Any]:
    """Evaluate ``f`` on k robots at once (``columns[arg][robot]``), mapped when k > 1."""
    k = len(columns[0])
    if k == 1:
        return [f(*[c[0] for c in columns])] if f.n_out() == 1 else list(f(*[c[0] for c in columns]))
    out = f.map(k)(*[ca.horzcat(*c) for c in columns])
    return [out] if f.n_out() == 1 else list(out)


def link_function(model: ModelLike) -> ca.Function:
    """One robot of the loop, the model's controller (15)/(26) feeding its plant (1)/(22).

    ``(leader_pose, leader_vel[, leader_acc], state, par, d) -> (pose_out, vel_out[, acc_out],
    state_dot, u)``; ``leader_acc``/``acc_out`` when the controller uses the leader's
    acceleration.  ``pose_out``, ``vel_out``, ``acc_out`` are what the robot sends to its
    followers: its pose, its velocities (its velocity states, or without velocity states
    its commanded velocities) and its acceleration, *without* the disturbance, which the
    robot does not know.  The disturbance channels are :func:`disturbance_channels`.
    """
    return _link_function(numeric_model(model))


@lru_cache(maxsize=None)
def _link_function(m: NumericModel) -> ca.Function:
    ns, npar, nd, ng = len(m.plant_state), len(parameter_names(m)), len(disturbance_channels(m)), len(m.gains)
    lp, lv, d = ca.SX.sym("leader_pose", 3), ca.SX.sym("leader_vel", 2), ca.SX.sym("d", nd)
    leader = [lp, lv] + ([ca.SX.sym("leader_acc", 2)] if m.uses_leader_acceleration else [])
    state, par = ca.SX.sym(state_group(m), ns), ca.SX.sym("par", npar)
    pose = state[0:3]
    vel = [state[3:ns]] if m.velocity_states else []
    params = [par[3 + ng:npar]] if m.parameters else []
    u = controller_function(m)(*leader, pose, *vel, par[0:3], par[3:3 + ng], *params)
    plant = plant_function(m)
    if m.velocity_states:  # the velocity states drive the kinematics: d_v, d_w add to them there
        sd = plant(state, u, *params)
        sd_kin = plant(state + ca.vertcat(ca.DM.zeros(3, 1), d[3:5]), u, *params)
        state_dot = ca.vertcat(sd_kin[0:3] + d[0:3], sd[3:ns] + d[5:nd])
        sends = [pose, vel[0]] + ([sd[3:ns]] if m.uses_leader_acceleration else [])
    else:  # the controller outputs are the velocities that drive the kinematics
        state_dot = plant(state, u + d[3:5], *params) + d[0:3]
        sends = [pose, u]
    names = ["pose_out", "vel_out", "acc_out"][:len(sends)]
    in_names = ["leader_pose", "leader_vel", "leader_acc"][:len(leader)] + [state_group(m), "par", "d"]
    return ca.Function(f"link_{m.name}", [*leader, state, par, d], sends + [state_dot, u], in_names,
                       names + ["state_dot", "u"], {"cse": True})


@lru_cache(maxsize=None)
def _chain_block(m: NumericModel, size: int, controls: bool = True) -> ca.Function:
    """``size`` consecutive links of a chain (:func:`link_function` folded), expanded to one SX Function.

    Inputs as the link, with the robot inputs (state, par, d) for ``size`` robots side
    by side; outputs: what the last robot sends (pose, velocities[, acceleration]),
    then the state derivatives and (``controls``) controller outputs of the ``size`` robots.
    """
    link = link_function(m)
    k = _leader_data(m)  # accumulated leader data: pose, vel[, acc]
    acc = link.mapaccum(f"{link.name()}_acc", size, list(range(k)), list(range(k)))
    ins = [ca.SX.sym(link.name_in(i), link.size1_in(i), 1 if i < k else size) for i in range(link.n_in())]
    out = acc.call(ins)
    outs = [o[:, -1] for o in out[:k]] + [out[-2], out[-1]]  # last robot's data, then all robots' xdot, u
    names = link.name_out()[:k] + link.name_out()[-2:]
    if not controls:  # without u: no dead outputs to compute and copy
        outs, names = outs[:-1], names[:-1]
    return ca.Function(f"{link.name()}_block{size}{'' if controls else '_x'}", ins, outs, link.name_in(), names,
                       {"cse": True})


def _fold_chain(m: NumericModel, lead: list[Any], X: Any, Pm: Any, D: Any, controls: bool = True) -> tuple[Any, Any]:
    """Fold the links along a chain: blocks of :data:`CHAIN_BLOCK` robots, then the remainder.

    Returns the state derivatives (ns x n) and controller outputs (2 x n; None without ``controls``).
    """
    n = X.size2()
    k = len(lead)
    q, r = divmod(n, CHAIN_BLOCK)
    parts_dot, parts_u = [], []
    if q:
        block = _chain_block(m, CHAIN_BLOCK, controls)
        acc = block.mapaccum(f"chain_{m.name}_blocks{'' if controls else '_x'}", q, list(range(k)), list(range(k)))
        split = q * CHAIN_BLOCK
        out = acc(*lead, X[:, :split], Pm[:, :split], D[:, :split])
        lead = [o[:, -1] for o in out[:k]]
        parts_dot.append(out[k])
        if controls:
            parts_u.append(out[-1])
    if r:
        link = link_function(m)
        acc = link.mapaccum(f"chain_{m.name}", r, list(range(k)), list(range(k)))
        split = q * CHAIN_BLOCK
        out = acc(*lead, X[:, split:], Pm[:, split:], D[:, split:])
        parts_dot.append(out[-2])
        parts_u.append(out[-1])
    return ca.horzcat(*parts_dot), (ca.horzcat(*parts_u) if controls else None)


def is_chain(leaders: Sequence[int]) -> bool:
    """Whether the tree is the chain R0 -> R1 -> ... -> Rn."""
    return all(leader == i for i, leader in enumerate(leaders))


def _levels(leaders: tuple[int, ...]) -> tuple[tuple[int, ...], ...]:
    """Robots grouped by depth (validates the tree): :attr:`~formation_verify.spec.Formation.levels`."""
    return Formation(leaders, tuple((0, 0, 0) for _ in leaders)).levels


def formation_rhs(leaders: Sequence[int], model: ModelLike, *, v0: Any, w0: Any, disturbance: bool = False,
                  composition: str = "auto", controls: bool = True) -> ca.Function:
    """Closed loop of n robots in global coordinates: (1)+(15) or (22)+(26) on a tree.

    Composed from :func:`link_function` (the model's controller and plant), called per
    depth level of the tree (``Function.map``), or, for a chain R0 -> R1 -> ... -> Rn,
    folded along the chain (``Function.mapaccum``) so that the graph has a constant size.
    Robot i's leader data are what its leader sends (:func:`link_function`); for R0 they
    are ``v0, w0`` and their derivatives.

    Parameters
    ----------
    leaders : sequence of int
        ``leaders[i-1]`` is robot i's leader, 0 = the reference R0.
    model : str
        A declared model (:func:`~formation_verify.numeric.model_view.numeric_model`).
    v0, w0 : number, sympy expression in ``t``, or callable ``t -> casadi expression``
        Reference velocities of R0 (time derivatives by sympy or CasADi differentiation).
    disturbance : bool
        Add a fourth input ``d`` (``len(disturbance_channels(m)) * n``, robot-major):
        additive disturbances on the channels :func:`disturbance_channels`.  The
        disturbance acts on the plant only; what a robot sends to its followers is
        undisturbed (see :func:`link_function`).
    composition : {"auto", "levels", "fold"}
        ``"fold"`` needs a chain; ``"auto"`` folds chains of more than
        :data:`~formation_verify.defaults.FOLD_ABOVE` robots.
    controls : bool
        ``False``: only the output ``xdot`` (for integrators: the controller outputs are
        then neither stored nor copied).

    Returns
    -------
    casadi.Function
        ``formation_rhs(t, x, p[, d]) -> (xdot, u)``.  ``x`` = R0's pose (x0, y0, th0) then
        each robot's :func:`state_names` block; ``p`` = each robot's
        :func:`parameter_names` block; ``u`` (2 x n) = each robot's controller output,
        (v, w) of (15) or (u1, u2) of (26).
    """
    m = numeric_model(model)
    if composition not in ("auto", "levels", "fold"):
        raise ValueError(f"composition must be 'auto', 'levels' or 'fold', got {composition!r}")
    leaders = tuple(int(v) for v in getattr(leaders, "leaders", leaders))
    levels = _levels(leaders)
    chain = is_chain(leaders)
    if composition == "fold" and not chain:
        raise ValueError("composition='fold' needs a chain R0 -> R1 -> ... -> Rn")
    fold = chain and (composition == "fold" or (composition == "auto" and len(leaders) > FOLD_ABOVE))
    n, ns, npar = len(leaders), len(state_names(m)), len(parameter_names(m))
    nd = len(disturbance_channels(m))
    t, x, p = ca.MX.sym("t"), ca.MX.sym("x", 3 + n * ns), ca.MX.sym("p", n * npar)
    d = ca.MX.sym("d", n * nd) if disturbance else ca.MX.zeros(n * nd, 1)
    (v0e, v0d), (w0e, w0d) = _reference(v0, t, "reference.v0"), _reference(w0, t, "reference.w0")
    ref_vel, ref_acc = ca.vertcat(v0e, w0e), ca.vertcat(v0d, w0d)
    link = link_function(m)
    r0_dot = reference_plant_function()(x[0:3], ref_vel)
    acceleration = m.uses_leader_acceleration
    if fold:
        X, Pm, D = ca.reshape(x[3:], ns, n), ca.reshape(p, npar, n), ca.reshape(d, nd, n)
        lead = [x[0:3], ref_vel] + ([ref_acc] if acceleration else [])
        xdot_cols, u_cols = _fold_chain(m, lead, X, Pm, D, controls)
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
            if acceleration:
                columns.append([accel[l] for l in L])
            columns += [[state[i] for i in level], [par[i] for i in level], [dis[i] for i in level]]
            out = _call(link, columns)
            for k, i in enumerate(level):
                vel[i], dot[i], uu[i] = out[1][:, k], out[-2][:, k], out[-1][:, k]
                if acceleration:
                    accel[i] = out[2][:, k]
        xdot, u = ca.vertcat(*dot), ca.horzcat(*uu[1:])
    inputs, names = [t, x, p] + ([d] if disturbance else []), ["t", "x", "p"] + (["d"] if disturbance else [])
    if not controls:
        return ca.Function(f"formation_rhs_{m.name}_x", inputs, [xdot], names, ["xdot"])
    return ca.Function(f"formation_rhs_{m.name}", inputs, [xdot, u], names, ["xdot", "u"])


def formation_observation(leaders: Sequence[int], model: ModelLike) -> ca.Function:
    """Formation errors (13) rotated by (2), of every robot, from the global state.

    Built by mapping :func:`pair_error_function` over the robots.

    Returns
    -------
    casadi.Function
        ``(x, p) -> e`` with ``x`` and ``p`` as in :func:`formation_rhs` and ``e`` (3 x n),
        column i-1 = (e_x, e_y, e_th) of robot i.
    """
    m = numeric_model(model)
    leaders = tuple(int(v) for v in getattr(leaders, "leaders", leaders))
    _levels(leaders)
    n, ns, npar = len(leaders), len(state_names(m)), len(parameter_names(m))
    x, p = ca.MX.sym("x", 3 + n * ns), ca.MX.sym("p", n * npar)
    poses = ca.horzcat(x[0:3], ca.reshape(x[3:], ns, n)[0:3, :])  # column 0 = R0
    own = poses[:, 1:]
    lead = poses[:, list(leaders)]  # column l = R_l's pose, l = 0 is R0
    offsets = ca.reshape(p, npar, n)[0:3, :]
    e = pair_error_function().map(n)(lead, own, offsets)
    return ca.Function(f"formation_errors_{m.name}", [x, p], [e], ["x", "p"], ["e"])


@lru_cache(maxsize=None)
def _observation_link(m: NumericModel) -> ca.Function:
    """:func:`link_function` with the robot's formation error (:func:`pair_error_function`) as an
    extra output: ``(...) -> (what the robot sends, e, u)`` (shares the trigonometry with the controller)."""
    link = link_function(m)
    k = _leader_data(m)
    ins = [ca.SX.sym(link.name_in(i), link.sparsity_in(i)) for i in range(link.n_in())]
    out = link.call(ins)
    e = pair_error_function()(ins[0], ins[k][0:3], ins[k + 1][0:3])
    return ca.Function(f"observe_link_{m.name}", ins, out[:k] + [e, out[-1]], link.name_in(),
                       link.name_out()[:k] + ["e", "u"], {"cse": True})


@lru_cache(maxsize=None)
def _observation_block(m: NumericModel, size: int) -> ca.Function:
    """``size`` consecutive :func:`_observation_link` folded and expanded (as :func:`_chain_block`)."""
    link = _observation_link(m)
    k = _leader_data(m)
    acc = link.mapaccum(f"{link.name()}_acc", size, list(range(k)), list(range(k)))
    ins = [ca.SX.sym(link.name_in(i), link.size1_in(i), 1 if i < k else size) for i in range(link.n_in())]
    out = acc.call(ins)
    outs = [o[:, -1] for o in out[:k]] + [out[-2], out[-1]]
    return ca.Function(f"{link.name()}_block{size}", ins, outs, link.name_in(), link.name_out(), {"cse": True})


def formation_outputs(leaders: Sequence[int], model: ModelLike, *, v0: Any, w0: Any) -> ca.Function:
    """Formation errors and controller outputs of every robot from the global state, in one pass.

    ``(t, x, p) -> (e, u)`` with ``e`` as :func:`formation_observation` (3 x n) and ``u``
    as the second output of :func:`formation_rhs` without disturbance (2 x n).  For a chain
    of more than :data:`~formation_verify.defaults.FOLD_ABOVE` robots, one fold of :func:`_observation_link` along the chain (errors
    and controls share their trigonometry); otherwise the two Functions composed.
    """
    m = numeric_model(model)
    leaders = tuple(int(v) for v in getattr(leaders, "leaders", leaders))
    n, ns, npar = len(leaders), len(state_names(m)), len(parameter_names(m))
    nd = len(disturbance_channels(m))
    t, x, p = ca.MX.sym("t"), ca.MX.sym("x", 3 + n * ns), ca.MX.sym("p", n * npar)
    if not (is_chain(leaders) and n > FOLD_ABOVE):
        e = formation_observation(leaders, m)(x, p)
        u = formation_rhs(leaders, m, v0=v0, w0=w0)(t, x, p)[1]
        return ca.Function(f"formation_outputs_{m.name}", [t, x, p], [e, u], ["t", "x", "p"], ["e", "u"])
    _levels(leaders)
    (v0e, v0d), (w0e, w0d) = _reference(v0, t, "reference.v0"), _reference(w0, t, "reference.w0")
    lead = [x[0:3], ca.vertcat(v0e, w0e)] + ([ca.vertcat(v0d, w0d)] if m.uses_leader_acceleration else [])
    k = len(lead)
    X, Pm, D = ca.reshape(x[3:], ns, n), ca.reshape(p, npar, n), ca.MX.zeros(nd, n)
    q, r = divmod(n, CHAIN_BLOCK)
    es, us = [], []
    for count, fn, lo in ((q, _observation_block(m, CHAIN_BLOCK) if q else None, 0),
                          (r, _observation_link(m), q * CHAIN_BLOCK)):
        if not count:
            continue
        hi = lo + count * (CHAIN_BLOCK if fn.name().endswith(f"_block{CHAIN_BLOCK}") else 1)
        acc = fn.mapaccum(f"{fn.name()}_chain{count}", count, list(range(k)), list(range(k)))
        out = acc(*lead, X[:, lo:hi], Pm[:, lo:hi], D[:, lo:hi])
        lead = [o[:, -1] for o in out[:k]]
        es.append(out[-2])
        us.append(out[-1])
    return ca.Function(f"formation_outputs_{m.name}", [t, x, p], [ca.horzcat(*es), ca.horzcat(*us)],
                       ["t", "x", "p"], ["e", "u"])


