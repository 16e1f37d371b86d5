"""Measurement: route (e') torus-step's float stage against route (e)'s, for the dynamic model, fraction by fraction.

Run with ``python benchmarks/bench_torus_step.py [--fractions 0.95 0.88 0.8] [--ns 128] [--nphi 192 384]``.
Nothing here proves anything: it prints the float margins the two routes' proposals are accepted on
(``certification/routes/torus.py``, ``certification/routes/torus_step.py``; their docstrings have the
soundness arguments), on the same converse-Lyapunov nodes, to show where route (e) fails and why
route (e') does not.

Route (e) asks the *derivative* of the bilinear ``P(s, phi)`` along the flow to satisfy the decay
condition on every cell.  For the dynamic model (32) the converse P is ill-conditioned
(p_max / p_min about 1e5) and strongly curved along the flow, and the linear interpolation's
derivative error ``h |P''| / 2`` swamps the margin (docs/certify.md, "Route (e)").  Route (e') asks
``e^{2 lam h} Phi(eta)^T P_{a+1}(eta) Phi(eta) <= P_a(eta)`` per cell instead, with the transition over
the cell along each flow line: nothing is interpolated along the flow.

Printed per case and fraction of the QR estimate mu: route (e)'s float flow and jump margins (its
512 x 96 grid; must be < 0), and route (e')'s worst Bernstein margin per unit time relative to P
(:func:`~formation_verify.certification.routes.torus_step.float_margin`, on the midpoints of the validated
transitions; must be < 0), its jump margin (must be < 0) and its budget: the exact check's interpolation
term ``2 e_int sqrt(p_max/p_min)`` over the margin (the route accepts at most
:data:`~formation_verify.defaults.TORUS_STEP_BUDGET`).
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from formation_verify.arith import ball_bounds
from formation_verify.certification.family import family
from formation_verify.certification.routes import torus, torus_step
from formation_verify.defaults import TORUS_JUMP_SHARE, TORUS_STEP_JUMP_SHARE
from formation_verify.expr import parse_expression

CASES = (("12", "sin(t) + sin(sqrt(2)*t)"), ("12", "1 + 0.5*sin(t) + 0.5*sin(sqrt(2)*t)"),
         ("17", "sin(t) + sin(sqrt(2)*t)"), ("17", "1 + 0.5*sin(t) + 0.5*sin(sqrt(2)*t)"))
OVERRATE = 0.5          # lam_gen = lam + OVERRATE (mu - lam), as both routes' first try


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
        # the validated transitions and e_int depend on the grid only, not on the rate
        grids = {Nphi: (torus_step.line_transitions(fam, terms, args.ns, 2 * Nphi).mid,
                        float(ball_bounds(torus_step.interpolation_error(fam, terms, args.ns, Nphi))[1]))
                 for Nphi in args.nphi}
        for frac in args.fractions:
            lam = frac * mu
            t0 = time.perf_counter()
            cont = torus.weighted_nodes(fam, terms, 512, 96, mu, lam, OVERRATE, TORUS_JUMP_SHARE)
            flow, jump = torus.float_margins(fam, terms, cont / np.linalg.eigvalsh(cont).min(), lam)
            line = f"  {frac:.2f} mu: (e) 512 x 96 flow {flow:+.3g} jump {jump:+.3g}"
            for Nphi in args.nphi:
                lines, e_int = grids[Nphi]
                nodes = torus.weighted_nodes(fam, terms, args.ns, Nphi, mu, lam, OVERRATE, TORUS_STEP_JUMP_SHARE)
                nodes = nodes / np.linalg.eigvalsh(nodes).min()
                sjump = torus.jump_margin(nodes, float(terms[1][0][0]), float(terms[1][1][0]))
                margin = torus_step.float_margin(nodes, lines, lam, T1 / args.ns)
                ev = np.linalg.eigvalsh(nodes)
                budget = 2 * e_int * np.sqrt(ev.max() / ev.min()) / (-margin * T1 / args.ns) if margin < 0 else np.inf
                line += (f" | (e') {args.ns} x {Nphi}: margin {margin:+.4f} jump {sjump:+.3g}"
                         f" budget {budget:.2g}")
            print(line + f"  ({time.perf_counter() - t0:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
