"""Monte Carlo: one scenario run from many random initial poses, in parallel threads or on a Dask cluster."""
from __future__ import annotations

import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np

from formation_verify.errors import SpecError
from formation_verify.numeric.model_view import numeric_model
from formation_verify.numeric.runge_kutta import ADAPTIVE_METHODS
from formation_verify.parallel import Backend, Session, map_tasks
from formation_verify.scenarios import Scenario
from formation_verify.simulation.run import (fixed_step_kernel, initial_state, record_columns,
                                             record_grid, run_adaptive_observed)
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

    @property
    def reached(self) -> np.ndarray:
        """(N,) whether every robot of the sample reached the formation in the first phase."""
        return np.all(np.isfinite(self.formation_time), axis=1)

    def rows(self) -> list[dict[str, Any]]:
        """One row per sample: the slowest robot's formation time ("" if not reached), peak and final errors."""
        worst = np.max(self.formation_time, axis=1)
        final = np.max(np.abs(self.errors[:, -1]), axis=(1, 2))
        return [{"sample": k, "formation_time": float(worst[k]) if self.reached[k] else "",
                 "peak_ex": float(np.max(self.peak_errors[k, :, 0])), "peak_ey": float(np.max(self.peak_errors[k, :, 1])),
                 "peak_eth": float(np.max(self.peak_errors[k, :, 2])), "final_error": float(final[k])}
                for k in range(len(self.initial_poses))]

    def summary(self) -> dict[str, Any]:
        """JSON-ready statistics: samples that reached the formation, its time (slowest robot), peak errors."""
        reached = self.reached
        worst = np.max(self.formation_time[reached], axis=1) if reached.any() else np.array([])
        stats = ({"mean": float(np.mean(worst)), "median": float(np.median(worst)), "max": float(np.max(worst))}
                 if worst.size else None)
        return {"scenario": self.scenario.name, "robots": int(self.initial_poses.shape[1]),
                "samples": int(len(self.initial_poses)), "seed": int(self.seed), "record_step": float(self.t[1] - self.t[0])
                if len(self.t) > 1 else None, "reached": int(reached.sum()), "formation_time": stats,
                "peak_error": {c: float(np.max(self.peak_errors[..., j])) for j, c in enumerate(("x", "y", "th"))},
                "final_error": float(np.max(np.abs(self.errors[:, -1]))), "wall_time": self.wall_time}


def monte_carlo(scenario: Scenario, n_samples: int, seed: int = 0, *, position_spread: float = 0.5,
                heading_spread: float = math.pi / 4, record_step: float | None = None, threads: int = 2,
                batch: int = 100, progress: bool | None = None, backend: Backend | Session | None = None
                ) -> MonteCarloResult:
    """Run ``scenario`` from ``n_samples`` random initial poses, in parallel threads or on a Dask cluster.

    The initial poses are the scenario's plus U(-position_spread, position_spread) m
    on x, y and U(-heading_spread, heading_spread) rad on th, drawn with
    ``numpy.random.default_rng(seed)`` in this process: sample k's pose depends only on
    ``(seed, k)``, never on the batches or the workers.  The compiled run (the same C as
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
    batch : int
        Samples per call of the mapped kernel (and per cluster task).
    backend : formation_verify.parallel.Backend or Session, optional
        Serial (default: this process, ``threads`` threads), a local cluster (``workers=N``) or
        a running scheduler: batches of ``batch`` samples are the tasks
        (:func:`formation_verify.parallel.map_tasks`), each worker runs one thread, and the
        result equals the serial one.
    """
    if not isinstance(scenario, Scenario):
        raise SpecError("scenario", f"expected a Scenario, got a {type(scenario).__name__}")
    if isinstance(n_samples, bool) or not isinstance(n_samples, int) or n_samples < 1:
        raise SpecError("n_samples", f"expected a positive integer, got {n_samples!r}")
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise SpecError("threads", f"expected a positive integer, got {threads!r}")
    if isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
        raise SpecError("batch", f"expected a positive integer, got {batch!r}")
    backend = backend or Backend()
    serial = (backend.backend if isinstance(backend, Session) else backend).serial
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
    adaptive = sc.method in ADAPTIVE_METHODS
    batch = max(1, min(batch, n_samples))
    ctx = _Batch(sc, record, batch, threads if serial else 1)
    if not serial:  # compile (or load) the kernels here once, before the workers load them
        _adaptive_batch(ctx, poses[:1]) if adaptive else _mapped_kernel(ctx)
    chunks = [poses[b0:b0 + batch] for b0 in range(0, n_samples, batch)]
    parts = map_tasks(_adaptive_batch if adaptive else _fixed_batch, chunks, context=ctx, backend=backend,
                      progress=progress, desc=f"monte carlo {sc.name}")
    Y = np.concatenate([p[0] for p in parts], axis=0)  # (N, ny, T)
    final = np.concatenate([p[1] for p in parts], axis=0)
    M = Y.shape[2] - 1
    t = np.arange(M + 1) * record
    errors, commands, velocities = split_observations(sc, Y)
    phases = sc.phases()
    ft = formation_times(t, np.moveaxis(errors, 1, 0), phases[0][0], phases[0][1], sc.formation_tolerance,
                         closed=phases[0][1] >= sc.duration)
    return MonteCarloResult(t, poses, errors, commands, velocities, final, ft, np.max(np.abs(errors), axis=1),
                            scenario, seed, time.perf_counter() - start)


