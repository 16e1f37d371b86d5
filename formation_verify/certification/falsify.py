"""Falsification beside the certified bounds: the closed-loop error simulation and the necessity demo.

Nothing here proves anything.  :func:`simulate_errors` integrates every robot's closed-loop error
dynamics (16)/(27) through the numeric layer (CVODES), with an optional velocity disturbance; the
tests and benchmarks hold the certified envelopes and ultimate bounds against it (a certified
bound that a simulation leaves is a bug).  :func:`necessity_demo` illustrates the paper's
"only if" (Propositions 3.1/3.2) numerically.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from fractions import Fraction
from typing import Any, Callable, Mapping, Sequence

import casadi as ca
import numpy as np
import sympy as sp

from formation_verify.certification.certificate import Certificate
from formation_verify.certification.falsify_sampled import SampledSearch, sampled_search
from formation_verify.certification.robustness import disturbance_columns
from formation_verify.defaults import (FALSIFY_ABSTOL, FALSIFY_RELTOL, NECESSITY_CONVERGED, NECESSITY_DT,
                                       NECESSITY_T_END, SEARCH_BATCH, SEARCH_DISTURBANCE_RATES,
                                       SEARCH_FREQUENCIES, SEARCH_MAX_HORIZON, SEARCH_MAX_ROBOTS, SEARCH_POOL,
                                       SEARCH_SAMPLE_SHARE,
                                       SEARCH_STEP, SEARCH_TRANSIENT_RATES)
from formation_verify.errors import FormationVerifyError
from formation_verify.expr import T as t
from formation_verify.models import get_model
from formation_verify.numeric import compile_function, to_casadi
from formation_verify.spec import Spec
from formation_verify.symbolic.pair import closed_loop
from formation_verify.symbolic.symbols import PAIR

__all__ = ["simulate_errors", "necessity_demo", "error_size", "error_ode", "TransientSearch", "DisturbanceSearch",
           "SearchReport", "worst_transient_ratios", "worst_disturbance_responses", "falsification_search"]


def error_size(model: str) -> int:
    """Number of error components of one robot: the model's error state ((2)/(13), then (24) if any)."""
    return len(get_model(model).error_state)


def _needs_time(spec: Spec) -> bool:
    return spec.reference.v0_expr.has(t) or spec.reference.w0_expr.has(t)


def error_ode(spec: Spec) -> ca.Function:
    """``ode(t, x, d) -> x'``: every robot's closed-loop error dynamics (16)/(27), stacked, as one CasADi Function.

    ``x`` has :func:`error_size` rows per robot (the model's ``error_state`` order), ``d`` one
    additive disturbance per robot on its linear velocity, entering robot i's rows through the
    derived column ``E_F`` and its followers' through ``E_L(e_th)``
    (:func:`~formation_verify.certification.robustness.disturbance_columns`).  The right-hand
    sides are the derived closed loop (:func:`formation_verify.symbolic.pair.closed_loop`) of the
    registered model and its velocity recursion (15)/(24) (``velocity_recursion()``), translated.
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
    return ca.Function("error_ode", [tt, x, d], [ca.vertcat(*rhs)], ["t", "x", "d"], ["xdot"])


def simulate_errors(spec: Spec, e0: np.ndarray, t_end: float, *, dt: float = 0.02,
                    disturbance: Any = None, t0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Integrate every robot's closed-loop error dynamics (16)/(27) (:func:`error_ode`) with CVODES.

    ``e0`` has one row per robot (:func:`error_size` errors, in the order of the model's
    ``error_state``).  ``disturbance(t) -> array(n)`` is an additive disturbance on each
    robot's linear velocity, held constant over each step ``dt``.
    Returns ``(times, errors)`` with ``errors[k, i, :]``.
    """
    n = spec.robots
    ns = error_size(spec.model)
    f = error_ode(spec)
    tt = ca.SX.sym("t")
    x = ca.SX.sym("x", n * ns)
    d = ca.SX.sym("d", n)
    ode = f(tt, x, d)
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


