"""Measurement: a discrete-step torus condition for the dynamic model, against route (e)'s flow condition.

Run with ``python benchmarks/bench_torus_step.py [--fractions 0.95 0.88 0.8] [--ns 128] [--nphi 192 384]``.
Nothing here proves anything: every number is computed in floats (RK4 transitions, numpy
eigenvalues).  It measures whether the design below -- not implemented in the package -- would
certify the dynamic model's quasi-periodic cases at 80 % or more of the Lyapunov exponent, where
route (e) (``certification/routes/torus.py``) reaches 30 % .. 88 %.

Route (e) asks the *derivative* of the bilinear ``P(s, phi)`` along the flow to satisfy the decay
condition on every cell.  For the dynamic model (32) the converse P is ill-conditioned
(p_max / p_min about 1e5) and strongly curved along the flow, and the linear interpolation's
derivative error ``h |P''| / 2`` swamps the margin (docs/certify.md, "Route (e)").

The discrete-step condition asks instead, on every cell ``[s_a, s_a + h] x [phi_j, phi_j + k]``
and for every ``eta`` in [0, 1] (``phi = phi_j + eta k``, P linear in eta between the lines)::

    e^{2 lam h} Phi(eta)^T P_{a+1}(eta) Phi(eta) <= P_a(eta),

``Phi(eta)`` the transition over the cell along the flow line phi (s' = 1, phi constant).  Nothing
is interpolated along the flow, so the flow-direction error is gone.  With ``P(s) = e^{2 lam (s_{a+1}
- s)} Phi(s_{a+1}, s)^T P_{a+1} Phi(s_{a+1}, s)`` inside the cell, ``V = x^T P x`` decays exactly at
``2 lam`` inside and jumps down at ``s = s_a``; the section jump at ``s = T1`` is route (e)'s.

Covering every eta with finitely many matrices (what this script evaluates, the design of an exact
check): interpolate ``Phi`` quadratically in eta through the transitions of the lines eta = 0, 1/2, 1,
``Phi^(eta) = sum_i b2_i(eta) Y_i`` (Bernstein control matrices ``Y_0 = Phi_0``, ``Y_1 = 2 Phi_1/2 -
(Phi_0 + Phi_1)/2``, ``Y_2 = Phi_1``).  ``y -> y^T Q y`` is convex, so (Jensen)
``x^T Phi^T P_{a+1}(eta) Phi^ x <= sum_k b3_k(eta) x^T U_k x`` with the degree-3 Bernstein coefficients::

    U_0 = Y0' P0 Y0,  U_1 = (Y0' P1 Y0 + 2 Y1' P0 Y1)/3,  U_2 = (2 Y1' P1 Y1 + Y2' P0 Y2)/3,  U_3 = Y2' P1 Y2

(``P0, P1`` the nodes of row a+1 on the lines j, j+1), and ``P_a(eta)`` has the coefficients
``L = (P_a0, (2 P_a0 + P_a1)/3, (P_a0 + 2 P_a1)/3, P_a1)``.  So ``e^{2 lam h} U_k <= L_k`` (k = 0..3)
decides the cell, up to the interpolation error ``|Phi - Phi^| <= sup|d^3 Phi / d eta^3| sqrt(3)/216``,
``sup|d^3 Phi/d eta^3| <~ r2 k^3 h |A1| e^{2 alpha h}`` (the third variational equation, Gronwall), taken
in the P metric: the script prints ``budget = 2 e_int sqrt(cond) / (margin h)`` (must be < 1).
An exact check would enclose the line transitions by a validated Taylor series (ball arithmetic)
and decide the 4 coefficient inequalities per cell with exact minors, as route (e) does its 9 vertices.

Printed per case and fraction of the QR estimate mu: route (e)'s float flow and jump margins
(its 512 x 96 grid; must be < 0), and for the discrete-step condition the worst Bernstein margin per
unit time relative to P (must be < 0), the jump margin (must be < 0) and the budget.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from formation_verify.certification.family import family, rk4
from formation_verify.certification.routes import torus
from formation_verify.defaults import TORUS_JUMP_SHARE
from formation_verify.expr import parse_expression

CASES = (("12", "sin(t) + sin(sqrt(2)*t)"), ("12", "1 + 0.5*sin(t) + 0.5*sin(sqrt(2)*t)"),
         ("17", "sin(t) + sin(sqrt(2)*t)"), ("17", "1 + 0.5*sin(t) + 0.5*sin(sqrt(2)*t)"))
OVERRATE = 0.5          # lam_gen = lam + OVERRATE (mu - lam), as route (e)'s first try
STEP_JUMP_SHARE = 0.6   # kappa share for the discrete condition (the jump needs more than route (e)'s 0.3)


def transitions(fam, terms, Ns: int, phis: np.ndarray, substeps: int = 8) -> np.ndarray:
    """``Phi[a, l]``: the transition over ``[s_a, s_a + h]`` along the line ``phis[l]`` (RK4, floats)."""
    c0, o1, r1, o2, r2 = torus._floats(terms)
    h = 2 * np.pi / o1 / Ns
    n = fam.size
    out = np.empty((Ns, len(phis), n, n))
    for a in range(Ns):
        def f(t, Y):
            w = c0 + r1 * np.sin(o1 * t) + r2 * np.sin(phis + o2 * t)
            return (fam.A0f + w[:, None, None] * fam.A1f) @ Y
        out[a] = rk4(f, np.broadcast_to(np.eye(n), (len(phis), n, n)).copy(), a * h, (a + 1) * h, substeps)
    return out


def step_margins(fam, terms, nodes: np.ndarray, lam: float) -> tuple[float, float]:
    """Worst Bernstein-coefficient margin (per unit time, relative to P) and the interpolation budget."""
    c0, o1, r1, o2, r2 = torus._floats(terms)
    Ns, Nphi = nodes.shape[0] - 1, nodes.shape[1]
    h, k = 2 * np.pi / o1 / Ns, 2 * np.pi / Nphi
    lines = transitions(fam, terms, Ns, np.arange(2 * Nphi) * k / 2)   # eta = 0 and 1/2 of every cell
    F0, Fm = lines[:, 0::2], lines[:, 1::2]
    F1 = np.roll(F0, -1, axis=1)
    Y = (F0, 2 * Fm - (F0 + F1) / 2, F1)
    tr = lambda X: np.swapaxes(X, -1, -2)  # noqa: E731
    Pb0, Pb1 = nodes[1:], np.roll(nodes[1:], -1, axis=1)
    Pa0, Pa1 = nodes[:-1], np.roll(nodes[:-1], -1, axis=1)
    U = (tr(Y[0]) @ Pb0 @ Y[0], (tr(Y[0]) @ Pb1 @ Y[0] + 2 * tr(Y[1]) @ Pb0 @ Y[1]) / 3,
         (2 * tr(Y[1]) @ Pb1 @ Y[1] + tr(Y[2]) @ Pb0 @ Y[2]) / 3, tr(Y[2]) @ Pb1 @ Y[2])
    L = (Pa0, (2 * Pa0 + Pa1) / 3, (Pa0 + 2 * Pa1) / 3, Pa1)
    c = np.exp(2 * lam * h)
    worst = -np.inf
    for Uk, Lk in zip(U, L):
        Li = np.linalg.inv(np.linalg.cholesky(Lk))
        X = Li @ (c * Uk - Lk) @ tr(Li)
        worst = max(worst, float(np.linalg.eigvalsh(0.5 * (X + tr(X)))[..., -1].max()) / h)
    alpha = np.linalg.norm(fam.A0f, 2) + (abs(c0) + abs(r1) + abs(r2)) * np.linalg.norm(fam.A1f, 2)
    d3 = abs(r2) * k ** 3 * h * np.linalg.norm(fam.A1f, 2) * np.exp(2 * alpha * h)
    e_int = d3 * np.sqrt(3) / 216
    ev = np.linalg.eigvalsh(nodes)
    cond = float(ev.max() / ev.min())
    budget = 2 * e_int * np.sqrt(cond) / (abs(worst) * h) if worst < 0 else np.inf
    return worst, budget


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fractions", type=float, nargs="+", default=[0.95, 0.88, 0.8])
    ap.add_argument("--ns", type=int, default=128)
    ap.add_argument("--nphi", type=int, nargs="+", default=[192, 384])
    args = ap.parse_args()
    for c3, text in CASES:
        fam = family("dynamic", "nominal", {"c3": c3, "c4": 5, "m": 1, "j": 1})
        terms = torus.torus_terms(parse_expression(text, key="w0"))
        mu = torus.lyapunov_estimate(fam, terms)
        T1 = 2 * np.pi / float(terms[1][0][0])
        print(f"dynamic c3 = {c3}, w0 = {text}: QR estimate mu = {mu:.4f}")
        for frac in args.fractions:
            lam = frac * mu
            lam_gen = lam + OVERRATE * (mu - lam)
            horizon = min(2000.0, 8.0 / (mu - lam_gen))
            t0 = time.perf_counter()
            cont = torus.proposal_nodes(fam, terms, 512, 96, lam_gen, horizon)
            cont = cont * np.exp(2 * TORUS_JUMP_SHARE * (lam_gen - lam) * np.arange(513) * T1 / 512)[:, None, None, None]
            flow, jump = torus.float_margins(fam, terms, cont / np.linalg.eigvalsh(cont).min(), lam)
            line = f"  {frac:.2f} mu: route (e) 512 x 96 flow {flow:+.3g} jump {jump:+.3g}"
            for Nphi in args.nphi:
                nodes = torus.proposal_nodes(fam, terms, args.ns, Nphi, lam_gen, horizon)
                s = np.arange(args.ns + 1) * T1 / args.ns
                nodes = nodes * np.exp(2 * STEP_JUMP_SHARE * (lam_gen - lam) * s)[:, None, None, None]
                nodes = nodes / np.linalg.eigvalsh(nodes).min()
                _, sjump = torus.float_margins(fam, terms, nodes, lam)
                margin, budget = step_margins(fam, terms, nodes, lam)
                line += (f" | step {args.ns} x {Nphi}: margin {margin:+.4f} jump {sjump:+.3g}"
                         f" budget {budget:.2g}")
            print(line + f"  ({time.perf_counter() - t0:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
