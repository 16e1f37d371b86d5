"""Tightness of the certified transient envelope K_i against an adversarial search (issue 8 item 2).

Run: ``python benchmarks/bench_envelope.py [--size small|full]``.  For the paper set-up (ball
radius 1, both models) it prints, robot by robot, the certified ``K_i`` and ``M_i = sup|x1_i|``
beside the worst ratio ``max_t |e_i(t)| e^{lambda_i t} / |e_i(0)|`` and the worst ``sup|x1_i|``
found by the search of ``tests/envelope_search.py`` (random starts on the ball boundary,
aligned starts, then batched hill-climbing), and ``K_i / found`` (target: <= 10).  Then the
largest K along chains of 5 and 50 robots (target: K_50 <= 10 K_5), with the worst ratio a
search finds on the chain of 50 (aligned starts are the worst found there).

``--size small`` (default) runs a few hundred simulations per model and the chain-50 search
on a handful of starts; ``--size full`` is what the figures in docs/certify.md were measured with.
"""
from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from fractions import Fraction
from pathlib import Path

import numpy as np


def _search_module():
    path = Path(__file__).resolve().parent.parent / "tests" / "envelope_search.py"
    spec = importlib.util.spec_from_file_location("envelope_search", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


SIZES = {"small": dict(random=120, rounds=2, climbers=8, chain_starts=8),
         "full": dict(random=4000, rounds=6, climbers=64, chain_starts=200)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", choices=tuple(SIZES), default="small")
    size = SIZES[ap.parse_args().size]
    from formation_verify.certification import certify
    from formation_verify.certification.envelope import compose_envelopes
    from formation_verify.certification.pipeline import _premises
    from formation_verify.spec import chain_spec, paper_spec

    es = _search_module()
    for model in ("kinematic", "dynamic"):
        t0 = time.perf_counter()
        cert = certify(paper_spec(model))
        tc = time.perf_counter() - t0
        lam = np.array([r.closed_loop_rate for r in cert.per_robot])
        t0 = time.perf_counter()
        res = es.search(paper_spec(model), lam, 1.0, random=size["random"], rounds=size["rounds"],
                        climbers=size["climbers"], t_end=10.0 / lam.min(), dt=0.01)
        ts = time.perf_counter() - t0
        print(f"== {model}, paper set-up, ball 1: certify {tc:.1f} s, search {res.simulations} simulations {ts:.1f} s")
        print(f"{'robot':>5} {'lambda':>8} {'K certified':>12} {'ratio found':>12} {'K/found':>8} "
              f"{'M certified':>12} {'sup|x1| found':>14}")
        for r, f, s in zip(cert.per_robot, res.ratio, res.x1_sup):
            k = "no useful" if r.overshoot is None else f"{r.overshoot:.4g}"
            q = "-" if r.overshoot is None else f"{r.overshoot / f:.3g}"
            m = "-" if r.x1_sup is None else f"{r.x1_sup:.4g}"
            bad = "  VIOLATION" if r.overshoot is not None and f > r.overshoot else ""
            print(f"{r.robot:>5} {r.closed_loop_rate:>8.4g} {k:>12} {f:>12.4g} {q:>8} {m:>12} {s:>14.4g}{bad}")
        if cert.separation:
            sep = cert.separation
            print(f"   separation: phases {[round(p['min_distance'], 4) for p in sep['phases']]} m; collision-free "
                  f"radius {float(Fraction(sep['collision_free_radius'])):.4g}, first phase alone "
                  f"{float(Fraction(sep['first_phase_radius'])):.4g}")
    for model in ("kinematic", "dynamic"):
        ks = {}
        for n in (5, 50):
            t0 = time.perf_counter()
            spec = chain_spec(n, model)
            c = certify(spec)
            # log10 K of every robot, also those above the usefulness threshold (the file omits them)
            pre = _premises(spec)
            env = compose_envelopes(spec.formation.leaders, spec.formation.order,
                                    {r.robot: c.lyapunov[r.nominal] for r in c.per_robot},
                                    {r.robot: c.lyapunov[r.heading] for r in c.per_robot},
                                    pre.om, pre.nu, pre.bv0, c.ball_radius, pre.outputs)
            logk = max(e.log10_overshoot for e in env)
            ks[n] = (logk, time.perf_counter() - t0, c)
        print(f"== {model} chain: largest log10 K: 5 robots {ks[5][0]:.3f} ({ks[5][1]:.1f} s), 50 robots "
              f"{ks[50][0]:.3f} ({ks[50][1]:.1f} s); K_50 / K_5 = 10^{ks[50][0] - ks[5][0]:.2f} (target <= 10^1)")
        c50 = ks[50][2]
        lam = np.array([r.closed_loop_rate for r in c50.per_robot])
        spec = chain_spec(50, model)
        rng = np.random.default_rng(1)
        d = rng.normal(size=(size["chain_starts"], 1, es.batch_rhs(spec)[1]))
        X0 = np.repeat(d / np.linalg.norm(d, axis=2, keepdims=True), 50, axis=1)
        t0 = time.perf_counter()
        r, _ = es.ratios(spec, X0, lam, 8.0 / lam.min(), 0.002)
        print(f"   chain 50, aligned starts ({len(X0)}, dt 0.002): worst ratio found {r.max():.4g} (robot "
              f"{int(r.max(0).argmax()) + 1}), chain 5 truth ~55-66: the truth itself grows "
              f"{r.max() / 55:.3g}x ({time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()