# ---------------------------------------------------------------------------------------------
# The falsification search built into certify (issue 8 item 4): try to break the certified K_i and
# ultimate bounds by simulation.  A found violation is a bug (of the tool, or of a proof).
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class _SearchRun:
    """What every search reports: robot -> the worst value found (:attr:`worst`), and its cost.

    ``simulations``: trajectories simulated; ``seconds``: wall time (the simulator's set-up not counted).
    """

    simulations: int
    seconds: float

    @property
    def worst(self) -> Mapping[int, float]:
        raise NotImplementedError

    def summary(self, robot: Callable[[int, float], dict]) -> dict:
        """The report's section: the simulations, and ``robot(i, worst[i])`` under ``str(i)`` for every robot."""
        return {"simulations": self.simulations, "robots": {str(i): robot(i, r) for i, r in self.worst.items()}}


@dataclass(frozen=True)
class TransientSearch(_SearchRun):
    """Worst transient ratios found, robot -> ``max_t |e_i(t)| e^{lambda_i t} / |e_i(0)|``, and the witnesses.

    ``witnesses[i]`` is the initial error (one row per robot) of the worst ratio of robot i.
    """

    ratios: Mapping[int, float]
    witnesses: Mapping[int, tuple]

    @property
    def worst(self) -> Mapping[int, float]:
        return self.ratios


@dataclass(frozen=True)
class DisturbanceSearch(_SearchRun):
    """Worst disturbance responses found, robot -> ``max_t |x1_i(t)|`` from ``e(0) = 0``, and how they were found."""

    responses: Mapping[int, float]
    kinds: Mapping[int, str]

    @property
    def worst(self) -> Mapping[int, float]:
        return self.responses


@dataclass(frozen=True)
class SearchReport:
    """The built-in search beside a certificate: what was found, and every certified bound it exceeded.

    ``violations`` holds one sentence per exceeded bound; empty means nothing was broken
    (which proves nothing: it is a search, seeded and bounded in time).
    """

    seconds: float
    seed: int
    transient: TransientSearch | None
    disturbance: DisturbanceSearch | None
    certified_K: Mapping[int, float | None]
    certified_ultimate: Mapping[int, float]
    violations: tuple[str, ...]
    setup_seconds: float = 0.0
    compiled: bool = False
    skipped: str | None = None
    sampled: SampledSearch | None = None  # beside a sampled-data section

    def to_json(self) -> dict:
        out: dict[str, Any] = {"seconds": self.seconds, "setup_seconds": self.setup_seconds, "seed": self.seed,
                               "simulator": "RK4, step %g s, %s" % (SEARCH_STEP, "compiled C" if self.compiled
                                                                   else "CasADi virtual machine"),
                               "note": "falsification search by simulation (floating point, RK4): worst values "
                                       "found beside the certified ones; a search proves nothing, a violation is a "
                                       "bug", "violations": list(self.violations)}
        if self.skipped:
            out["skipped"] = self.skipped
        if self.transient is not None:
            out["transient"] = self.transient.summary(
                lambda i, r: {"worst_ratio": r, "certified_K": self.certified_K.get(i)})
        if self.sampled is not None:
            out["sampled"] = self.sampled.to_json()
        if self.disturbance is not None:
            out["disturbance"] = self.disturbance.summary(
                lambda i, r: {"worst_response": r, "certified_ultimate_bound": self.certified_ultimate.get(i),
                              "found_by": self.disturbance.kinds[i]})
        return out


