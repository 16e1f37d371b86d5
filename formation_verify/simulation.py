"""Simulation of a :class:`~formation_verify.scenarios.Scenario`: trajectories, summaries, Monte Carlo.

The closed loop is :func:`~formation_verify.numeric.formation_rhs` (composed from
the Functions translated from the sympy derivation), integrated by a fixed-step
explicit Runge-Kutta method (:func:`~formation_verify.numeric.runge_kutta_step`,
DOP853 by default) whose whole run - steps folded into output intervals, output
intervals accumulated with ``mapaccum`` - is generated as C by CasADi, compiled with
gcc and called on numpy buffers (:func:`~formation_verify.numeric.compile_function`).
Schedule switches and disturbance samples fall on step boundaries by construction
(the scenario validates the grid), so the integrator never steps across a jump.

Accuracy is controlled by the step ``h`` and reported: with ``estimate_error=True``
the run is repeated with ``h/2`` and the Richardson estimate
``|y_h - y_(h/2)| * 2^p / (2^p - 1)`` (p = order) of the global error is stored in
:attr:`Trajectory.integrator`.
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Mapping

import casadi as ca
import numpy as np

from formation_verify import numeric as N
from formation_verify.errors import SpecError
from formation_verify.scenarios import Scenario
from formation_verify.symbolic.symbols import t as T_SYMBOL

__all__ = [
    "Trajectory",
    "MonteCarloResult",
    "simulate",
    "monte_carlo",
    "disturbance_samples",
    "formation_times",
    "summarize",
    "NPZ_LAYOUT",
    "save_npz",
    "summary_rows",
    "save_summary",
]

_SMALL = 30  # robots up to which the loop is expanded into one SX graph (faster C, slower compile)


# -- compiled kernels --------------------------------------------------------------------
@lru_cache(maxsize=32)
def _kernel(leaders: tuple[int, ...], model: str, v0: str, w0: str, method: str, h: float,
            steps: int, records: int) -> N.CompiledFunction:
    """``run(z0, P, D) -> (Z, Y)``: ``records`` output intervals of ``steps`` RK steps each.

    ``z = [t; x]``; ``P`` (n_par x records) holds the parameters of each interval,
    ``D`` (n_dist x records*steps) the disturbance of each step; ``Z[:, k]`` is z at the
    end of interval k and ``Y[:, k]`` the observation at its start: errors (13)/(2)
    (3n), controller outputs (2n), velocities (2n).
    """
    from formation_verify.expr import parse_expression
    v0e, w0e = parse_expression(v0, key="reference.v0"), parse_expression(w0, key="reference.w0")
    rhs = N.formation_rhs(leaders, model, v0=v0e, w0=w0e, disturbance=True)
    obs_e = N.formation_observation(leaders, model)
    n = len(leaders)
    if n <= _SMALL:
        rhs, obs_e = rhs.expand(), obs_e.expand()
    step = N.runge_kutta_step(rhs, h, method)
    adv = step.fold(steps)
    nz, npar, nd = rhs.numel_in(1) + 1, rhs.numel_in(2), rhs.numel_in(3)
    z, p, d = ca.MX.sym("z", nz), ca.MX.sym("p", npar), ca.MX.sym("d", nd, steps)
    x = z[1:]
    e = obs_e(x, p)
    u = rhs(z[0], x, p, ca.DM.zeros(nd, 1))[1]
    vel = u if model == "kinematic" else ca.reshape(x[3:], 5, n)[3:5, :]
    y = ca.vertcat(ca.vec(e), ca.vec(u), ca.vec(vel))
    g = ca.Function("interval", [z, p, d], [adv(z, ca.repmat(p, 1, steps), d), y])
    run = g.mapaccum("fv_run", records)
    return N.compile_function(run)


def _reference_function(scenario: Scenario) -> ca.Function:
    t = ca.SX.sym("t")
    ref = scenario.spec.reference
    out = [N.to_casadi(e, {T_SYMBOL: t}) for e in (ref.v0_expr, ref.w0_expr)]
    return ca.Function("reference", [t], [ca.vertcat(*[ca.SX(o) for o in out])])


@lru_cache(maxsize=64)
def _spec_floats(spec: Any) -> tuple[np.ndarray, np.ndarray]:
    """The gains (n, k) (:data:`~formation_verify.numeric.PARAMETER_NAMES` after the offsets) and the
    formation's offsets (n, 3) of a spec as floats (read-only; cached: the conversion from the
    exact sympy numbers costs about 10 ms at 1000 robots)."""
    names = N.PARAMETER_NAMES[spec.model][3:]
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


def _initial_state(scenario: Scenario, poses: np.ndarray | None = None) -> np.ndarray:
    poses = np.asarray(scenario.initial_poses if poses is None else poses, float)
    if scenario.model == "dynamic":
        poses = np.column_stack([poses, np.asarray(scenario.initial_velocities, float)])
    return np.concatenate([[0.0], scenario.r0_pose, poses.ravel()])


def disturbance_samples(scenario: Scenario, n_samples: int | None = None) -> np.ndarray:
    """The disturbance samples, shape ``(n_samples, n, n_channels)``, each held ``sample_time`` s.

    Drawn with ``numpy.random.default_rng(scenario.disturbance_seed)``, one signal after
    the other in the scenario's order (``n_samples`` draws each); Gaussian draws are
    clipped to the signal's bound.  Reproducible and bounded by construction.
    """
    channels = N.DISTURBANCE_CHANNELS[scenario.model]
    count = n_samples if n_samples is not None else int(math.ceil(scenario.duration /
                                                                  scenario.disturbance_sample_time - 1e-9)) + 1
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


def _grid(scenario: Scenario, record_step: float) -> tuple[int, int]:
    """(steps per record, number of records after t = 0)."""
    steps = int(round(record_step / scenario.step))
    return steps, int(round(scenario.duration / record_step))


def _columns(scenario: Scenario, record_step: float, steps: int, total: int) -> tuple[np.ndarray, np.ndarray]:
    """Parameter columns (one per record interval) and disturbance columns (one per step)."""
    params = _parameters(scenario)
    starts = np.arange(total) * record_step
    phase = np.zeros(total, dtype=int)
    for k, sw in enumerate(scenario.switches, start=1):
        phase[starts >= sw.time - 1e-9 * max(1.0, sw.time)] = k
    P = np.column_stack([params[k] for k in phase]) if total else np.zeros((params[0].size, 0))
    nd = len(N.DISTURBANCE_CHANNELS[scenario.model]) * scenario.n
    if scenario.disturbances:
        step_t = np.arange(total * steps) * scenario.step
        index = np.floor(step_t / scenario.disturbance_sample_time + 1e-9).astype(int)
        samples = disturbance_samples(scenario, int(index.max()) + 1)
        D = samples.reshape(samples.shape[0], nd)[index].T
    else:
        D = np.zeros((nd, total * steps))
    return np.asfortranarray(P), np.asfortranarray(D)


def _progress(total: int, enabled: bool | None, desc: str) -> Any:
    from tqdm import tqdm
    if enabled is None:
        enabled = sys.stderr.isatty()
    return tqdm(total=total, disable=not enabled, desc=desc, unit="chunk", leave=False)


def _run(scenario: Scenario, record_step: float, z0: np.ndarray, *, progress: bool | None = None,
         chunks: int = 20, h: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Integrate one initial state; returns z at t_0..t_M (nz, M+1) and observations (ny, M+1)."""
    sc = scenario if h is None else scenario.with_options(step=h)
    steps, M = _grid(sc, record_step)
    J = max(1, min(chunks, M + 1))
    C = int(math.ceil((M + 1) / J))
    P, D = _columns(sc, record_step, steps, J * C)
    ref = sc.spec.reference
    kernel = _kernel(tuple(sc.spec.formation.leaders), sc.model, ref.v0, ref.w0, sc.method, sc.step, steps, C)
    Z, Y = [z0[:, None]], []
    z = z0
    with _progress(J, progress, sc.name) as bar:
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
#: Output times per call of the compiled observation (:func:`_observer`); bounds its work memory.
_OBSERVE_CHUNK = 16


