"""Falsification beside the sampled-data section (``certify --sample-time H``): the held loop, simulated.

Nothing here proves anything.  The sampled section certifies, per Lyapunov certificate id, the
linearized zero-order-hold subsystem ``x' = Ac x + Bs x_k`` (:mod:`formation_verify.certification.sampled`):
``|x(t)| <= K e^{-rate (t - t0)} |x(t0)|`` from a sample time t0, intersample included, and the loop
rate ``min(l1, l2, f max(l1, l2))`` of the robots' subsystems.  This module simulates the *nonlinear*
sampled pair loop instead -- the derived error dynamics (14)/(25) under the controller (15)/(26)
evaluated at the held errors (:func:`formation_verify.symbolic.sampled.sampled_closed_loop`, lambdified,
never retyped), with the leader's data held (the reference R0 for a constant ``v_0, w_0``) -- by
classical RK4 with :data:`~formation_verify.defaults.SAMPLED_SEARCH_SUBSTEPS` steps per sample interval:

* on the invariant sets of the cascade (nominal: ``x2 = x2_k = 0``; heading: its rows are free of x1)
  the held loop *is* the linear subsystem, so simulating its basis vectors gives the transition
  matrix ``Phi(t)``, and ``max_t sigma_max(Phi(t)) e^{rate t}`` is the worst ratio over *every*
  initial direction (on the substep grid): it must not exceed the certified K; the spectral radius of
  ``Phi(H)`` gives the simulated rate ``-log(rho)/H``, which must not be below the certified one;
* the whole pair loop, linearized by central differences of the simulated one-period map at
  amplitude :data:`~formation_verify.defaults.SAMPLED_SEARCH_AMPLITUDE`, gives the simulated loop
  rate, which must not be below the certified loop rate (the section's claim is local).

A certified value that a simulation contradicts is a violation (a bug), reported as the other
searches' are (:func:`~formation_verify.certification.falsify.falsification_search`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from functools import lru_cache
from typing import Any, Callable, Mapping

import numpy as np
import sympy as sp

from formation_verify.certification.certificate import Certificate, SampledCertificate
from formation_verify.certification.family import rk4
from formation_verify.defaults import (SAMPLED_SEARCH_AMPLITUDE, SAMPLED_SEARCH_INTERVALS, SAMPLED_SEARCH_SUBSTEPS,
                                       SAMPLED_SEARCH_TOLERANCE, SEARCH_TRANSIENT_RATES)
from formation_verify.expr import parse_constant
from formation_verify.models import get_model
from formation_verify.symbolic.sampled import held, sampled_closed_loop
from formation_verify.symbolic.symbols import PAIR

__all__ = ["SampledSearch", "sampled_search", "held_pair_map"]


@dataclass(frozen=True)
class SampledSearch:
    """What the simulated held loop gave beside the sampled section, and every certified value it contradicted.

    ``subsystems[part][cid]`` (part ``"certificates"`` at ``sample_time``, ``"limit"`` at ``max_sample_time``):
    ``worst_ratio`` (over every direction), ``certified_K``, ``simulated_rate``, ``certified_rate``;
    ``loop[part]``: the simulated and certified loop rates.
    """

    subsystems: Mapping[str, Mapping[str, Mapping[str, float]]]
    loop: Mapping[str, Mapping[str, float]]
    simulations: int
    violations: tuple[str, ...]

    def to_json(self) -> dict:
        return {"substeps": SAMPLED_SEARCH_SUBSTEPS, "amplitude": SAMPLED_SEARCH_AMPLITUDE,
                "simulations": self.simulations,
                "note": "the nonlinear sampled pair loop (derived, RK4): worst ratio over every initial direction "
                        "of each subsystem, simulated rates from the one-period map",
                "subsystems": {p: {c: dict(v) for c, v in d.items()} for p, d in self.subsystems.items()},
                "loop": {p: dict(v) for p, v in self.loop.items()}}


@lru_cache(maxsize=8)
def _held_rhs(model: str) -> tuple[Callable, int, tuple[str, ...]]:
    """``(f, n, gain names)``: ``f(x, xk, vL, wL, dth, gains...) -> x'`` of the held pair loop (derived,
    lambdified; batched over rows), n the size of the error state."""
    declared = get_model(model)
    rhs = sampled_closed_loop(declared)
    state = tuple(declared.error_state)
    gains = tuple(declared.all_gains)
    args = list(state) + [held(s) for s in state] + [PAIR.vL, PAIR.wL, PAIR.dth] + [PAIR.gain(g) for g in gains]
    return sp.lambdify(args, [rhs[s] for s in state], "numpy"), len(state), gains


def held_pair_map(model: str, gains: Mapping[str, Any], v0: float, w0: float, H: float,
                  substeps: int = SAMPLED_SEARCH_SUBSTEPS) -> Callable[[np.ndarray, int], np.ndarray]:
    """``run(X0, intervals) -> X`` (B, intervals * substeps + 1, n): the held pair loop from the rows of X0.

    The controller is evaluated at every sample time ``k H`` from the errors then and held; the leader
    (R0) moves with the constant ``v0, w0``; no heading offset.
    """
    f, n, names = _held_rhs(model)
    # exact gain texts (maybe irrational) by the whitelist parser; m, j cancel in (26)
    g = [float(parse_constant(str(gains[k]), key=f"gains.{k}")) if k in gains else 1.0 for k in names]
    h = H / substeps

    def rhs(X: np.ndarray, Xk: np.ndarray) -> np.ndarray:
        cols = [X[:, k] for k in range(n)] + [Xk[:, k] for k in range(n)] + [v0, w0, 0.0] + g
        out = f(*cols)
        return np.stack([np.broadcast_to(np.asarray(o, float), X.shape[:1]) for o in out], axis=1)

    def run(X0: np.ndarray, intervals: int) -> np.ndarray:
        X = np.array(X0, float)
        out = [X.copy()]
        for _ in range(intervals):
            Xk = X.copy()
            for _ in range(substeps):  # one RK4 step at a time: every substep is recorded
                X = rk4(lambda _t, Y: rhs(Y, Xk), X, 0.0, h, 1)
                out.append(X)
        return np.stack(out, axis=1)
    return run


def _rate(M: np.ndarray, H: float) -> float:
    rho = float(np.max(np.abs(np.linalg.eigvals(M))))
    return math.inf if rho == 0 else -math.log(rho) / H


def _subsystem(sc: SampledCertificate, v0: float) -> tuple[dict, int]:
    """Worst ratio over every direction and simulated rate of one certified subsystem (invariant start).

    One sample interval is simulated from the basis vectors (``Psi(s)``, s on the substep grid); on the
    invariant set the held loop is linear and the same on every interval, so ``Phi(k H + s) = Psi(s) M^k``
    with ``M = Psi(H)`` over ``SEARCH_TRANSIENT_RATES / rate`` (at most :data:`SAMPLED_SEARCH_INTERVALS`
    intervals).
    """
    declared = get_model(sc.model)
    state = list(declared.error_state)
    part = declared.x1 if sc.subsystem == "nominal" else declared.x2
    idx = [state.index(s) for s in part]
    H, rate = float(Fraction(sc.sample_time)), sc.rate_float
    intervals = min(SAMPLED_SEARCH_INTERVALS, max(10, math.ceil(SEARCH_TRANSIENT_RATES / max(rate, 1e-9) / H)))
    run = held_pair_map(sc.model, sc.gains, v0, float(Fraction(sc.w0)), H)
    X0 = np.zeros((len(idx), len(state)))
    X0[np.arange(len(idx)), idx] = 1.0  # linear on the invariant set: amplitude 1 is as good as any
    Psi = run(X0, 1)[:, :, idx].transpose(1, 2, 0)  # (substep, component, basis): columns = basis responses
    M = Psi[-1]
    s_grid = np.arange(Psi.shape[0] - 1) * (H / SAMPLED_SEARCH_SUBSTEPS)
    power = np.eye(len(idx))
    worst = 1.0
    for k in range(intervals):
        sigma = np.linalg.svd(Psi[:-1] @ power, compute_uv=False)[:, 0]
        worst = max(worst, float(np.max(sigma * np.exp(rate * (k * H + s_grid)))))
        power = M @ power
    return {"worst_ratio": worst, "certified_K": sc.overshoot, "simulated_rate": _rate(M, H),
            "certified_rate": rate, "horizon": intervals * H}, len(idx)


def _loop_rate(model: str, gains: Mapping[str, str], w0: str, H: float, v0: float) -> tuple[float, int]:
    """The simulated rate of one robot's whole held pair loop: central differences of the one-period map at 0."""
    n = len(get_model(model).error_state)
    run = held_pair_map(model, gains, v0, float(Fraction(w0)), H)
    a = SAMPLED_SEARCH_AMPLITUDE
    E = np.eye(n) * a
    M = (run(E, 1)[:, -1, :] - run(-E, 1)[:, -1, :]).T / (2 * a)
    return _rate(M, H), 2 * n