class _Batch:
    """Fixed-step RK4 trajectories of :func:`error_ode`, batched, with reverse-mode gradients (CasADi).

    Robot j's disturbance over step k is ``D[j, k] + a_j s(c^T x_k)`` with ``s = +-1`` the sign
    (ties +1): open loop (``D``) or bang-bang feedback on a linear form of the error (``c, a``).
    """

    def __init__(self, spec: Spec, dt: float, steps: int) -> None:
        f = error_ode(spec)
        self.n, self.ns = spec.robots, error_size(spec.model)
        nx, n = self.n * self.ns, self.n
        self.nx, self.dt, self.steps = nx, dt, steps
        x, tk, dk, c, a = (ca.SX.sym("x", nx), ca.SX.sym("t"), ca.SX.sym("d", n), ca.SX.sym("c", nx),
                           ca.SX.sym("a", n))
        delta = dk + a * ca.if_else(ca.dot(c, x) >= 0, 1, -1)
        k1 = f(tk, x, delta)
        k2 = f(tk + dt / 2, x + dt / 2 * k1, delta)
        k3 = f(tk + dt / 2, x + dt / 2 * k2, delta)
        k4 = f(tk + dt, x + dt * k3, delta)
        step = ca.Function("fv_search_step", [x, tk, dk, c, a], [x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
        self.traj = step.mapaccum("fv_search_traj", steps)
        self.times = dt * np.arange(steps + 1)
        self._maps: dict[int, Any] = {}
        self._grad: ca.Function | None = None
        self.count = 0
        self.compiled = False
        try:  # one C call per batch of SEARCH_BATCH trajectories (numeric/build: gcc, cached on disk)
            f = compile_function(self.traj.map("fv_search_batch", "serial", SEARCH_BATCH, [], []))
            self._maps[SEARCH_BATCH] = f
            # without a C compiler numeric/build returns the Function evaluated by CasADi (same call interface)
            self.compiled = getattr(f, "library", None) is not None
            self.batched = True
        except FormationVerifyError:  # compilation failed: CasADi's virtual machine, same numbers, slower
            self.batched = False

    def run(self, x0: np.ndarray, D: np.ndarray | None = None, C: np.ndarray | None = None,
            A: np.ndarray | None = None) -> np.ndarray:
        """``x0`` (B, nx), ``D`` (B, n, steps), ``C`` (B, nx), ``A`` (B, n) -> states (B, steps + 1, nx)."""
        B0 = x0.shape[0]
        n, N, nx = self.n, self.steps, self.nx
        D = np.zeros((B0, n, N)) if D is None else D
        C = np.zeros((B0, nx)) if C is None else C
        A = np.zeros((B0, n)) if A is None else A
        B = B0
        if self.batched:  # pad to the compiled batch size
            B = -(-B0 // SEARCH_BATCH) * SEARCH_BATCH
            pad = B - B0
            x0p, D, C, A = (np.concatenate([v, np.zeros((pad,) + v.shape[1:])]) for v in (x0, D, C, A))
        else:
            x0p = x0
            if B not in self._maps:
                self._maps[B] = self.traj.map(B)
        T = np.tile(self.times[:-1], SEARCH_BATCH if self.batched else B)[None, :]
        Dm = np.concatenate(list(D), axis=1)
        Cm = np.repeat(C.T, N, axis=1)
        Am = np.repeat(A.T, N, axis=1)
        if self.batched:
            f, w = self._maps[SEARCH_BATCH], SEARCH_BATCH * N
            X = np.concatenate([np.asarray(f(x0p[b:b + SEARCH_BATCH].T, T, Dm[:, b * N:b * N + w],
                                             Cm[:, b * N:b * N + w], Am[:, b * N:b * N + w])[0])
                                for b in range(0, B, SEARCH_BATCH)], axis=1)
        else:
            X = np.asarray(self._maps[B](x0p.T, T, Dm, Cm, Am))  # (nx, B * N)
        self.count += B0
        X = X.reshape(nx, B, N).transpose(1, 2, 0)[:B0]
        return np.concatenate([x0[:, None, :], X], axis=1)

    def gradient(self, x0: np.ndarray, D: np.ndarray, W: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """``sum_k W[:, k] . x_k^2`` (k >= 1, open loop) and its gradients with respect to x0 and D."""
        if self._grad is None:
            nx, n, N = self.nx, self.n, self.steps
            x0s, Ds, Ws = ca.MX.sym("x0", nx), ca.MX.sym("D", n, N), ca.MX.sym("W", nx, N)
            X = self.traj(x0s, ca.DM(self.times[:-1][None, :]), Ds, ca.DM.zeros(nx, N), ca.DM.zeros(n, N))
            obj = ca.sum1(ca.sum2(Ws * X ** 2))
            self._grad = ca.Function("grad", [x0s, Ds, Ws], [obj, ca.gradient(obj, x0s), ca.gradient(obj, Ds)])
        obj, gx, gD = self._grad(x0, D, W)
        self.count += 1
        return float(obj), np.asarray(gx).ravel(), np.asarray(gD)


def _robot_norms(batch: _Batch, X: np.ndarray, comps: Sequence[int] | None = None) -> np.ndarray:
    """``|e_i(t_k)|`` (or of the components ``comps`` of each robot): shape (B, steps + 1, n)."""
    Y = X.reshape(X.shape[0], X.shape[1], batch.n, batch.ns)
    if comps is not None:
        Y = Y[..., list(comps)]
    return np.linalg.norm(Y, axis=3)


def _ball_sample(rng: np.random.Generator, B: int, n: int, ns: int, rho: float, own: int | None = None,
                 own_radius: np.ndarray | None = None) -> np.ndarray:
    e = rng.normal(size=(B, n, ns))
    e *= rho / np.linalg.norm(e, axis=2, keepdims=True)
    if own is not None and own_radius is not None:
        e[:, own - 1, :] *= own_radius[:, None] / rho
    return e.reshape(B, n * ns)


def _project_ball(x0: np.ndarray, n: int, ns: int, rho: float, own: int) -> np.ndarray:
    e = x0.reshape(n, ns).copy()
    r = np.linalg.norm(e, axis=1)
    scale = np.where(r > rho, rho / np.maximum(r, 1e-300), 1.0)
    e *= scale[:, None]
    ro = np.linalg.norm(e[own - 1])
    if ro < rho * 1e-4:
        e[own - 1] *= rho * 1e-4 / max(ro, 1e-300)
    return e.ravel()


def search_simulator(spec: Spec, horizon: float) -> "_Batch":
    """The batched RK4 simulator of the searches over ``[0, horizon]`` (derivation, translation, C build: setup)."""
    steps = max(10, int(math.ceil(min(horizon, SEARCH_MAX_HORIZON) / SEARCH_STEP)))
    return _Batch(spec, SEARCH_STEP, steps)


def worst_transient_ratios(spec: Spec, rates: Mapping[int, float], rho: float, seconds: float, *,
                           seed: int = 0, simulator: "_Batch | None" = None) -> TransientSearch:
    """Search for the worst ``max_t |e_i(t)| e^{lambda_i t} / |e_i(0)|`` over initial errors in the ball.

    ``rates[i]`` is robot i's certified rate lambda_i, ``rho`` the ball radius
    (``max_j |e_j(0)| <= rho``).  Seeded random starts on the ball boundary (every robot at
    radius rho, robot i also at smaller radii), then, robot by robot, projected gradient ascent
    on ``log`` of the ratio at its maximizing time (reverse-mode gradients of the RK4 trajectory),
    within ``seconds`` of wall time (after the set-up of ``simulator``, built here when None:
    :func:`search_simulator` over ``SEARCH_TRANSIENT_RATES / min lambda``).  Returns the worst
    ratio per robot (a lower bound of the true sup: a certified K_i must be at least as large).
    """
    n, ns = spec.robots, error_size(spec.model)
    lam = np.array([float(rates[i]) for i in range(1, n + 1)])
    batch = simulator or search_simulator(spec, SEARCH_TRANSIENT_RATES / max(float(lam.min()), 1e-9))
    start = time.monotonic()
    weight = np.exp(np.outer(batch.times, lam))  # (steps + 1, n)
    rng = np.random.default_rng(seed)
    best = {i: 1.0 for i in range(1, n + 1)}
    wit: dict[int, np.ndarray] = {i: np.zeros(n * ns) for i in range(1, n + 1)}
    pool: dict[int, list[tuple[float, np.ndarray]]] = {i: [] for i in range(1, n + 1)}

    def ratios(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        nrm = _robot_norms(batch, X)
        r = nrm * weight[None] / np.maximum(nrm[:, :1, :], 1e-300)
        return r.max(axis=1), r.argmax(axis=1)  # (B, n)

    def record(x0s: np.ndarray, R: np.ndarray) -> None:
        for i in range(1, n + 1):
            for b in np.argsort(-R[:, i - 1])[:SEARCH_POOL]:
                pool[i].append((float(R[b, i - 1]), x0s[b].copy()))
                if R[b, i - 1] > best[i]:
                    best[i], wit[i] = float(R[b, i - 1]), x0s[b].copy()
            pool[i] = sorted(pool[i], key=lambda p: -p[0])[:SEARCH_POOL]

    # phase 1: seeded random starts on the boundary
    sample_end = start + SEARCH_SAMPLE_SHARE * seconds
    first = True
    while first or time.monotonic() < sample_end:
        first = False
        # half of robot `own`'s starts at smaller radii rho e^-U(0, 4), half on the boundary (one draw decides:
        # two independent draws put some starts at radius up to 2 rho, outside the ball the bound is stated on)
        smaller = rng.uniform(size=SEARCH_BATCH) < 0.5
        radii = np.where(smaller, rho * np.exp(-rng.uniform(0, 4, size=SEARCH_BATCH)), rho)
        own = int(rng.integers(1, n + 1))
        x0s = _ball_sample(rng, SEARCH_BATCH, n, ns, rho, own, radii)
        R, _ = ratios(batch.run(x0s))
        record(x0s, R)
    # phase 2: a (1 + lambda) evolution strategy per robot, all robots sharing each batch (every trajectory
    # gives every robot's ratio): children of each robot's incumbent, step size adapted (x1.5 on success, x0.7
    # otherwise), restarted from the pool when it collapses, until the budget is spent
    deadline = start + seconds
    inc = {i: wit[i].copy() for i in range(1, n + 1)}
    val = {i: best[i] for i in range(1, n + 1)}
    sigma = {i: 0.3 * rho for i in range(1, n + 1)}
    restarts = {i: 0 for i in range(1, n + 1)}
    per = max(1, SEARCH_BATCH // n)
    while time.monotonic() < deadline:
        kids, parent = [], []
        for i in range(1, n + 1):
            for _ in range(per):
                kids.append(_project_ball(inc[i] + sigma[i] * rng.normal(size=n * ns), n, ns, rho, i))
                parent.append(i)
        x0s = np.array(kids)
        R, _ = ratios(batch.run(x0s))
        record(x0s, R)
        for i in range(1, n + 1):
            b = int(np.argmax(R[:, i - 1]))
            if R[b, i - 1] > val[i]:
                inc[i], val[i] = x0s[b].copy(), float(R[b, i - 1])
                sigma[i] = min(sigma[i] * 1.5, rho)
            else:
                sigma[i] *= 0.7
            if sigma[i] < 1e-3 * rho:  # converged: restart from the next start of the pool
                restarts[i] += 1
                _, inc[i] = pool[i][restarts[i] % len(pool[i])]
                val[i] = float(ratios(batch.run(inc[i][None]))[0][0, i - 1])
                sigma[i] = 0.3 * rho
    return TransientSearch(dict(best), {i: tuple(map(tuple, wit[i].reshape(n, ns).tolist())) for i in best},
                           simulations=batch.count, seconds=time.monotonic() - start)


def _frequency_grid(spec: Spec) -> list[float]:
    """Sinusoid frequencies to try: the reference's (constant w0: |w0|), those of the nominal matrix, a grid."""
    w0 = spec.reference.w0_expr
    freqs = [float(abs(sp.diff(f.args[0], t))) for f in w0.atoms(sp.sin, sp.cos) if sp.diff(f.args[0], t) != 0
             and not sp.diff(f.args[0], t).has(t)]
    if not w0.has(t):
        freqs.append(abs(float(w0)))
    freqs += list(SEARCH_FREQUENCIES)
    return sorted({round(f, 9) for f in freqs if f > 0})


def worst_disturbance_responses(spec: Spec, q: int, d: float, robots: Sequence[int], seconds: float, *,
                                rate: float, seed: int = 0, simulator: "_Batch | None" = None) -> DisturbanceSearch:
    """Search for the worst ``max_t |x1_i(t)|`` from ``e(0) = 0`` under ``|delta| <= d`` on robot q's velocity.

    Candidates: constant ``+-d``; bang-bang ``d sign(x_c)`` on every error component of robot
    q and of each robot of ``robots``; sinusoids and square waves of amplitude d at the
    reference's frequencies and a grid, 8 phases each.  From the best so far, robot by robot,
    the local optimizer (after the constant and bang-bang candidates, and again after each
    batch of periodic ones that improves a robot): ``delta_k = d sign(dJ/d delta_k)`` with ``J = |x1_i(t*)|^2`` at
    the maximizing time ``t*`` (the exact maximizer for a linear loop, a fixed-point iteration of
    the maximum principle otherwise), repeated while it improves and time remains.
    ``rate`` (the slowest certified nominal rate) sets the horizon of a ``simulator`` built here.
    """
    n, ns = spec.robots, error_size(spec.model)
    declared = get_model(spec.model)
    x1_comps = [declared.error_state.index(s) for s in declared.x1]
    batch = simulator or search_simulator(spec, SEARCH_DISTURBANCE_RATES / max(rate, 1e-9))
    steps = batch.steps
    robots = list(robots)
    start = time.monotonic()
    times = batch.times[:-1]
    rng = np.random.default_rng(seed)
    cands: list[tuple[str, np.ndarray | None, np.ndarray | None]] = []
    for s in (1.0, -1.0):
        D = np.zeros((n, steps))
        D[q - 1] = s * d
        cands.append((f"constant {s * d:+g}", D, None))
    for r in sorted({q, *robots}):
        for c in range(ns):
            for s in (1.0, -1.0):
                C = np.zeros(n * ns)
                C[(r - 1) * ns + c] = s
                cands.append((f"bang-bang d sign({'+' if s > 0 else '-'}{declared.error_state[c]} of R{r})", None, C))
    for w in _frequency_grid(spec):
        for ph in np.linspace(0, 2 * np.pi, 8, endpoint=False):
            for kind, sig in (("sin", np.sin(w * times + ph)), ("square", np.sign(np.sin(w * times + ph)))):
                D = np.zeros((n, steps))
                D[q - 1] = d * sig
                cands.append((f"{kind} {d:g} ({w:.4g} t + {ph:.3g})", D, None))
    best = {i: 0.0 for i in robots}
    kinds = {i: "none" for i in robots}
    bestD: dict[int, np.ndarray] = {i: np.zeros((n, steps)) for i in robots}
    deadline = start + seconds
    rows = lambda i: [(i - 1) * ns + c for c in x1_comps]  # noqa: E731
    stalled: set[int] = set()

    def evaluate(chunk) -> None:
        B = len(chunk)
        D = np.stack([c[1] if c[1] is not None else np.zeros((n, steps)) for c in chunk])
        C = np.stack([c[2] if c[2] is not None else np.zeros(n * ns) for c in chunk])
        A = np.zeros((B, n))
        for b, c in enumerate(chunk):
            if c[2] is not None:
                A[b, q - 1] = d
        X = batch.run(np.zeros((B, n * ns)), D, C, A)
        nrm = _robot_norms(batch, X, x1_comps)
        for b, c in enumerate(chunk):
            for i in robots:
                v = float(nrm[b, :, i - 1].max())
                if v > best[i]:
                    best[i], kinds[i] = v, c[0]
                    stalled.discard(i)
                    if c[2] is None:
                        bestD[i] = D[b].copy()
                    else:  # the realized feedback signal, as an open-loop one
                        Xr = X[b, :-1].reshape(steps, n * ns)
                        bestD[i] = np.zeros((n, steps))
                        bestD[i][q - 1] = d * np.where(Xr @ c[2] >= 0, 1.0, -1.0)

    def optimize() -> None:
        turn = 0
        while time.monotonic() < deadline and len(stalled) < len(robots):
            i = robots[turn % len(robots)]
            turn += 1
            if i in stalled:
                continue
            D = bestD[i]
            nrm = _robot_norms(batch, batch.run(np.zeros((1, n * ns)), D[None]), x1_comps)[0, :, i - 1]
            improved = False
            for k in sorted({max(int(np.argmax(nrm)), 1), steps}):  # aim at the worst time so far, and the end
                if time.monotonic() > deadline:
                    break
                W = np.zeros((n * ns, steps))
                W[rows(i), k - 1] = 1.0
                _, _, gD = batch.gradient(np.zeros(n * ns), D, W)
                new = D.copy()
                g = gD[q - 1]
                new[q - 1] = np.where(g > 0, d, np.where(g < 0, -d, D[q - 1]))
                nrm_new = _robot_norms(batch, batch.run(np.zeros((1, n * ns)), new[None]), x1_comps)[0]
                for j in robots:  # every robot is scored on every simulation
                    v = float(nrm_new[:, j - 1].max())
                    if v > best[j] * (1 + 1e-9):
                        best[j], kinds[j], bestD[j] = v, "local optimizer (sign of the gradient)", new
                        improved = improved or j == i
                        if j != i:
                            stalled.discard(j)
            if not improved:
                stalled.add(i)

    # the cheap candidates (constant, bang-bang), the local optimizer from them, then the periodic signals (each
    # improvement restarts the optimizer for that robot) while time remains
    cheap = [c for c in cands if not c[0].startswith(("sin", "square"))]
    rest = [c for c in cands if c[0].startswith(("sin", "square"))]
    evaluate(cheap)
    optimize()
    for lo in range(0, len(rest), SEARCH_BATCH):
        if time.monotonic() > deadline:
            break
        evaluate(rest[lo: lo + SEARCH_BATCH])
        optimize()
    del rng
    return DisturbanceSearch(best, kinds, simulations=batch.count, seconds=time.monotonic() - start)


def falsification_search(spec: Spec, cert: Certificate, seconds: float, *, seed: int = 0) -> SearchReport:
    """The search beside a certificate: worst transient ratios and disturbance responses, and any violation.

    The disturbance search first (at most half of ``seconds``, when the certificate has a
    disturbance), the transient search in the rest; the simulator's set-up is not counted.  A found
    ratio above a stated K_i, or a response above a certified ultimate bound, is a violation
    (a bug: the bound is claimed for every such initial error and disturbance).
    """
    if not cert.certified or spec.robots > SEARCH_MAX_ROBOTS:
        return SearchReport(0.0, seed, None, None, {}, {}, (),
                            skipped=None if not cert.certified else f"more than {SEARCH_MAX_ROBOTS} robots "
                                                                    "(defaults.SEARCH_MAX_ROBOTS)")
    t_setup = time.monotonic()
    rates = {r.robot: r.closed_loop_rate for r in cert.per_robot}
    K = {r.robot: r.overshoot for r in cert.per_robot}
    ub = {r.robot: float(r.ultimate_bound or 0.0) for r in cert.per_robot}
    rho = float(Fraction(cert.ball_radius))
    rb = cert.robustness
    q = rb.get("robot")
    affected = [i for i, m in (rb.get("method") or {}).items() if m != "unaffected"]
    share = 0.5 if q is not None and affected and float(rb.get("bound", 0)) > 0 else 1.0
    nominal_rate = min(r.nominal_rate for r in cert.per_robot)
    horizon = max(SEARCH_TRANSIENT_RATES / max(min(rates.values()), 1e-9),
                  SEARCH_DISTURBANCE_RATES / max(nominal_rate, 1e-9) if share < 1.0 else 0.0)
    sim = search_simulator(spec, horizon)
    setup = time.monotonic() - t_setup
    start = time.monotonic()
    dist = None
    if share < 1.0:  # at most half the budget (it stops when its local optimizer stalls); the rest: transients
        dist = worst_disturbance_responses(spec, int(q), float(rb["bound"]), sorted(int(i) for i in affected),
                                           share * seconds, rate=nominal_rate, seed=seed, simulator=sim)
    tr = worst_transient_ratios(spec, rates, rho, max(0.0, seconds - (time.monotonic() - start)), seed=seed,
                                simulator=sim)
    bad = []
    for i, r in tr.ratios.items():
        if K.get(i) is not None and r > K[i]:
            bad.append(f"robot {i}: simulated transient ratio {r:.6g} exceeds the certified K = {K[i]:.6g} "
                       f"(initial error {tr.witnesses[i]})")
    if dist is not None:
        for i, r in dist.responses.items():
            if r > ub[i]:
                bad.append(f"robot {i}: simulated disturbance response {r:.6g} exceeds the certified ultimate bound "
                           f"{ub[i]:.6g} ({dist.kinds[i]})")
    held = None
    if cert.sampled is not None and (cert.sampled.certificates or cert.sampled.limit):
        # deterministic and cheap (a few pair simulations): not part of the time budget
        held = sampled_search(cert)
        bad.extend(held.violations)
    return SearchReport(round(time.monotonic() - start, 3), seed, tr, dist, K, ub, tuple(bad), round(setup, 3),
                        sim.compiled, sampled=held)