@lru_cache(maxsize=32)
def _observer(leaders: tuple[int, ...], model: str, v0: str, w0: str, records: int) -> N.CompiledFunction:
    """``obs(Z, p) -> Y``: the observation of :func:`_kernel` (errors, controls, velocities) at
    ``records`` states ``Z`` (nz x records, z = [t; x]) sharing the parameters ``p`` (npar x 1)."""
    from formation_verify.expr import parse_expression
    v0e, w0e = parse_expression(v0, key="reference.v0"), parse_expression(w0, key="reference.w0")
    outputs = N.formation_outputs(leaders, model, v0=v0e, w0=w0e)  # errors and controls in one pass
    n = len(leaders)
    if n <= _SMALL:
        outputs = outputs.expand()
    nz, npar = outputs.numel_in(1) + 1, outputs.numel_in(2)
    z, p = ca.MX.sym("z", nz), ca.MX.sym("p", npar)
    x = z[1:]
    e, u = outputs(z[0], x, p)
    vel = u if model == "kinematic" else ca.reshape(x[3:], 5, n)[3:5, :]
    y = ca.vertcat(ca.vec(e), ca.vec(u), ca.vec(vel))
    one = ca.Function("observe", [z, p], [y])
    Z, P = ca.MX.sym("Z", nz, records), ca.MX.sym("p", npar)
    mapped = one.map("observe_map", "serial", records, [1], [])  # p is shared, not repeated
    from formation_verify.integrators import default_flags
    return N.compile_function(ca.Function("fv_observe", [Z, P], [mapped(Z, P)]), flags=default_flags())