def sampled_search(cert: Certificate) -> SampledSearch:
    """Simulate the held loop beside every sampled certificate of ``cert.sampled`` (module docstring).

    The loop rate is simulated per distinct gain set of the robots (``cert.gains``), at the reference's
    constant ``v0`` and ``w0`` (the sampled section requires them constant).
    """
    sampled = cert.sampled
    v0 = float(parse_constant(str(cert.reference.get("v0", "0")), key="reference.v0"))  # constant, maybe irrational
    robots = {tuple(sorted((k, v[i]) for k, v in cert.gains.items())) for i in range(cert.robots)}
    subs: dict[str, dict[str, dict]] = {}
    loop: dict[str, dict[str, float]] = {}
    bad, sims = [], 0
    for part, certified_loop in (("certificates", sampled.rate), ("limit", sampled.limit_rate)):
        certs = getattr(sampled, part)
        if not certs:
            continue
        subs[part] = {}
        for cid, sc in sorted(certs.items()):
            res, k = _subsystem(sc, v0)
            sims += k
            subs[part][cid] = res
            H = sc.sample_time
            if res["worst_ratio"] > res["certified_K"] * (1 + SAMPLED_SEARCH_TOLERANCE):
                bad.append(f"sampled {cid} at H = {H}: simulated ratio |x(t)| e^(rate t) / |x(0)| "
                           f"{res['worst_ratio']:.6g} exceeds the certified K = {res['certified_K']:.6g}")
            if res["simulated_rate"] < res["certified_rate"] * (1 - SAMPLED_SEARCH_TOLERANCE):
                bad.append(f"sampled {cid} at H = {H}: simulated rate {res['simulated_rate']:.6g} is below the "
                           f"certified {res['certified_rate']:.6g}")
        any_cert = next(iter(certs.values()))
        H = float(Fraction(any_cert.sample_time))
        rates = []
        for gains in sorted(robots):
            r, k = _loop_rate(cert.model, dict(gains), any_cert.w0, H, v0)
            sims += k
            rates.append(r)
        simulated = min(rates)
        loop[part] = {"simulated_rate": simulated, "certified_rate": certified_loop}
        if certified_loop > simulated * (1 + SAMPLED_SEARCH_TOLERANCE):
            bad.append(f"sampled loop at H = {any_cert.sample_time}: simulated rate {simulated:.6g} is below the "
                       f"certified loop rate {certified_loop:.6g}")
    return SampledSearch(subs, loop, sims, tuple(bad))
