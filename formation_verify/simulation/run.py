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
import os
import time
from concurrent.futures import ThreadPoolExecutor
from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np

from formation_verify.defaults import (ADAPTIVE_ESTIMATE_FACTOR, ADAPTIVE_FIRST_STEP, EXPAND_UP_TO, GRID_TOL, OBSERVE_CHUNK,
                                       OUTPUT_GRID_TOL, RECONSTRUCT_CHUNKS_PER_THREAD, RECONSTRUCT_SERIAL_BLOCKS, RECONSTRUCT_THREADED_MIN_POSES,
                                       RECONSTRUCT_WIDTH, REFERENCE_TOLERANCE_FACTOR,
                                       SIMULATION_MEMORY_BUDGET, SIMULATION_THREADS)
from formation_verify.errors import SpecError
from formation_verify.expr import parse_expression
from formation_verify.numeric.adaptive import adaptive_kernel, closed_loop_kernel
from formation_verify.numeric.build import CompiledFunction, NoCompilerError, compile_function, default_flags
from formation_verify.numeric.compose import (disturbance_channels, formation_observation, formation_outputs,
                                              formation_rhs, parameter_names, state_names)
from formation_verify.numeric.error_coordinates import (error_state_size, errors_from_formation, formation_error_rhs,
                                                        formation_from_errors, formation_from_errors_wide,
                                                        reference_rhs)
from formation_verify.numeric.model_view import NumericModel, numeric_model
from formation_verify.numeric.reconstruct import ReconstructionKernel, compile_reconstruction
from formation_verify.numeric.runge_kutta import ADAPTIVE_METHODS, RK_METHODS, runge_kutta_step
from formation_verify.numeric.translate import to_casadi
from formation_verify.parallel import progress_bar
from formation_verify.scenarios import Scenario
from formation_verify.simulation.trajectory import DTYPES, QUANTITIES, Trajectory, split_observations
from formation_verify.symbolic.symbols import t as T_SYMBOL

__all__ = ["simulate", "disturbance_samples", "initial_state", "memory_estimate", "check_memory", "available_memory"]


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


@lru_cache(maxsize=32)
def _reference_map(v0: str, w0: str, count: int) -> ca.Function:
    """``(v0(t), w0(t))`` at ``count`` times (1 x count) in one call; cached (building the map per run cost
    about 0.5 ms, a tenth of a 5-robot adaptive run)."""
    t = ca.SX.sym("t")
    out = [to_casadi(parse_expression(text, key=key), {T_SYMBOL: t})
           for text, key in ((v0, "reference.v0"), (w0, "reference.w0"))]
    return ca.Function("reference", [t], [ca.vertcat(*[ca.SX(o) for o in out])]).map(count)


def _reference_values(scenario: Scenario, times: np.ndarray) -> np.ndarray:
    """The reference velocities ``(v0, w0)`` of the scenario at ``times``, shape (2, len(times))."""
    ref = scenario.spec.reference
    times = np.asarray(times, float)
    if not (ref.v0_expr.has(T_SYMBOL) or ref.w0_expr.has(T_SYMBOL)):  # constant: the same doubles at every time
        return np.repeat(np.array(_reference_map(ref.v0, ref.w0, 1)(0.0)).reshape(2, 1), len(times), axis=1)
    return np.array(_reference_map(ref.v0, ref.w0, len(times))(times[None, :]))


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
    P = np.column_stack(params)[:, phase]  # one column per record interval (an index, not `total` arrays)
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
    t, x, h, col = 0.0, z0[1:].copy(), min(sc.step, ADAPTIVE_FIRST_STEP), 1
    stats: dict[str, float] = {}
    with progress_bar(J, progress, sc.name) as bar:
        for a, b in zip(bounds[:-1], bounds[1:]):
            if b <= a:
                continue
            R = int(np.count_nonzero(rec[a:b]))
            X, h, st = kernel.run(t, x, seg_end[a:b], seg_p[a:b], seg_d[a:b], rec[a:b], P, D, rtol=rtol, atol=atol,
                                  h0=h, hmax=sc.step, out=Z[1:, col:col + R])
            col += R
            _add_stats(stats, st)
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




