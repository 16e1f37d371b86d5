"""An adversarial search for the worst transient ratio on the ball (tests and benchmarks/bench_envelope.py).

Nothing here proves anything: it looks for counterexamples to the certified envelope
(certification/envelope.py).  Every robot starts on the ball boundary ``|e_j(0)| = rho``; the
full nonlinear closed loop (16)/(27) -- the derived right-hand sides of
:func:`formation_verify.symbolic.pair.closed_loop` and the velocity recursion (15)/(24),
lambdified to numpy, never retyped -- is integrated by classical RK4 for a whole batch of
initial errors at once, and the search keeps, for every robot i, the largest

    ratio_i = max_t |e_i(t)| e^{lambda_i t} / |e_i(0)|       and       sup_t |x1_i(t)|.

Search: random directions, all robots aligned, then a local optimization (batched random
hill-climbing on the sphere product, shrinking steps) from the best start of every robot.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sympy as sp

from formation_verify.models import get_model
from formation_verify.symbolic.pair import closed_loop
from formation_verify.symbolic.symbols import PAIR


@dataclass(frozen=True)
class SearchResult:
    """Worst ratio and worst sup|x1| found per robot, the number of simulations, and the worst starts."""

    ratio: np.ndarray
    x1_sup: np.ndarray
    simulations: int
    worst_start: np.ndarray


def batch_rhs(spec):
    """``f(t, X)`` for a batch ``X[b, i, k]`` of error states (model order ``error_state``) of ``spec``."""
    declared = get_model(spec.model)
    ed = closed_loop(declared)
    st = tuple(declared.error_state)
    vel = declared.velocity_recursion()
    gnames = tuple(declared.all_gains)
    args = list(st) + [PAIR.vL, PAIR.wL, PAIR.dth] + [PAIR.gain(g) for g in gnames]
    f = sp.lambdify(args, [ed.rhs[s] for s in st], "numpy")
    fv = sp.lambdify(args, [vel[PAIR.v], vel[PAIR.w]], "numpy")
    t = sp.Symbol("t")
    v0 = sp.lambdify(t, spec.reference.v0_expr, "numpy")
    w0 = sp.lambdify(t, spec.reference.w0_expr, "numpy")
    gains = {i: [float(spec.gains.of(g, i)) for g in gnames] for i in range(1, spec.robots + 1)}
    leaders, order, ns = spec.formation.leaders, spec.formation.order, len(st)

    def rhs(tt: float, X: np.ndarray) -> np.ndarray:
        out = np.empty_like(X)
        vw = {0: (float(v0(tt)), float(w0(tt)))}
        for i in order:
            vL, wL = vw[leaders[i - 1]]
            a = [X[:, i - 1, k] for k in range(ns)] + [vL, wL, 0.0] + gains[i]
            r = f(*a)
            for k in range(ns):
                out[:, i - 1, k] = r[k]
            vv = fv(*a)
            vw[i] = (vv[0], vv[1])
        return out

    return rhs, ns, len(declared.x1)


def x1_columns(model: str) -> list[int]:
    """Indices of the x1 components (20)/(32) inside the model's error state."""
    declared = get_model(model)
    return [list(declared.error_state).index(s) for s in declared.x1]


def ratios(spec, X0: np.ndarray, lam: np.ndarray, t_end: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``ratio[b, i]`` and ``x1_sup[b, i]`` of the batch ``X0`` (RK4, step dt).

    The RK4 loop is written out here on purpose, not taken from the package
    (:func:`formation_verify.certification.family.rk4`): this search is the tests' independent
    check of the certified envelope, so it shares no numerical code with the tool it checks.  It is
    also not the same computation: ``family.rk4`` returns only the end state (the torus route's QR
    Lyapunov-exponent estimate, :func:`~formation_verify.certification.family.torus_lyapunov_rate`,
    on the linear families), while the ratios here are taken after every step of the nonlinear loop.
    """
    rhs, ns, _ = batch_rhs(spec)
    cols = x1_columns(spec.model)
    X = np.array(X0, dtype=float)
    n0 = np.linalg.norm(X, axis=2)
    ratio = np.ones_like(n0)
    sup1 = np.linalg.norm(X[:, :, cols], axis=2)
    t = 0.0
    for _ in range(int(round(t_end / dt))):
        k1 = rhs(t, X)
        k2 = rhs(t + dt / 2, X + dt / 2 * k1)
        k3 = rhs(t + dt / 2, X + dt / 2 * k2)
        k4 = rhs(t + dt, X + dt * k3)
        X = X + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t += dt
        ratio = np.maximum(ratio, np.linalg.norm(X, axis=2) * np.exp(lam * t) / n0)
        sup1 = np.maximum(sup1, np.linalg.norm(X[:, :, cols], axis=2))
    return ratio, sup1


def _sphere(Y: np.ndarray, rho: float) -> np.ndarray:
    return rho * Y / np.linalg.norm(Y, axis=2, keepdims=True)


def search(spec, lam, rho: float = 1.0, *, random: int = 200, rounds: int = 3, climbers: int = 24,
           t_end: float = 6.0, dt: float = 0.01, seed: int = 0) -> SearchResult:
    """The adversarial search of the module docstring (seeded)."""
    rng = np.random.default_rng(seed)
    rhs, ns, _ = batch_rhs(spec)
    n = spec.robots
    lam = np.asarray(lam, dtype=float)
    d = rng.normal(size=(random, n, ns))
    aligned = np.repeat(rng.normal(size=(max(random // 4, 1), 1, ns)), n, axis=1)
    X0 = _sphere(np.concatenate([d, aligned]), rho)
    r, s = ratios(spec, X0, lam, t_end, dt)
    sims = len(X0)
    best_r, best_s = r.max(0), s.max(0)
    starts = X0[r.argmax(0)]  # the best start of every robot
    step = 0.3
    for _ in range(rounds):
        cand = []
        for i in range(n):
            base = starts[i]
            cand.append(base[None] + step * rng.normal(size=(climbers, n, ns)))
        C = _sphere(np.concatenate(cand), rho)
        r, s = ratios(spec, C, lam, t_end, dt)
        sims += len(C)
        for i in range(n):
            block = slice(i * climbers, (i + 1) * climbers)
            j = int(np.argmax(r[block, i]))
            if r[block, i][j] > best_r[i]:
                best_r[i] = r[block, i][j]
                starts[i] = C[block][j]
        best_s = np.maximum(best_s, s.max(0))
        step *= 0.5
    return SearchResult(best_r, best_s, sims, starts)