def _observe(scenario: Scenario, Z: np.ndarray, phase: np.ndarray, P: np.ndarray) -> np.ndarray:
    """The observations (errors, controls, velocities) at the states ``Z`` (nz x T), column k with
    the parameters ``P[:, phase[k]]``: one compiled call per phase and chunk of output times."""
    ref = scenario.spec.reference
    T = Z.shape[1]
    C = max(1, min(_OBSERVE_CHUNK, T))
    obs = _observer(tuple(scenario.spec.formation.leaders), scenario.model, ref.v0, ref.w0, C)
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
        nsamples = int(math.ceil(T / ts - 1e-9))
        ends.append(np.arange(1, nsamples) * ts)
    allends = np.sort(np.concatenate(ends))
    keep = np.concatenate([[True], np.diff(allends) > 1e-9 * max(1.0, T)])
    seg_end = allends[keep]
    seg_end = seg_end[seg_end <= T + 1e-9 * max(1.0, T)]
    seg_end[-1] = T
    starts = np.concatenate([[0.0], seg_end[:-1]])
    tol = 1e-9 * max(1.0, T)
    seg_p = np.zeros(len(seg_end), dtype=np.int64)
    for k, sw in enumerate(scenario.switches, start=1):
        seg_p[starts >= sw.time - tol] = k
    seg_d = np.floor(starts / ts + 1e-9).astype(np.int64) if scenario.disturbances else np.zeros_like(seg_p)
    rec = np.abs(seg_end / out - np.round(seg_end / out)) < 1e-7
    P = np.column_stack(_parameters(scenario))
    nd = len(N.DISTURBANCE_CHANNELS[scenario.model]) * scenario.n
    if scenario.disturbances:
        samples = disturbance_samples(scenario, max(nsamples, int(seg_d.max()) + 1))
        D = samples.reshape(samples.shape[0], nd).T
    else:
        D = np.zeros((nd, 1))
    return seg_end, seg_p, seg_d, rec.astype(np.int64), np.asfortranarray(P), np.asfortranarray(D)