def _add_stats(stats: dict[str, float], st: dict[str, float]) -> None:
    """Accumulate one driver call's statistics into ``stats``."""
    for key, v in st.items():
        if key == "min_step":
            stats[key] = min(stats.get(key, math.inf), v)
        elif key == "max_step_taken":
            stats[key] = max(stats.get(key, 0.0), v)
        elif key == "last_step":
            stats[key] = v
        else:
            stats[key] = stats.get(key, 0.0) + v


# -- adaptive integration in error coordinates ---------------------------------------------------
@lru_cache(maxsize=32)
def _error_kernels(leaders: tuple[int, ...], model: NumericModel, v0: str, w0: str, method: str) -> tuple[Any, Any]:
    """The adaptive kernels of the robots' errors (:func:`~formation_verify.numeric.error_coordinates.formation_error_rhs`)
    and of R0's pose (:func:`~formation_verify.numeric.error_coordinates.reference_rhs`)."""
    v0e, w0e = parse_expression(v0, key="reference.v0"), parse_expression(w0, key="reference.w0")
    rhs = formation_error_rhs(leaders, model, v0=v0e, w0=w0e)
    if len(leaders) <= EXPAND_UP_TO:
        rhs = rhs.expand()
    return adaptive_kernel(rhs, method), adaptive_kernel(reference_rhs(v0=v0e, w0=w0e).expand(), method)


@lru_cache(maxsize=32)
def _compiled_reconstructor(leaders: tuple[int, ...], model: NumericModel, width: int) -> ReconstructionKernel | None:
    """The compiled reconstruction of global states (:func:`~formation_verify.numeric.reconstruct.compile_reconstruction`:
    a C loop along the tree around the generated link of ``width`` times), or None without a C compiler (and no
    cached library): tried once per tree, model and width."""
    try:
        return compile_reconstruction(leaders, model, width)
    except NoCompilerError:
        return None


@lru_cache(maxsize=32)
def _reconstructor(leaders: tuple[int, ...], model: NumericModel, width: int, blocks: int = 1) -> Any:
    """:func:`_compiled_reconstructor`, or without a C compiler
    :func:`~formation_verify.numeric.error_coordinates.formation_from_errors_wide` evaluated by CasADi,
    ``blocks > 1``: that many consecutive blocks of ``width`` times per call (CasADi's serial ``map`` sharing
    the parameters: one call's fixed cost in Python is paid once for them)."""
    kernel = _compiled_reconstructor(leaders, model, width)
    if kernel is not None:
        return kernel
    wide = formation_from_errors_wide(leaders, model, width)
    if blocks > 1:
        wide = wide.map(f"{wide.name()}_x{blocks}", "serial", blocks, [3], [])
    return compile_function(wide, flags=default_flags())


