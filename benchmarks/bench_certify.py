"""Benchmark of `certify`: paper defaults, a 1000-robot chain, the periodic route, and the check.

Run: ``python benchmarks/bench_certify.py``.  Prints wall-clock times (fresh process,
caches cold except where noted), the envelope tightness from a Monte Carlo run and the
robustness bound against simulation.
"""
from __future__ import annotations

import time

import numpy as np


def _time(label, fn):
    t0 = time.perf_counter()
    out = fn()
    dt = time.perf_counter() - t0
    print(f"{label:<58s} {dt:8.2f} s")
    return out, dt


def main() -> None:
    t0 = time.perf_counter()
    from formation_verify.certification import certify, recheck, simulate_errors
    from formation_verify.certification.falsify import error_size
    from formation_verify.spec import chain_spec, paper_spec, spec_from_dict
    print(f"{'import':<58s} {time.perf_counter() - t0:8.2f} s")

    certs = {}
    for m in ("kinematic", "dynamic"):
        certs[m], _ = _time(f"certify paper defaults ({m})", lambda m=m: certify(paper_spec(m)))
    _time("certify 1000-robot chain (kinematic)", lambda: certify(chain_spec(1000, "kinematic")))
    _time("certify 1000-robot chain (dynamic)", lambda: certify(chain_spec(1000, "dynamic")))
    per = spec_from_dict({"model": "dynamic", "robots": 2, "reference": {"v0": "1", "w0": "3*sin(t)"},
                          "gains": {"c3": 12, "c4": 5, "c5": 10, "c6": 10}})
    pc, _ = _time("certify periodic w0 = 3 sin t (dynamic, route (c))", lambda: certify(per))
    _time("check (exact re-check, no solver), periodic certificate", lambda: recheck(pc))
    qp = spec_from_dict({"model": "kinematic", "robots": 2, "reference": {"v0": "1", "w0": "sin(t) + sin(sqrt(2)*t)"},
                         "gains": {"c1": 2, "c2": 5}})
    qc, _ = _time("certify quasi-periodic w0 (kinematic, route (d) pe-bound)", lambda: certify(qp))
    _time("check, pe-bound certificate", lambda: recheck(qc))
    print(f"  route (d): certified nominal rate {qc.nominal_rate:.4g} (conservative={qc.conservative}), "
          f"K: {'no useful transient bound' if qc.overshoot is None else f'{qc.overshoot:.4g}'}")
    nonpe = spec_from_dict({"model": "kinematic", "robots": 5, "reference": {"v0": "15", "w0": "0"},
                            "gains": {"c1": 2, "c2": 5}})
    nc, _ = _time("certify w0 = 0 (refused, with the necessity simulation)", lambda: certify(nonpe))
    print(f"  necessity: e_y(0) = {nc.necessity['e_y'][0]:.3g}, e_y({nc.necessity['t_end']:g}) = "
          f"{nc.necessity['e_y'][1]:.3g}")
    _time("certify paper kinematic with the mu(T) curve", lambda: certify(paper_spec("kinematic"), pe_curve=True))
    for m, c in certs.items():
        print(f"  {m}: nominal {c.nominal_rate:.5g}, heading {c.heading_rate:.5g}, closed loop "
              f"{c.closed_loop_rate:.5g}, log10 K (robot 1 .. 5) "
              + ", ".join("n/u" if r["log10_overshoot"] is None else f"{r['log10_overshoot']:.3g}" for r in c.per_robot)
              + " (n/u: no useful transient bound)")
    # Monte Carlo tightness: envelope / worst simulated error (robot 1 and robot 5)
    rng = np.random.default_rng(0)
    for m, c in certs.items():
        ns = error_size(m)
        ratios = {1: np.inf, 5: np.inf}
        for _ in range(20):
            e0 = rng.normal(size=(5, ns))
            e0 /= np.linalg.norm(e0, axis=1, keepdims=True)
            times, E = simulate_errors(paper_spec(m), e0, 6.0, dt=0.1)
            for i in ratios:
                r = c.per_robot[i - 1]
                if r["overshoot"] is None:  # no useful transient bound stated
                    continue
                env = r["overshoot"] * np.exp(-r["closed_loop_rate"] * times)
                act = np.linalg.norm(E[:, i - 1], axis=1)
                ratios[i] = min(ratios[i], float(np.min(env / np.maximum(act, 1e-300))))
        print(f"  {m}: Monte Carlo (20 runs, |e_i(0)| = 1): min envelope/actual robot 1 {ratios[1]:.3g}, "
              f"robot 5 {ratios[5]:.3g} (>= 1 means inside)")
    # robustness against simulation
    for m, c in certs.items():
        ns = error_size(m)
        ub = c.robustness["ultimate_bounds"]
        worst = np.zeros(5)
        for dist in (lambda t: np.array([0, 0.5, 0, 0, 0]),
                     lambda t: np.array([0, np.clip(rng.normal(0, 0.2), -0.5, 0.5), 0, 0, 0])):
            _, E = simulate_errors(paper_spec(m), np.zeros((5, ns)), 20.0, dt=0.05, disturbance=dist)
            worst = np.maximum(worst, np.linalg.norm(E[-100:, :, :2], axis=2).max(axis=0))
        print(f"  {m}: disturbance |delta| <= 0.5 on R2: certified ultimate bound R2 {ub['2']:.4g} m, "
              f"R3 {ub['3']:.4g} m; simulated (constant 0.5 and clipped Gaussian) R2 {worst[1]:.4g} m, "
              f"R3 {worst[2]:.4g} m, R4 {worst[3]:.2g} m")


if __name__ == "__main__":
    main()