def _run_adaptive(scenario: Scenario, z0: np.ndarray, *, progress: bool | None = None, chunks: int = 20,
                  rtol: float | None = None, atol: float | None = None
                  ) -> tuple[np.ndarray, np.ndarray, dict[str, float], np.ndarray]:
    """:func:`_run` with the error-controlled DOP853 (:mod:`formation_verify.integrators`).

    Returns z at the output times (nz, M+1), the observations (ny, M+1), the driver's
    statistics and ``(P, phase)``: the parameter columns and the column of each output time."""
    from formation_verify import integrators
    sc = scenario
    rtol = sc.rtol if rtol is None else rtol
    atol = sc.atol if atol is None else atol
    ref = sc.spec.reference
    leaders = tuple(sc.spec.formation.leaders)
    kernel = integrators.closed_loop_kernel(leaders, sc.model, ref.v0, ref.w0, sc.method, _SMALL)
    seg_end, seg_p, seg_d, rec, P, D = _segments(sc)
    S = len(seg_end)
    # chunks (for the progress bar) end only at recorded events (a parameter or disturbance
    # change, or the end): there the integrator restarts anyway, so chunking changes nothing
    event = np.ones(S, dtype=bool)
    event[:-1] = (seg_p[1:] != seg_p[:-1]) | (seg_d[1:] != seg_d[:-1])
    cand = np.flatnonzero(event & (rec != 0)) + 1  # possible chunk ends (exclusive), includes S
    J = max(1, min(chunks, len(cand)))
    picks = np.unique(np.searchsorted(cand, np.linspace(0, S, J + 1)[1:] - 1e-9))
    bounds = np.concatenate([[0], cand[np.minimum(picks, len(cand) - 1)]])
    bounds = np.unique(bounds)
    M = int(np.count_nonzero(rec))
    tgrid = np.arange(M + 1) * sc.output_step
    Z = np.empty((z0.size, M + 1), order="F")  # [t; x] at the output times; the driver writes into it
    Z[0] = tgrid
    Z[1:, 0] = z0[1:]
    t, x, h, col = 0.0, z0[1:].copy(), sc.step, 1
    stats: dict[str, float] = {}
    with _progress(J, progress, sc.name) as bar:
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
        phase[tgrid >= sw.time - 1e-9 * max(1.0, sw.time)] = k
    # right-continuous: the sample at a switch uses the new offsets
    Y = _observe(sc, Z, phase, P)
    return Z, Y, stats, (P, phase)


# -- trajectory ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Trajectory:
    """A simulated run, time on the first axis of every array.

    Attributes
    ----------
    t : ndarray, shape (T,)
        Sample times [s], ``T = duration / output_step + 1``.
    states : ndarray, shape (T, n+1, k)
        Global states; row 0 is R0, row i robot R_i.  Kinematic k = 3 (x, y, th);
        dynamic k = 5 (x, y, th, v, w), R0's v, w being v0(t), w0(t).
    errors : ndarray, shape (T, n, 3)
        (e_x, e_y, e_th) of each robot, eqs. (13) rotated by (2), computed from
        ``states`` by :func:`~formation_verify.numeric.pair_error_function` with the
        offsets active at each time (the schedule is right-continuous).
    commands : ndarray, shape (T, n, 2)
        Controller outputs: (v, w) of (15) (kinematic) or (u1, u2) of (26) (dynamic).
    velocities : ndarray, shape (T, n, 2)
        Commanded velocities (v, w): kinematic = ``commands``, dynamic = the velocity
        states (the dynamic controller commands forces).  Neither includes the disturbance.
    disturbance : ndarray, shape (T, n, n_channels)
        Disturbance active at each time, channels :data:`~formation_verify.numeric.DISTURBANCE_CHANNELS`.
    offsets : ndarray, shape (T, n, 3)
        Offsets (dx, dy, dth) of (13) active at each time.
    scenario : Scenario
    integrator : dict
        ``method``, ``order``, ``step``, ``output_step``, ``steps``, ``wall_time`` [s] and,
        when estimated, ``error_estimate_states`` / ``error_estimate_errors`` (max abs).
    """

    t: np.ndarray
    states: np.ndarray
    errors: np.ndarray
    commands: np.ndarray
    velocities: np.ndarray
    disturbance: np.ndarray
    offsets: np.ndarray
    scenario: Scenario = field(repr=False)
    integrator: Mapping[str, Any] = field(default_factory=dict)

    @property
    def n(self) -> int:
        """Number of robots."""
        return self.errors.shape[1]