def _from_errors(scenario: Scenario, R0: np.ndarray, V: np.ndarray, E: np.ndarray, phase: np.ndarray, P: np.ndarray,
                 out: np.ndarray) -> None:
    """Global states (into ``out``, nx x T) from R0's poses, the reference velocities and the errors at T times,
    column k with the parameters ``P[:, phase[k]]``, in blocks of
    :data:`~formation_verify.defaults.RECONSTRUCT_WIDTH` times: compiled, one call per phase (large runs:
    per chunk of a phase's times, in threads), written in place; without a compiler one CasADi evaluation
    per phase and :data:`~formation_verify.defaults.RECONSTRUCT_SERIAL_BLOCKS` blocks (large runs: per block,
    in threads)."""
    model = numeric_model(scenario.model)
    T = E.shape[1]
    threaded = scenario.n * T >= RECONSTRUCT_THREADED_MIN_POSES
    width = max(1, min(RECONSTRUCT_WIDTH, T))
    leaders = tuple(scenario.spec.formation.leaders)
    out[:3] = R0
    rec = _compiled_reconstructor(leaders, model, width)
    phases = []
    for k in np.unique(phase):
        idx = np.flatnonzero(phase == k)  # contiguous: phases are intervals of output times
        phases.append((int(k), int(idx[0]), int(idx[-1]) + 1))
    threads = min(SIMULATION_THREADS, os.cpu_count() or 1) if threaded else 1
    if rec is not None:
        jobs = []
        for k, lo, hi in phases:
            # a few chunks per thread (a thread slowed by other load takes fewer), whole blocks each
            step = width * max(1, -(-(hi - lo) // (width * RECONSTRUCT_CHUNKS_PER_THREAD * threads)))
            jobs += [(k, a, min(a + step, hi)) for a in range(lo, hi, step)]

        def run(job: tuple[int, int, int]) -> None:
            k, lo, hi = job
            rec(R0[:, lo:hi], V[:, lo:hi], E[:, lo:hi], P[:, k], out[3:, lo:hi])
    else:
        blocks = RECONSTRUCT_SERIAL_BLOCKS if not threaded and T >= width * RECONSTRUCT_SERIAL_BLOCKS else 1
        C = width * blocks
        rec = _reconstructor(leaders, model, width, blocks)
        jobs = []
        for k, lo, hi in phases:
            starts = list(range(lo, hi, C))
            if hi - lo >= C and (hi - lo) % C:  # the last block ends at the phase's end (overlapping the previous)
                starts[-1] = hi - C
            jobs += [(k, a, min(a + C, hi)) for a in starts]

        def run(job: tuple[int, int, int]) -> None:
            k, lo, hi = job
            p = np.asfortranarray(P[:, k])
            if hi - lo == C:  # contiguous columns: views, no copies
                out[3:, lo:hi] = rec(R0[:, lo:hi], V[:, lo:hi], E[:, lo:hi], p)[0]
            else:
                sel = np.concatenate([np.arange(lo, hi), np.full(C - (hi - lo), hi - 1)])
                out[3:, lo:hi] = rec(R0[:, sel], V[:, sel], E[:, sel], p)[0][:, :hi - lo]
    threads = min(threads, len(jobs))
    if threads > 1:  # the compiled calls release the GIL; the jobs write disjoint columns
        with ThreadPoolExecutor(max_workers=threads) as pool:
            list(pool.map(run, jobs))
    else:
        for job in jobs:
            run(job)


def run_error_coordinates(scenario: Scenario, z0: np.ndarray, *, progress: bool | None = None,
                          rtol: float | None = None, atol: float | None = None
                          ) -> tuple[np.ndarray, np.ndarray, dict[str, float], tuple[np.ndarray, np.ndarray]]:
    """:func:`run_adaptive` in error coordinates (:mod:`formation_verify.numeric.error_coordinates`).

    The robots' errors are integrated by the adaptive DOP853 (pair error dynamics (16)/(27) along the
    tree, driven by v0(t), w0(t)), R0's pose on its own with rtol and atol divided by
    :data:`~formation_verify.defaults.REFERENCE_TOLERANCE_FACTOR`; both interpolate the output times
    with the dense output.  At a schedule switch the global state is reconstructed and its errors
    with the new offsets are the restart state.  The global states at the output times are
    reconstructed algebraically (the inverse of (13)/(2), (24)).  Returns as :func:`run_adaptive`,
    with the integrated errors (error state, robot-major; n_e n x (M+1)) in place of the observations."""
    sc = scenario
    rtol = sc.rtol if rtol is None else rtol
    atol = sc.atol if atol is None else atol
    ref = sc.spec.reference
    leaders = tuple(sc.spec.formation.leaders)
    model = numeric_model(sc.model)
    kernel, ref_kernel = _error_kernels(leaders, model, ref.v0, ref.w0, sc.method)
    M = int(round(sc.duration / sc.output_step))
    tgrid = np.arange(M + 1) * sc.output_step
    P = np.asfortranarray(np.column_stack(_parameters(sc)))
    tol = GRID_TOL * max(1.0, sc.duration)
    phase = np.zeros(M + 1, dtype=int)  # right-continuous: the sample at a switch uses the new offsets
    for k, sw in enumerate(sc.switches, start=1):
        phase[tgrid >= sw.time - tol] = k
    cut = [0] + [int(round(sw.time / sc.output_step)) for sw in sc.switches] + [M]
    hmax, h0 = sc.step, min(sc.step, ADAPTIVE_FIRST_STEP)
    none = np.zeros((1, 1), order="F")
    ones = np.ones(M, dtype=np.int64)
    zeros = np.zeros(M, dtype=np.int64)
    # R0 alone
    R0 = np.empty((3, M + 1), order="F")
    R0[:, 0] = z0[1:4]
    _, _, ref_stats = ref_kernel.run(0.0, z0[1:4], tgrid[1:], zeros, zeros, ones, np.zeros((0, 1), order="F"), none,
                                     rtol=rtol / REFERENCE_TOLERANCE_FACTOR, atol=atol / REFERENCE_TOLERANCE_FACTOR,
                                     h0=h0, hmax=hmax, out=R0[:, 1:])
    V = np.asfortranarray(_reference_values(sc, tgrid))
    # the robots' errors, phase by phase
    n, ne = sc.n, error_state_size(model)
    E = np.empty((ne * n, M + 1), order="F")
    to_errors = errors_from_formation(leaders, model)
    from_errors = formation_from_errors(leaders, model)
    e = np.array(to_errors(z0[1:], V[:, 0], P[:, 0])).ravel()
    E[:, 0] = e
    integrated = np.zeros(M + 1, dtype=int)  # the phase whose offsets each column of E refers to
    stats: dict[str, float] = {}
    h = h0
    restarts = []  # (column of a switch, the errors there with the new offsets)
    with progress_bar(len(cut) - 1, progress, sc.name) as bar:
        for k, (a, b) in enumerate(zip(cut[:-1], cut[1:])):
            if b > a:
                _, h, st = kernel.run(float(tgrid[a]), e, tgrid[a + 1:b + 1], zeros[a:b], zeros[a:b], ones[a:b],
                                      P[:, k:k + 1], none, rtol=rtol, atol=atol, h0=h, hmax=hmax, out=E[:, a + 1:b + 1])
                _add_stats(stats, st)
                integrated[a + 1:b + 1] = k
            if k + 1 < len(cut) - 1:  # a switch at tgrid[b]: restart from the errors with the new offsets
                xg = from_errors(R0[:, b], V[:, b], E[:, b], P[:, k])
                e = np.array(to_errors(ca.vertcat(xg), V[:, b], P[:, k + 1])).ravel()
                restarts.append((b, e))
            bar.update(1)
    # the drivers refuse a non-finite step (a rejection, then a step-size underflow), so a finished run is
    # finite; the last column is checked as a guard
    if not (np.all(np.isfinite(E[:, -1])) and np.all(np.isfinite(R0[:, -1]))):
        raise SpecError("simulation", "the simulation diverged (non-finite state)")
    Z = np.empty((1 + 3 + len(state_names(model)) * n, M + 1), order="F")
    Z[0] = tgrid
    _from_errors(sc, R0, V, E, integrated, P, Z[1:])
    Z[1:, 0] = z0[1:]  # the initial state as given (its reconstruction from its own errors rounds, ~1e-16)
    for b, e in restarts:  # right-continuous: the errors at a switch are those with the new offsets
        E[:, b] = e
    stats["reference_steps"] = ref_stats["accepted_steps"]
    return Z, E, stats, (P, phase)


def run_adaptive_observed(scenario: Scenario, z0: np.ndarray, *, progress: bool | None = None,
                          rtol: float | None = None, atol: float | None = None
                          ) -> tuple[np.ndarray, np.ndarray, dict[str, float], tuple[np.ndarray, np.ndarray]]:
    """The adaptive run :func:`simulate` makes (:func:`run_error_coordinates` or :func:`run_adaptive`, by the
    scenario's ``integration_coordinates``), with the observations: returns as :func:`run_adaptive`."""
    if scenario.integration_coordinates != "errors":
        return run_adaptive(scenario, z0, progress=progress, rtol=rtol, atol=atol)
    Z, _, stats, (P, phase) = run_error_coordinates(scenario, z0, progress=progress, rtol=rtol, atol=atol)
    return Z, _observe(scenario, Z, phase, P), stats, (P, phase)


def _check_quantities(quantities: Any, dtype: Any) -> tuple[tuple[str, ...], str]:
    if quantities is None:
        quantities = QUANTITIES
    if isinstance(quantities, str) or not all(isinstance(q, str) for q in quantities):
        raise SpecError("quantities", f"expected a sequence of names out of {', '.join(QUANTITIES)}")
    unknown = [q for q in quantities if q not in QUANTITIES]
    if unknown:
        raise SpecError("quantities", f"unknown {', '.join(map(repr, unknown))}; expected names out of "
                                      f"{', '.join(QUANTITIES)}")
    if dtype not in DTYPES:
        raise SpecError("dtype", f"expected one of {', '.join(DTYPES)}, got {dtype!r}")
    return tuple(q for q in QUANTITIES if q in quantities), str(dtype)


def simulate(scenario: Scenario, *, estimate_error: bool = False, progress: bool | None = None,
             quantities: Any = None, dtype: str = "float64", memory_budget: float | None = None) -> Trajectory:
    """Integrate a scenario: the closed loop (1)+(15) or (22)+(26), in global or error coordinates.

    Parameters
    ----------
    scenario : Scenario
    estimate_error : bool
        Also run with half the step (adaptive: tolerances / 1000) and store the error estimate.
    progress : bool, optional
        Show a tqdm progress bar (default: when stderr is a terminal).
    quantities : sequence of str, optional
        The arrays to store (:data:`~formation_verify.simulation.trajectory.QUANTITIES`; default all);
        errors are always needed by the summary.
    dtype : {"float64", "float32"}
        Element type of the stored arrays (the integration is in float64 either way).
    memory_budget : float, optional
        Bytes the run may hold (default :data:`~formation_verify.defaults.SIMULATION_MEMORY_BUDGET`); a
        run whose estimate (:func:`memory_estimate`) exceeds it or the machine's available memory is
        refused before it starts (SpecError, key ``memory``).

    Returns
    -------
    Trajectory
        Its arrays are built on first access (see :class:`Trajectory`).
    """
    if not isinstance(scenario, Scenario):
        raise SpecError("scenario", f"expected a Scenario, got a {type(scenario).__name__}")
    quantities, dtype = _check_quantities(quantities, dtype)
    check_memory(scenario, quantities, dtype, memory_budget, estimate_error=estimate_error)
    start = time.perf_counter()
    z0 = initial_state(scenario)
    adaptive = scenario.method in ADAPTIVE_METHODS
    in_errors = adaptive and scenario.integration_coordinates == "errors"
    run_any = run_error_coordinates if in_errors else run_adaptive
    Y = E = None
    if adaptive:
        Z, out2, stats, P_out = run_any(scenario, z0, progress=progress)
        E, Y = (out2, None) if in_errors else (None, out2)
    else:
        Z, Y = run_fixed_step(scenario, scenario.output_step, z0, progress=progress)
    wall = time.perf_counter() - start
    n, model = scenario.n, scenario.model
    k = len(state_names(model))
    T = Z.shape[1]
    t = np.arange(T) * scenario.output_step
    integ: dict[str, Any] = {"method": scenario.method, "order": RK_METHODS[scenario.method],
                             "step": scenario.step, "output_step": scenario.output_step,
                             "steps": int(round(scenario.duration / scenario.step)), "wall_time": wall}
    if adaptive:
        integ.update({"step": scenario.step, "max_step": scenario.step, "rtol": scenario.rtol, "atol": scenario.atol,
                      "steps": int(stats["accepted_steps"]),
                      "rhs_evaluations": int(stats["rhs_evaluations"]), "min_step": stats["min_step"],
                      "max_step_taken": stats["max_step_taken"],
                      "interpolated_outputs": int(stats.get("interpolated_outputs", 0)),
                      "error_control": "DOP853 embedded error estimate per step: accepted when err <= 1 with "
                                       "scale atol + rtol max(|x|, |x_next|); steps end exactly at every switch "
                                       "and disturbance sample (restart there); other output times are "
                                       "interpolated with DOP853's 7th-order dense output"})
        if stats["rejected_steps"] >= 0:
            integ["rejected_steps"] = int(stats["rejected_steps"])
        else:  # the scipy kernel (no C compiler): scipy does not count them, and no number is better than a fake one
            integ["rejected_steps_counted"] = False
        integ["coordinates"] = scenario.integration_coordinates
        if in_errors:
            integ["reference_steps"] = int(stats["reference_steps"])
            integ["error_control"] += ("; in error coordinates: the robots' errors (16)/(27) with these tolerances, "
                                       f"R0's pose on its own with rtol and atol / {REFERENCE_TOLERANCE_FACTOR}, "
                                       "global poses reconstructed from them by the inverse of (13)/(2)")
    P_phase, phase = P_out if adaptive else (None, None)
    if adaptive:
        observe = _lazy(lambda: _observe(scenario, Z, phase, P_phase))
    else:
        observe = lambda: Y  # noqa: E731
    if estimate_error and adaptive:
        Z2, out2b, _, _ = run_any(scenario, z0, progress=progress, rtol=scenario.rtol / ADAPTIVE_ESTIMATE_FACTOR,
                                  atol=scenario.atol / ADAPTIVE_ESTIMATE_FACTOR)
        integ["error_estimate_states"] = float(np.max(np.abs(Z2[1:] - Z[1:])))
        e1 = E if in_errors else Y[:3 * n]
        e2 = out2b if in_errors else out2b[:3 * n]
        integ["error_estimate_errors"] = float(np.max(np.abs(e2 - e1)))
        integ["error_estimate_method"] = f"difference to a run with rtol and atol / {ADAPTIVE_ESTIMATE_FACTOR}"
        del Z2, out2b, e2
    elif estimate_error:
        Z2, Y2 = run_fixed_step(scenario, scenario.output_step, z0, progress=progress, h=scenario.step / 2)
        factor = 2 ** integ["order"] / (2 ** integ["order"] - 1)
        integ["error_estimate_states"] = float(np.max(np.abs(Z2[1:] - Z[1:])) * factor)
        integ["error_estimate_errors"] = float(np.max(np.abs(Y2[:3 * n] - Y[:3 * n])) * factor)
        del Z2, Y2

    def states() -> np.ndarray:
        X = Z[1:].T  # (T, nx), a view
        if not numeric_model(model).velocity_states:  # R0's pose and the robots' poses: (T, n+1, 3), a view
            return X.reshape(T, n + 1, k)
        out = np.empty((T, n + 1, k), dtype)
        out[:, 0, :3] = X[:, :3]  # R0 moves with the reference velocities
        out[:, 0, 3:] = _reference_values(scenario, t).T
        out[:, 1:] = X[:, 3:].reshape(T, n, k)
        return out

    def errors() -> np.ndarray:
        if E is not None:  # the integrated errors, (T, n, 3) view
            return E.T.reshape(T, n, -1)[:, :, :3]
        return split_observations(scenario, observe())[0]

    npar = len(parameter_names(model))

    def offsets() -> np.ndarray:
        if adaptive:
            return P_phase.T.reshape(P_phase.shape[1], n, npar)[:, :, 0:3][phase]
        P = record_columns(scenario, scenario.output_step, 1, T)[0]
        return P.T.reshape(T, n, npar)[:, :, 0:3]

    def disturbance() -> np.ndarray:
        dist = np.zeros((T, n, len(disturbance_channels(model))), dtype)
        if scenario.disturbances:
            index = np.floor(t / scenario.disturbance_sample_time + GRID_TOL).astype(int)
            dist[:] = disturbance_samples(scenario, int(index.max()) + 1)[index]
        return dist

    makers = {"states": states, "errors": errors, "commands": lambda: split_observations(scenario, observe())[1],
              "velocities": lambda: split_observations(scenario, observe())[2], "disturbance": disturbance,
              "offsets": offsets}
    return Trajectory(t, scenario, integ, {q: makers[q] for q in quantities}, dtype)


def _lazy(fn: Any) -> Any:
    """``fn`` evaluated once, on the first call (its result kept)."""
    box: list[Any] = []

    def get() -> Any:
        if not box:
            box.append(fn())
        return box[0]
    return get


def memory_estimate(scenario: Scenario, quantities: Any = None, dtype: str = "float64", *,
                    estimate_error: bool = False) -> int:
    """Bytes a run of ``scenario`` holds at its peak (an estimate, before it starts).

    The integrator's float64 output at the T = duration / output_step + 1 output times - the
    global state [t; x] (and in error coordinates the errors) - plus the observation (errors,
    controls, velocities, 7n per time, float64) when commands or velocities are stored or the
    run is in global coordinates, plus each stored quantity (:data:`QUANTITIES`) in ``dtype``
    where it is not a view of the integrator's output, plus a second integration's output with
    ``estimate_error``.
    """
    quantities, dtype = _check_quantities(quantities, dtype)
    n, m = scenario.n, numeric_model(scenario.model)
    T = int(round(scenario.duration / scenario.output_step)) + 1
    k, nc, ne = len(m.plant_state), len(disturbance_channels(m)), len(m.error_state)
    f64, item = 8, np.dtype(dtype).itemsize
    nz = 1 + 3 + k * n
    in_errors = scenario.method in ADAPTIVE_METHODS and scenario.integration_coordinates == "errors"
    work = nz + (ne * n if in_errors else 0)
    if not in_errors or {"commands", "velocities"} & set(quantities):
        work += 7 * n
    per_time = {"states": (n + 1) * k, "errors": 3 * n, "commands": 2 * n, "velocities": 2 * n,
                "disturbance": nc * n, "offsets": 3 * n}
    views = {"errors"} if in_errors else set()
    if not m.velocity_states:
        views.add("states")
    stored = sum(per_time[q] for q in quantities if q not in views or dtype != "float64")
    total = T * (work * f64 + stored * item)
    if estimate_error:
        total += T * work * f64
    return int(total)


def available_memory() -> int | None:
    """Bytes of memory the system can give this process now (``MemAvailable`` of ``/proc/meminfo``,
    else free pages by ``os.sysconf``), or ``None`` where neither exists."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):
        return None


def check_memory(scenario: Scenario, quantities: Any = None, dtype: str = "float64", budget: float | None = None,
                 *, estimate_error: bool = False) -> int:
    """Refuse a run whose :func:`memory_estimate` exceeds ``budget`` (default
    :data:`~formation_verify.defaults.SIMULATION_MEMORY_BUDGET`) or the available memory
    (:func:`available_memory`): SpecError (key ``memory``, exit 2) naming both sizes.  Returns the estimate."""
    need = memory_estimate(scenario, quantities, dtype, estimate_error=estimate_error)
    budget = SIMULATION_MEMORY_BUDGET if budget is None else float(budget)
    gib = lambda b: f"{b / 2**30:.2f} GiB"  # noqa: E731
    hint = ("store fewer quantities (--quantities), float32 (--float32), a larger output step, a shorter duration "
            "or fewer robots")
    if need > budget:
        raise SpecError("memory", f"the run would need about {gib(need)} for its output, more than the budget of "
                                  f"{gib(budget)} (--memory-budget); {hint}")
    free = available_memory()
    if free is not None and need > free:
        raise SpecError("memory", f"the run would need about {gib(need)} for its output, more than the "
                                  f"{gib(free)} of memory available now; {hint}")
    return need
