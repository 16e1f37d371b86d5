"""Simulation of a :class:`~formation_verify.scenarios.Scenario`: the fixed-step and the adaptive drivers.

The closed loop is :func:`~formation_verify.numeric.compose.formation_rhs` (composed from
the Functions translated from the sympy derivation).  Fixed step: an explicit Runge-Kutta
method (:func:`~formation_verify.numeric.runge_kutta.runge_kutta_step`, DOP853 by default)
whose whole run - steps folded into output intervals, output intervals accumulated with
``mapaccum`` - is generated as C by CasADi, compiled with gcc and called on numpy buffers
(:func:`~formation_verify.numeric.build.compile_function`).  Schedule switches and
disturbance samples fall on step boundaries by construction (the scenario validates the
grid), so the integrator never steps across a jump.  Adaptive: DOP853 with error control
and dense output (:mod:`formation_verify.numeric.adaptive`).

Accuracy is controlled by the step ``h`` and reported: with ``estimate_error=True``
the run is repeated with ``h/2`` and the Richardson estimate
``|y_h - y_(h/2)| * 2^p / (2^p - 1)`` (p = order) of the global error is stored in
:attr:`~formation_verify.simulation.trajectory.Trajectory.integrator` (adaptive: a rerun
with the tolerances divided by :data:`~formation_verify.defaults.ADAPTIVE_ESTIMATE_FACTOR`).
"""
from __future__ import annotations

import math
import time
from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np

from formation_verify.defaults import (ADAPTIVE_ESTIMATE_FACTOR, EXPAND_UP_TO, GRID_TOL, OBSERVE_CHUNK,
                                       OUTPUT_GRID_TOL)
from formation_verify.errors import SpecError
from formation_verify.expr import parse_expression
from formation_verify.numeric.adaptive import closed_loop_kernel
from formation_verify.numeric.build import CompiledFunction, compile_function, default_flags
from formation_verify.numeric.compose import (disturbance_channels, formation_observation, formation_outputs,
                                              formation_rhs, parameter_names, state_names)
from formation_verify.numeric.model_view import NumericModel, numeric_model
from formation_verify.numeric.runge_kutta import ADAPTIVE_METHODS, RK_METHODS, runge_kutta_step
from formation_verify.numeric.translate import to_casadi
from formation_verify.parallel import progress_bar
from formation_verify.scenarios import Scenario
from formation_verify.simulation.trajectory import Trajectory, split_observations
from formation_verify.symbolic.symbols import t as T_SYMBOL

__all__ = ["simulate", "disturbance_samples", "initial_state"]


def _velocities(m: NumericModel, x: Any, u: Any, n: int) -> Any:
    """Each robot's velocities (2 x n): its velocity states, or without them its commanded velocities."""
    if m.velocity_states:
        ns = len(m.plant_state)
        return ca.reshape(x[3:], ns, n)[3:ns, :]
    return u


# -- compiled kernels --------------------------------------------------------------------
@lru_cache(maxsize=32)
def fixed_step_kernel(leaders: tuple[int, ...], model: NumericModel, v0: str, w0: str, method: str, h: float,
                      steps: int, records: int) -> CompiledFunction:
    """``run(z0, P, D) -> (Z, Y)``: ``records`` output intervals of ``steps`` RK steps each.

    ``z = [t; x]``; ``P`` (n_par x records) holds the parameters of each interval,
    ``D`` (n_dist x records*steps) the disturbance of each step; ``Z[:, k]`` is z at the
    end of interval k and ``Y[:, k]`` the observation at its start: errors (13)/(2)
    (3n), controller outputs (2n), velocities (2n).
    """
    v0e, w0e = parse_expression(v0, key="reference.v0"), parse_expression(w0, key="reference.w0")
    rhs = formation_rhs(leaders, model, v0=v0e, w0=w0e, disturbance=True)
    obs_e = formation_observation(leaders, model)
    n = len(leaders)
    if n <= EXPAND_UP_TO:
        rhs, obs_e = rhs.expand(), obs_e.expand()
    step = runge_kutta_step(rhs, h, method)
    adv = step.fold(steps)
    nz, npar, nd = rhs.numel_in(1) + 1, rhs.numel_in(2), rhs.numel_in(3)
    z, p, d = ca.MX.sym("z", nz), ca.MX.sym("p", npar), ca.MX.sym("d", nd, steps)
    x = z[1:]
    e = obs_e(x, p)
    u = rhs(z[0], x, p, ca.DM.zeros(nd, 1))[1]
    vel = _velocities(model, x, u, n)
    y = ca.vertcat(ca.vec(e), ca.vec(u), ca.vec(vel))
    g = ca.Function("interval", [z, p, d], [adv(z, ca.repmat(p, 1, steps), d), y])
    run = g.mapaccum("fv_run", records)
    return compile_function(run)