def _split(scenario: Scenario, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = scenario.n
    T = Y.shape[-1]
    lead = Y.shape[:-2]
    e = Y[..., 0:3 * n, :].reshape(*lead, n, 3, T)
    u = Y[..., 3 * n:5 * n, :].reshape(*lead, n, 2, T)
    v = Y[..., 5 * n:7 * n, :].reshape(*lead, n, 2, T)
    move = lambda a: np.moveaxis(a, -1, -3)  # noqa: E731 - (..., n, c, T) -> (..., T, n, c)
    return move(e), move(u), move(v)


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
    z0 = _initial_state(scenario)
    adaptive = scenario.method in N.ADAPTIVE_METHODS
    if adaptive:
        Z, Y, stats, P_out = _run_adaptive(scenario, z0, progress=progress)
    else:
        Z, Y = _run(scenario, scenario.output_step, z0, progress=progress)
    wall = time.perf_counter() - start
    n, model = scenario.n, scenario.model
    k = len(N.STATE_NAMES[model])
    t = np.arange(Z.shape[1]) * scenario.output_step
    robots = Z[4:].T.reshape(len(t), n, k)
    r0 = Z[1:4].T
    if model == "dynamic":
        ref = np.array(_reference_function(scenario).map(len(t))(t[None, :])).T
        r0 = np.column_stack([r0, ref])
    states = np.concatenate([r0[:, None, :], robots], axis=1)
    errors, commands, velocities = _split(scenario, Y)
    integ: dict[str, Any] = {"method": scenario.method, "order": N.RK_METHODS[scenario.method],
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
        Z2, Y2, _, _ = _run_adaptive(scenario, z0, progress=progress, rtol=scenario.rtol / 1000,
                                  atol=scenario.atol / 1000)
        integ["error_estimate_states"] = float(np.max(np.abs(Z2[1:] - Z[1:])))
        integ["error_estimate_errors"] = float(np.max(np.abs(Y2[:3 * n] - Y[:3 * n])))
        integ["error_estimate_method"] = "difference to a run with rtol and atol / 1000"
    elif estimate_error:
        Z2, Y2 = _run(scenario, scenario.output_step, z0, progress=progress, h=scenario.step / 2)
        factor = 2 ** integ["order"] / (2 ** integ["order"] - 1)
        integ["error_estimate_states"] = float(np.max(np.abs(Z2[1:] - Z[1:])) * factor)
        integ["error_estimate_errors"] = float(np.max(np.abs(Y2[:3 * n] - Y[:3 * n])) * factor)
    npar = len(N.PARAMETER_NAMES[model])
    if adaptive:
        P_phase, phase = P_out
        offsets = P_phase.T.reshape(P_phase.shape[1], n, npar)[:, :, 0:3][phase]
    else:
        P = _columns(scenario, scenario.output_step, 1, len(t))[0]
        offsets = P.T.reshape(len(t), n, npar)[:, :, 0:3]
    dist = np.zeros((len(t), n, len(N.DISTURBANCE_CHANNELS[model])))
    if scenario.disturbances:
        index = np.floor(t / scenario.disturbance_sample_time + 1e-9).astype(int)
        dist = disturbance_samples(scenario, int(index.max()) + 1)[index]
    return Trajectory(t, states, errors, commands, velocities, dist, offsets, scenario, integ)


# -- summary ------------------------------------------------------------------------------
def formation_times(t: np.ndarray, errors: np.ndarray, start: float, end: float, tol: float,
                    *, closed: bool = True) -> np.ndarray:
    """Time after ``start`` from which each robot stays in formation until ``end``.

    A robot is in formation when max(|e_x|, |e_y|, |e_th|) <= ``tol``.  Returns, per
    robot (last axis of ``errors[..., n, 3]``), the first sample time t* in the phase
    such that the condition holds at every later sample of the phase, minus ``start``;
    NaN when it does not hold at the phase's last sample.  The phase is [start, end]
    (``closed``) or [start, end) (a phase ending at a switch: the sample at the switch
    already uses the new offsets).  ``errors`` has shape (T, ..., n, 3).
    """
    mask = (t >= start - 1e-9) & ((t <= end + 1e-9) if closed else (t < end - 1e-9))
    tt, ee = t[mask], np.max(np.abs(errors[mask]), axis=-1)  # (T', ..., n)
    bad = ee > tol
    last_bad = np.where(bad.any(axis=0), bad.shape[0] - 1 - np.argmax(bad[::-1], axis=0), -1)
    out = np.full(last_bad.shape, np.nan)
    ok = last_bad < bad.shape[0] - 1
    out[ok] = tt[last_bad[ok] + 1] - start
    return out


def summarize(traj: Trajectory) -> dict[str, Any]:
    """Per-robot summary: formation times, peak and steady-state errors, peak commands.

    * ``formation_time`` per phase: :func:`formation_times` with the scenario's
      ``formation_tolerance`` (relative to the phase start; ``None`` if not reached);
    * ``peak_error``: max |e_x|, |e_y|, |e_th| over the run;
    * ``steady_state_error`` per phase: max |e_x|, |e_y|, |e_th| over the last
      ``steady_window`` seconds of the phase;
    * ``peak_velocity``: max |v|, |w| of :attr:`Trajectory.velocities`;
      dynamic also ``peak_force`` (max |u1|, |u2|).
    """
    sc = traj.scenario
    phases = []
    for start, end, _ in sc.phases():
        ft = formation_times(traj.t, traj.errors, start, end, sc.formation_tolerance, closed=end >= sc.duration)
        window = (traj.t >= max(start, end - sc.steady_window) - 1e-9) & (traj.t <= end + 1e-9)
        if end < sc.duration:  # the sample at a switch already belongs to the next phase
            window &= traj.t < end - 1e-9
        steady = np.max(np.abs(traj.errors[window]), axis=0)
        phases.append({"start": start, "end": end, "formation_time": ft, "steady": steady})
    robots = []
    peak = np.max(np.abs(traj.errors), axis=0)
    peak_vel = np.max(np.abs(traj.velocities), axis=0)
    peak_u = np.max(np.abs(traj.commands), axis=0)
    nan = lambda v: None if not np.isfinite(v) else float(v)  # noqa: E731
    for i in range(traj.n):
        row: dict[str, Any] = {
            "robot": i + 1,
            "formation_time": [nan(p["formation_time"][i]) for p in phases],
            "peak_error": dict(zip(("x", "y", "th"), map(float, peak[i]))),
            "steady_state_error": [dict(zip(("x", "y", "th"), map(float, p["steady"][i]))) for p in phases],
            "peak_velocity": dict(zip(("v", "w"), map(float, peak_vel[i]))),
        }
        if sc.model == "dynamic":
            row["peak_force"] = dict(zip(("u1", "u2"), map(float, peak_u[i])))
        robots.append(row)
    all_ft = [p["formation_time"] for p in phases]
    return {
        "scenario": sc.describe(),
        "integrator": dict(traj.integrator),
        "definitions": {
            "formation_time": f"first time after the phase start from which max(|e_x|,|e_y|,|e_th|) <= "
                              f"{sc.formation_tolerance:g} until the phase end (null: not reached)",
            "steady_state_error": f"max |e| over the last {sc.steady_window:g} s of each phase",
        },
        "phases": [{"start": p["start"], "end": p["end"],
                    "formation_time": None if np.isnan(ft).any() else float(np.max(ft))}
                   for p, ft in zip(phases, all_ft)],
        "robots": robots,
    }


# -- Monte Carlo ----------------------------------------------------------------------------
@dataclass(frozen=True)
class MonteCarloResult:
    """Runs of one scenario from many initial poses.

    Attributes
    ----------
    t : ndarray, shape (T,)
        Recording times (every ``record_step`` s).
    initial_poses : ndarray, shape (N, n, 3)
    errors : ndarray, shape (N, T, n, 3)
    commands, velocities : ndarray, shape (N, T, n, 2)
    final_states : ndarray, shape (N, n_state)
        ``x`` of :func:`~formation_verify.numeric.formation_rhs` at the end.
    formation_time : ndarray, shape (N, n)
        :func:`formation_times` of the first phase on the recording grid (NaN: not reached).
    peak_errors : ndarray, shape (N, n, 3)
        On the recording grid.
    wall_time : float
    """

    t: np.ndarray
    initial_poses: np.ndarray
    errors: np.ndarray
    commands: np.ndarray
    velocities: np.ndarray
    final_states: np.ndarray
    formation_time: np.ndarray
    peak_errors: np.ndarray
    scenario: Scenario = field(repr=False)
    seed: int = 0
    wall_time: float = 0.0


def monte_carlo(scenario: Scenario, n_samples: int, seed: int = 0, *, position_spread: float = 0.5,
                heading_spread: float = math.pi / 4, record_step: float | None = None, threads: int = 2,
                batch: int = 100, progress: bool | None = None) -> MonteCarloResult:
    """Run ``scenario`` from ``n_samples`` random initial poses, in parallel threads.

    The initial poses are the scenario's plus U(-position_spread, position_spread) m
    on x, y and U(-heading_spread, heading_spread) rad on th, drawn with
    ``numpy.random.default_rng(seed)``.  The compiled run (the same C as
    :func:`simulate`) is loaded with ``casadi.external`` and evaluated by
    ``Function.map(batch, "thread", threads)``.  Every sample sees the same
    disturbance realisation.  A scenario with an error-controlled method
    (``dop853-adaptive``) runs the adaptive integrator itself per sample (same ``rtol``,
    ``atol`` and largest step as :func:`simulate`), ``threads`` samples at a time; its
    accuracy is never traded for a fixed step.

    Parameters
    ----------
    record_step : float, optional
        Recording interval (default: 0.5 s, or ``output_step`` if larger); a multiple of
        the step that divides the duration and the switch times.
    """
    if not isinstance(scenario, Scenario):
        raise SpecError("scenario", f"expected a Scenario, got a {type(scenario).__name__}")
    if isinstance(n_samples, bool) or not isinstance(n_samples, int) or n_samples < 1:
        raise SpecError("n_samples", f"expected a positive integer, got {n_samples!r}")
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise SpecError("threads", f"expected a positive integer, got {threads!r}")
    record = float(record_step) if record_step is not None else max(0.5, scenario.output_step)
    try:
        sc = scenario.with_options(output_step=record)
    except SpecError as err:
        raise SpecError("record_step", err.problem) from None
    start = time.perf_counter()
    rng = np.random.default_rng(seed)
    n = sc.n
    base = np.asarray(sc.initial_poses, float)
    poses = np.empty((n_samples, n, 3))
    poses[:, :, :2] = base[None, :, :2] + rng.uniform(-position_spread, position_spread, (n_samples, n, 2))
    poses[:, :, 2] = base[None, :, 2] + rng.uniform(-heading_spread, heading_spread, (n_samples, n))
    if sc.method in N.ADAPTIVE_METHODS:
        Y, final = _monte_carlo_adaptive(sc, poses, threads, progress)
        M = Y.shape[2] - 1
        t = np.arange(M + 1) * record
        errors, commands, velocities = _split(sc, Y)
        phases = sc.phases()
        ft = formation_times(t, np.moveaxis(errors, 1, 0), phases[0][0], phases[0][1], sc.formation_tolerance,
                             closed=phases[0][1] >= sc.duration)
        return MonteCarloResult(t, poses, errors, commands, velocities, final, ft, np.max(np.abs(errors), axis=1),
                                scenario, seed, time.perf_counter() - start)
    steps, M = _grid(sc, record)
    P, D = _columns(sc, record, steps, M + 1)
    ref = sc.spec.reference
    kernel = _kernel(tuple(sc.spec.formation.leaders), sc.model, ref.v0, ref.w0, sc.method, sc.step, steps, M + 1)
    batch = max(1, min(batch, n_samples))
    mapped = kernel.external.map(batch, "thread", threads)
    Pd, Dd = ca.DM(P), ca.DM(D)
    Ys, Zs = [], []
    with _progress(int(math.ceil(n_samples / batch)), progress, f"monte carlo {sc.name}") as bar:
        for b0 in range(0, n_samples, batch):
            chunk = poses[b0:b0 + batch]
            k = chunk.shape[0]
            Z0 = np.column_stack([_initial_state(sc, c) for c in chunk] +
                                 [_initial_state(sc, chunk[-1])] * (batch - k))
            Zb, Yb = mapped(ca.DM(Z0), Pd, Dd)
            ny = Yb.size1()
            Ys.append(Yb.full().reshape(ny, batch, M + 1)[:, :k])
            Zs.append(Zb.full().reshape(Zb.size1(), batch, M + 1)[:, :k, -2 if M + 1 > 1 else -1])
            bar.update(1)
    Y = np.concatenate(Ys, axis=1).transpose(1, 0, 2)  # (N, ny, T)
    t = np.arange(M + 1) * record
    errors, commands, velocities = _split(sc, Y)
    final = np.concatenate(Zs, axis=1).T[:, 1:]
    phases = sc.phases()
    ft = formation_times(t, np.moveaxis(errors, 1, 0), phases[0][0], phases[0][1], sc.formation_tolerance,
                         closed=phases[0][1] >= sc.duration)
    return MonteCarloResult(t, poses, errors, commands, velocities, final, ft, np.max(np.abs(errors), axis=1),
                            scenario, seed, time.perf_counter() - start)


def _monte_carlo_adaptive(sc: Scenario, poses: np.ndarray, threads: int, progress: bool | None
                          ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`monte_carlo` of an error-controlled scenario: the adaptive integrator (same
    tolerances and largest step as :func:`simulate`) per sample, ``threads`` samples at a time
    (the compiled code releases the GIL).  Returns the observations (N, ny, T) and final states."""
    from concurrent.futures import ThreadPoolExecutor

    def one(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        Z, Y, _, _ = _run_adaptive(sc, _initial_state(sc, pose), progress=False)
        return Y, Z[1:, -1]

    first = one(poses[0])  # compiles (or loads) the kernels once, before the threads start
    out = [first]
    with _progress(len(poses), progress, f"monte carlo {sc.name}") as bar:
        bar.update(1)
        with ThreadPoolExecutor(max_workers=threads) as pool:
            for res in pool.map(one, poses[1:]):
                out.append(res)
                bar.update(1)
    return np.stack([y for y, _ in out]), np.stack([f for _, f in out])


# -- files ----------------------------------------------------------------------------------
#: Arrays of the trajectory npz file, in order, with their shapes (see :class:`Trajectory`).
NPZ_LAYOUT = {
    "t": "(T,) sample times [s]",
    "states": "(T, n+1, k) global states, row 0 = R0; k = 3 (x, y, th) or 5 (x, y, th, v, w)",
    "errors": "(T, n, 3) e_x, e_y, e_th of each robot, eqs. (13) and (2)",
    "commands": "(T, n, 2) controller outputs: (v, w) of (15) or (u1, u2) of (26)",
    "velocities": "(T, n, 2) commanded velocities v, w (dynamic: the velocity states)",
    "disturbance": "(T, n, c) disturbance per channel (numeric.DISTURBANCE_CHANNELS[model])",
    "offsets": "(T, n, 3) offsets dx, dy, dth of (13) active at each time",
    "leaders": "(n,) leader of each robot (0 = R0)",
    "state_names": "(k,) names of the last axis of states",
    "channels": "(c,) disturbance channel names",
    "model": "() 'kinematic' or 'dynamic'",
}


def save_npz(traj: Trajectory, path: Any) -> None:
    """Write the trajectory as a compressed npz with the arrays of :data:`NPZ_LAYOUT`."""
    model = traj.scenario.model
    np.savez_compressed(path, t=traj.t, states=traj.states, errors=traj.errors, commands=traj.commands,
                        velocities=traj.velocities, disturbance=traj.disturbance, offsets=traj.offsets,
                        leaders=np.array(traj.scenario.spec.formation.leaders),
                        state_names=np.array(N.STATE_NAMES[model]),
                        channels=np.array(N.DISTURBANCE_CHANNELS[model]), model=np.array(model))


def summary_rows(summary: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The per-robot summary flattened to one row per robot and phase (the CSV file)."""
    rows = []
    for r in summary["robots"]:
        for k, ph in enumerate(summary["phases"]):
            row = {"robot": r["robot"], "phase": k, "phase_start": ph["start"], "phase_end": ph["end"],
                   "formation_time": r["formation_time"][k]}
            row.update({f"peak_e_{c}": v for c, v in r["peak_error"].items()})
            row.update({f"steady_e_{c}": v for c, v in r["steady_state_error"][k].items()})
            row.update({f"peak_{c}": v for c, v in r["peak_velocity"].items()})
            row.update({f"peak_{c}": v for c, v in r.get("peak_force", {}).items()})
            rows.append(row)
    return rows


def save_summary(summary: Mapping[str, Any], json_path: Any, csv_path: Any) -> None:
    """Write the summary as JSON and as CSV (one row per robot and phase)."""
    import csv
    import json
    with open(json_path, "w") as fh:
        json.dump(summary, fh, indent=2)
        fh.write("\n")
    rows = summary_rows(summary)
    with open(csv_path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
