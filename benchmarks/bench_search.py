"""Benchmark of the falsification search built into `certify`: worst values found against the certified ones.

Run: ``python benchmarks/bench_search.py [SECONDS ...]`` (default: the CLI default budget and 30 s).
For the paper set-up (both models, ball radius 1, |delta| <= 0.5 on R2) it prints, per budget,
the worst transient ratio ``max_t |e_i(t)| e^{lambda_i t} / |e_i(0)|`` per robot and the worst
disturbance response beside the certified K_i and ultimate bounds, the number of simulations
and the set-up time (derivation, C build; not counted in the budget).  The baseline is the
independent search of issue 8 (about 100 000 simulations): worst ratios 42, 45, 49, 53, 55
(kinematic) and 30, 52, 54, 58, 66 (dynamic); disturbance 0.1763 m / 0.8483 m.  The search is
bounded in wall time, so a loaded machine runs fewer simulations in the same budget.
"""
from __future__ import annotations

import sys


def main(budgets: list[float]) -> None:
    from formation_verify.certification import certify
    from formation_verify.certification.falsify import falsification_search
    from formation_verify.defaults import SEARCH_SECONDS
    from formation_verify.spec import paper_spec

    budgets = budgets or [SEARCH_SECONDS, 30.0]
    for m in ("kinematic", "dynamic"):
        spec = paper_spec(m)
        cert = certify(spec)
        for b in budgets:
            rep = falsification_search(spec, cert, b, seed=0)
            tr, di = rep.transient, rep.disturbance
            ks = ", ".join(f"R{i} {r:.3g}" + ("" if rep.certified_K[i] is None else f" (K <= {rep.certified_K[i]:.4g})")
                           for i, r in tr.ratios.items())
            ds = ", ".join(f"R{i} {r:.5g} m (certified <= {rep.certified_ultimate[i]:.5g} m)"
                           for i, r in di.responses.items())
            print(f"{m:9s} budget {b:5.1f} s (setup {rep.setup_seconds:.1f} s): transient ratios [{tr.simulations} "
                  f"sims] {ks}")
            print(f"{'':9s} disturbance [{di.simulations} sims] {ds}; violations: {len(rep.violations)}")


if __name__ == "__main__":
    main([float(a) for a in sys.argv[1:]])