def _reference_function(scenario: Scenario) -> ca.Function:
    t = ca.SX.sym("t")
    ref = scenario.spec.reference
    out = [to_casadi(e, {T_SYMBOL: t}) for e in (ref.v0_expr, ref.w0_expr)]
    return ca.Function("reference", [t], [ca.vertcat(*[ca.SX(o) for o in out])])


@lru_cache(maxsize=64)
def _spec_floats(spec: Any) -> tuple[np.ndarray, np.ndarray]:
    """The gains (n, k) (:func:`~formation_verify.numeric.compose.parameter_names` after the offsets) and the
    formation's offsets (n, 3) of a spec as floats (read-only; cached: the conversion from the
    exact sympy numbers costs about 10 ms at 1000 robots)."""
    names = parameter_names(spec.model)[3:]
    gains = np.column_stack([spec.gains.floats(g) for g in names])
    offsets = spec.formation.offsets_float
    gains.flags.writeable = False
    offsets.flags.writeable = False
    return gains, offsets


def _parameters(scenario: Scenario) -> list[np.ndarray]:
    """Per-phase parameter vectors p of :func:`formation_rhs` (offsets then gains)."""
    try:
        gains, first = _spec_floats(scenario.spec)
    except TypeError:  # an unhashable spec: no cache
        gains, first = _spec_floats.__wrapped__(scenario.spec)
    offsets = [first] + [np.array(s.offsets, float) for s in scenario.switches]
    return [np.column_stack([off, gains]).ravel() for off in offsets]


def initial_state(scenario: Scenario, poses: np.ndarray | None = None) -> np.ndarray:
    poses = np.asarray(scenario.initial_poses if poses is None else poses, float)
    if numeric_model(scenario.model).velocity_states:
        poses = np.column_stack([poses, np.asarray(scenario.initial_velocities, float)])
    return np.concatenate([[0.0], scenario.r0_pose, poses.ravel()])


def disturbance_samples(scenario: Scenario, n_samples: int | None = None) -> np.ndarray:
    """The disturbance samples, shape ``(n_samples, n, n_channels)``, each held ``sample_time`` s.

    Drawn with ``numpy.random.default_rng(scenario.disturbance_seed)``, one signal after
    the other in the scenario's order (``n_samples`` draws each); Gaussian draws are
    clipped to the signal's bound.  Reproducible and bounded by construction.
    """
    channels = disturbance_channels(scenario.model)
    count = n_samples if n_samples is not None else int(math.ceil(scenario.duration /
                                                                  scenario.disturbance_sample_time - GRID_TOL)) + 1
    out = np.zeros((count, scenario.n, len(channels)))
    rng = np.random.default_rng(scenario.disturbance_seed)
    for dist in scenario.disturbances:
        if dist.kind == "gaussian":
            values = np.clip(rng.normal(0.0, dist.std, count), -dist.bound, dist.bound)
        elif dist.kind == "uniform":
            values = rng.uniform(-dist.bound, dist.bound, count)
        else:
            values = np.full(count, dist.value)
        out[:, dist.robot - 1, channels.index(dist.channel)] += values
    return out