@dataclass(frozen=True)
class _Batch:
    """What every batch of :func:`monte_carlo` shares (sent to each worker once)."""

    scenario: Scenario
    record: float
    batch: int
    threads: int


@lru_cache(maxsize=8)
def _mapped_kernel(ctx: _Batch) -> tuple[Any, ca.DM, ca.DM, int]:
    """The compiled fixed-step run mapped over ``ctx.batch`` samples (built once per process)."""
    sc = ctx.scenario
    steps, M = record_grid(sc, ctx.record)
    P, D = record_columns(sc, ctx.record, steps, M + 1)
    ref = sc.spec.reference
    kernel = fixed_step_kernel(tuple(sc.spec.formation.leaders), numeric_model(sc.model), ref.v0, ref.w0,
                               sc.method, sc.step, steps, M + 1)
    return kernel.external.map(ctx.batch, "thread", ctx.threads), ca.DM(P), ca.DM(D), M


def _fixed_batch(ctx: _Batch, chunk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One batch of a fixed-step scenario: observations (k, ny, T) and final states (k, nx); a pure task."""
    mapped, Pd, Dd, M = _mapped_kernel(ctx)
    sc, k = ctx.scenario, chunk.shape[0]
    Z0 = np.column_stack([initial_state(sc, c) for c in chunk] + [initial_state(sc, chunk[-1])] * (ctx.batch - k))
    Zb, Yb = mapped(ca.DM(Z0), Pd, Dd)
    Y = Yb.full().reshape(Yb.size1(), ctx.batch, M + 1)[:, :k].transpose(1, 0, 2)
    Z = Zb.full().reshape(Zb.size1(), ctx.batch, M + 1)[:, :k, -2 if M + 1 > 1 else -1]
    return Y, Z.T[:, 1:]


def _adaptive_batch(ctx: _Batch, chunk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One batch of an error-controlled scenario: the adaptive integrator (same tolerances and largest
    step as :func:`simulate`) per sample, ``ctx.threads`` samples at a time (the compiled code releases
    the GIL); observations (k, ny, T) and final states (k, nx); a pure task."""
    sc = ctx.scenario

    def one(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        Z, Y, _, _ = run_adaptive_observed(sc, initial_state(sc, pose), progress=False)
        return Y, Z[1:, -1]

    if ctx.threads > 1 and len(chunk) > 1:
        with ThreadPoolExecutor(max_workers=ctx.threads) as pool:
            out = list(pool.map(one, chunk))
    else:
        out = [one(p) for p in chunk]
    return np.stack([y for y, _ in out]), np.stack([f for _, f in out])
