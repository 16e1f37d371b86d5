"""Monte Carlo: one scenario run from many random initial poses, in parallel threads."""
from __future__ import annotations

import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from formation_verify.errors import SpecError
from formation_verify.numeric.model_view import numeric_model
from formation_verify.numeric.runge_kutta import ADAPTIVE_METHODS
from formation_verify.parallel import progress_bar
from formation_verify.scenarios import Scenario
from formation_verify.simulation.run import (fixed_step_kernel, initial_state, record_columns,
                                             record_grid, run_adaptive)
from formation_verify.simulation.trajectory import formation_times, split_observations

__all__ = ["MonteCarloResult", "monte_carlo"]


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
        ``x`` of :func:`~formation_verify.numeric.compose.formation_rhs` at the end.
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
    if sc.method in ADAPTIVE_METHODS:
        Y, final = _monte_carlo_adaptive(sc, poses, threads, progress)
        M = Y.shape[2] - 1
        t = np.arange(M + 1) * record
        errors, commands, velocities = split_observations(sc, Y)
        phases = sc.phases()
        ft = formation_times(t, np.moveaxis(errors, 1, 0), phases[0][0], phases[0][1], sc.formation_tolerance,
                             closed=phases[0][1] >= sc.duration)
        return MonteCarloResult(t, poses, errors, commands, velocities, final, ft, np.max(np.abs(errors), axis=1),
                                scenario, seed, time.perf_counter() - start)
    steps, M = record_grid(sc, record)
    P, D = record_columns(sc, record, steps, M + 1)
    ref = sc.spec.reference
    kernel = fixed_step_kernel(tuple(sc.spec.formation.leaders), numeric_model(sc.model), ref.v0, ref.w0,
                               sc.method, sc.step, steps, M + 1)
    batch = max(1, min(batch, n_samples))
    mapped = kernel.external.map(batch, "thread", threads)
    Pd, Dd = ca.DM(P), ca.DM(D)
    Ys, Zs = [], []
    with progress_bar(int(math.ceil(n_samples / batch)), progress, f"monte carlo {sc.name}") as bar:
        for b0 in range(0, n_samples, batch):
            chunk = poses[b0:b0 + batch]
            k = chunk.shape[0]
            Z0 = np.column_stack([initial_state(sc, c) for c in chunk] +
                                 [initial_state(sc, chunk[-1])] * (batch - k))
            Zb, Yb = mapped(ca.DM(Z0), Pd, Dd)
            ny = Yb.size1()
            Ys.append(Yb.full().reshape(ny, batch, M + 1)[:, :k])
            Zs.append(Zb.full().reshape(Zb.size1(), batch, M + 1)[:, :k, -2 if M + 1 > 1 else -1])
            bar.update(1)
    Y = np.concatenate(Ys, axis=1).transpose(1, 0, 2)  # (N, ny, T)
    t = np.arange(M + 1) * record
    errors, commands, velocities = split_observations(sc, Y)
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
    def one(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        Z, Y, _, _ = run_adaptive(sc, initial_state(sc, pose), progress=False)
        return Y, Z[1:, -1]

    first = one(poses[0])  # compiles (or loads) the kernels once, before the threads start
    out = [first]
    with progress_bar(len(poses), progress, f"monte carlo {sc.name}") as bar:
        bar.update(1)
        with ThreadPoolExecutor(max_workers=threads) as pool:
            for res in pool.map(one, poses[1:]):
                out.append(res)
                bar.update(1)
    return np.stack([y for y, _ in out]), np.stack([f for _, f in out])