def record_grid(scenario: Scenario, record_step: float) -> tuple[int, int]:
    """(steps per record, number of records after t = 0)."""
    steps = int(round(record_step / scenario.step))
    return steps, int(round(scenario.duration / record_step))


def record_columns(scenario: Scenario, record_step: float, steps: int, total: int) -> tuple[np.ndarray, np.ndarray]:
    """Parameter columns (one per record interval) and disturbance columns (one per step)."""
    params = _parameters(scenario)
    starts = np.arange(total) * record_step
    phase = np.zeros(total, dtype=int)
    for k, sw in enumerate(scenario.switches, start=1):
        phase[starts >= sw.time - GRID_TOL * max(1.0, sw.time)] = k
    P = np.column_stack([params[k] for k in phase]) if total else np.zeros((params[0].size, 0))
    nd = len(disturbance_channels(scenario.model)) * scenario.n
    if scenario.disturbances:
        step_t = np.arange(total * steps) * scenario.step
        index = np.floor(step_t / scenario.disturbance_sample_time + GRID_TOL).astype(int)
        samples = disturbance_samples(scenario, int(index.max()) + 1)
        D = samples.reshape(samples.shape[0], nd)[index].T
    else:
        D = np.zeros((nd, total * steps))
    return np.asfortranarray(P), np.asfortranarray(D)


def run_fixed_step(scenario: Scenario, record_step: float, z0: np.ndarray, *, progress: bool | None = None,
         chunks: int = 20, h: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Integrate one initial state; returns z at t_0..t_M (nz, M+1) and observations (ny, M+1)."""
    sc = scenario if h is None else scenario.with_options(step=h)
    steps, M = record_grid(sc, record_step)
    J = max(1, min(chunks, M + 1))
    C = int(math.ceil((M + 1) / J))
    P, D = record_columns(sc, record_step, steps, J * C)
    ref = sc.spec.reference
    kernel = fixed_step_kernel(tuple(sc.spec.formation.leaders), numeric_model(sc.model), ref.v0, ref.w0,
                               sc.method, sc.step, steps, C)
    Z, Y = [z0[:, None]], []
    z = z0
    with progress_bar(J, progress, sc.name) as bar:
        for j in range(J):
            Zc, Yc = kernel(z, P[:, j * C:(j + 1) * C], D[:, j * C * steps:(j + 1) * C * steps])
            Z.append(Zc)
            Y.append(Yc)
            z = Zc[:, -1]
            bar.update(1)
    Zall = np.hstack(Z)[:, :M + 1]
    Yall = np.hstack(Y)[:, :M + 1]
    if not np.all(np.isfinite(Zall)):
        raise SpecError("simulation", "the simulation diverged (non-finite state); reduce simulation.step")
    return Zall, Yall


# -- adaptive integration ---------------------------------------------------------------------
@lru_cache(maxsize=32)
def _observer(leaders: tuple[int, ...], model: NumericModel, v0: str, w0: str, records: int) -> CompiledFunction:
    """``obs(Z, p) -> Y``: the observation of :func:`fixed_step_kernel` (errors, controls, velocities) at
    ``records`` states ``Z`` (nz x records, z = [t; x]) sharing the parameters ``p`` (npar x 1)."""
    v0e, w0e = parse_expression(v0, key="reference.v0"), parse_expression(w0, key="reference.w0")
    outputs = formation_outputs(leaders, model, v0=v0e, w0=w0e)  # errors and controls in one pass
    n = len(leaders)
    if n <= EXPAND_UP_TO:
        outputs = outputs.expand()
    nz, npar = outputs.numel_in(1) + 1, outputs.numel_in(2)
    z, p = ca.MX.sym("z", nz), ca.MX.sym("p", npar)
    x = z[1:]
    e, u = outputs(z[0], x, p)
    vel = _velocities(model, x, u, n)
    y = ca.vertcat(ca.vec(e), ca.vec(u), ca.vec(vel))
    one = ca.Function("observe", [z, p], [y])
    Z, P = ca.MX.sym("Z", nz, records), ca.MX.sym("p", npar)
    mapped = one.map("observe_map", "serial", records, [1], [])  # p is shared, not repeated
    return compile_function(ca.Function("fv_observe", [Z, P], [mapped(Z, P)]), flags=default_flags())


def _observe(scenario: Scenario, Z: np.ndarray, phase: np.ndarray, P: np.ndarray) -> np.ndarray:
    """The observations (errors, controls, velocities) at the states ``Z`` (nz x T), column k with
    the parameters ``P[:, phase[k]]``: one compiled call per phase and chunk of output times."""
    ref = scenario.spec.reference
    T = Z.shape[1]
    C = max(1, min(OBSERVE_CHUNK, T))
    obs = _observer(tuple(scenario.spec.formation.leaders), numeric_model(scenario.model), ref.v0, ref.w0, C)
    Y = None
    for k in np.unique(phase):
        idx = np.flatnonzero(phase == k)
        p = np.asfortranarray(P[:, k])
        for a in range(0, len(idx), C):
            cols = idx[a:a + C]
            if len(cols) == C and cols[-1] - cols[0] == C - 1:  # a contiguous block: a view, no copy
                Zc = Z[:, cols[0]:cols[-1] + 1]
            else:
                Zc = Z[:, np.concatenate([cols, np.full(C - len(cols), cols[-1])])]
            Yc = obs(Zc, p)[0]
            if Y is None:
                Y = np.empty((Yc.shape[0], T), order="F")
            Y[:, cols] = Yc[:, :len(cols)]
    return Y


def _segments(scenario: Scenario) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Segment ends (output times, switches, disturbance sample times), their parameter and
    disturbance columns, the record flags, and the columns ``P`` (per phase) and ``D`` (per sample)."""
    out, T = scenario.output_step, scenario.duration
    M = int(round(T / out))
    ends = [np.arange(1, M + 1) * out]
    ends.append(np.array([sw.time for sw in scenario.switches]))
    ts = scenario.disturbance_sample_time
    nsamples = 1
    if scenario.disturbances:
        nsamples = int(math.ceil(T / ts - GRID_TOL))
        ends.append(np.arange(1, nsamples) * ts)
    allends = np.sort(np.concatenate(ends))
    keep = np.concatenate([[True], np.diff(allends) > GRID_TOL * max(1.0, T)])
    seg_end = allends[keep]
    seg_end = seg_end[seg_end <= T + GRID_TOL * max(1.0, T)]
    seg_end[-1] = T
    starts = np.concatenate([[0.0], seg_end[:-1]])
    tol = GRID_TOL * max(1.0, T)
    seg_p = np.zeros(len(seg_end), dtype=np.int64)
    for k, sw in enumerate(scenario.switches, start=1):
        seg_p[starts >= sw.time - tol] = k
    seg_d = np.floor(starts / ts + GRID_TOL).astype(np.int64) if scenario.disturbances else np.zeros_like(seg_p)
    rec = np.abs(seg_end / out - np.round(seg_end / out)) < OUTPUT_GRID_TOL
    P = np.column_stack(_parameters(scenario))
    nd = len(disturbance_channels(scenario.model)) * scenario.n
    if scenario.disturbances:
        samples = disturbance_samples(scenario, max(nsamples, int(seg_d.max()) + 1))
        D = samples.reshape(samples.shape[0], nd).T
    else:
        D = np.zeros((nd, 1))
    return seg_end, seg_p, seg_d, rec.astype(np.int64), np.asfortranarray(P), np.asfortranarray(D)


def run_adaptive(scenario: Scenario, z0: np.ndarray, *, progress: bool | None = None, chunks: int = 20,
                  rtol: float | None = None, atol: float | None = None
                  ) -> tuple[np.ndarray, np.ndarray, dict[str, float], np.ndarray]:
    """:func:`run_fixed_step` with the error-controlled DOP853 (:mod:`formation_verify.numeric.adaptive`).

    Returns z at the output times (nz, M+1), the observations (ny, M+1), the driver's
    statistics and ``(P, phase)``: the parameter columns and the column of each output time."""
    sc = scenario
    rtol = sc.rtol if rtol is None else rtol
    atol = sc.atol if atol is None else atol
    ref = sc.spec.reference
    leaders = tuple(sc.spec.formation.leaders)
    kernel = closed_loop_kernel(leaders, sc.model, ref.v0, ref.w0, sc.method, EXPAND_UP_TO)
    seg_end, seg_p, seg_d, rec, P, D = _segments(sc)
    S = len(seg_end)
    # chunks (for the progress bar) end only at recorded events (a parameter or disturbance
    # change, or the end): there the integrator restarts anyway, so chunking changes nothing
    event = np.ones(S, dtype=bool)
    event[:-1] = (seg_p[1:] != seg_p[:-1]) | (seg_d[1:] != seg_d[:-1])
    cand = np.flatnonzero(event & (rec != 0)) + 1  # possible chunk ends (exclusive), includes S
    J = max(1, min(chunks, len(cand)))
    picks = np.unique(np.searchsorted(cand, np.linspace(0, S, J + 1)[1:] - GRID_TOL))
    bounds = np.concatenate([[0], cand[np.minimum(picks, len(cand) - 1)]])
    bounds = np.unique(bounds)
    M = int(np.count_nonzero(rec))
    tgrid = np.arange(M + 1) * sc.output_step
    Z = np.empty((z0.size, M + 1), order="F")  # [t; x] at the output times; the driver writes into it
    Z[0] = tgrid
    Z[1:, 0] = z0[1:]
    t, x, h, col = 0.0, z0[1:].copy(), sc.step, 1
    stats: dict[str, float] = {}
    with progress_bar(J, progress, sc.name) as bar:
        for a, b in zip(bounds[:-1], bounds[1:]):
            if b <= a:
                continue
            R = int(np.count_nonzero(rec[a:b]))
            X, h, st = kernel.run(t, x, seg_end[a:b], seg_p[a:b], seg_d[a:b], rec[a:b], P, D, rtol=rtol, atol=atol,
                                  h0=h, hmax=sc.step, out=Z[1:, col:col + R])
            col += R
            for key, v in st.items():
                if key in ("min_step",):
                    stats[key] = min(stats.get(key, math.inf), v)
                elif key in ("max_step_taken",):
                    stats[key] = max(stats.get(key, 0.0), v)
                elif key == "last_step":
                    stats[key] = v
                else:
                    stats[key] = stats.get(key, 0.0) + v
            t = float(seg_end[b - 1])
            x = X[:, -1] if X.shape[1] else x
            bar.update(1)
    if not np.all(np.isfinite(Z)):
        raise SpecError("simulation", "the simulation diverged (non-finite state)")
    phase = np.zeros(M + 1, dtype=int)
    for k, sw in enumerate(sc.switches, start=1):
        phase[tgrid >= sw.time - GRID_TOL * max(1.0, sw.time)] = k
    # right-continuous: the sample at a switch uses the new offsets
    Y = _observe(sc, Z, phase, P)
    return Z, Y, stats, (P, phase)




def simulate(scenario: Scenario, *, estimate_error: bool = False, progress: bool | None = None) -> Trajectory:
    """Integrate a scenario: the closed loop (1)+(15) or (22)+(26) in global coordinates.

    Parameters
    ----------
    scenario : Scenario
    estimate_error : bool
        Also run with half the step and store the Richardson error estimate.
    progress : bool, optional
        Show a tqdm progress bar (default: when stderr is a terminal).

    Returns
    -------
    Trajectory
    """
    if not isinstance(scenario, Scenario):
        raise SpecError("scenario", f"expected a Scenario, got a {type(scenario).__name__}")
    start = time.perf_counter()
    z0 = initial_state(scenario)
    adaptive = scenario.method in ADAPTIVE_METHODS
    if adaptive:
        Z, Y, stats, P_out = run_adaptive(scenario, z0, progress=progress)
    else:
        Z, Y = run_fixed_step(scenario, scenario.output_step, z0, progress=progress)
    wall = time.perf_counter() - start
    n, model = scenario.n, scenario.model
    k = len(state_names(model))
    t = np.arange(Z.shape[1]) * scenario.output_step
    robots = Z[4:].T.reshape(len(t), n, k)
    r0 = Z[1:4].T
    if numeric_model(model).velocity_states:  # R0 moves with the reference velocities
        ref = np.array(_reference_function(scenario).map(len(t))(t[None, :])).T
        r0 = np.column_stack([r0, ref])
    states = np.concatenate([r0[:, None, :], robots], axis=1)
    errors, commands, velocities = split_observations(scenario, Y)
    integ: dict[str, Any] = {"method": scenario.method, "order": RK_METHODS[scenario.method],
                             "step": scenario.step, "output_step": scenario.output_step,
                             "steps": int(round(scenario.duration / scenario.step)), "wall_time": wall}
    if adaptive:
        integ.update({"step": scenario.step, "max_step": scenario.step, "rtol": scenario.rtol, "atol": scenario.atol,
                      "steps": int(stats["accepted_steps"]), "rejected_steps": int(stats["rejected_steps"]),
                      "rhs_evaluations": int(stats["rhs_evaluations"]), "min_step": stats["min_step"],
                      "max_step_taken": stats["max_step_taken"],
                      "interpolated_outputs": int(stats.get("interpolated_outputs", 0)),
                      "error_control": "DOP853 embedded error estimate per step: accepted when err <= 1 with "
                                       "scale atol + rtol max(|x|, |x_next|); steps end exactly at every switch "
                                       "and disturbance sample (restart there); other output times are "
                                       "interpolated with DOP853's 7th-order dense output"})
    if estimate_error and adaptive:
        Z2, Y2, _, _ = run_adaptive(scenario, z0, progress=progress, rtol=scenario.rtol / ADAPTIVE_ESTIMATE_FACTOR,
                                  atol=scenario.atol / ADAPTIVE_ESTIMATE_FACTOR)
        integ["error_estimate_states"] = float(np.max(np.abs(Z2[1:] - Z[1:])))
        integ["error_estimate_errors"] = float(np.max(np.abs(Y2[:3 * n] - Y[:3 * n])))
        integ["error_estimate_method"] = f"difference to a run with rtol and atol / {ADAPTIVE_ESTIMATE_FACTOR}"
    elif estimate_error:
        Z2, Y2 = run_fixed_step(scenario, scenario.output_step, z0, progress=progress, h=scenario.step / 2)
        factor = 2 ** integ["order"] / (2 ** integ["order"] - 1)
        integ["error_estimate_states"] = float(np.max(np.abs(Z2[1:] - Z[1:])) * factor)
        integ["error_estimate_errors"] = float(np.max(np.abs(Y2[:3 * n] - Y[:3 * n])) * factor)
    npar = len(parameter_names(model))
    if adaptive:
        P_phase, phase = P_out
        offsets = P_phase.T.reshape(P_phase.shape[1], n, npar)[:, :, 0:3][phase]
    else:
        P = record_columns(scenario, scenario.output_step, 1, len(t))[0]
        offsets = P.T.reshape(len(t), n, npar)[:, :, 0:3]
    dist = np.zeros((len(t), n, len(disturbance_channels(model))))
    if scenario.disturbances:
        index = np.floor(t / scenario.disturbance_sample_time + GRID_TOL).astype(int)
        dist = disturbance_samples(scenario, int(index.max()) + 1)[index]
    return Trajectory(t, states, errors, commands, velocities, dist, offsets, scenario, integ)


