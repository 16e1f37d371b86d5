"""Benchmark: sweep and Monte Carlo serial vs on a local Dask cluster, side by side in one run.

Run with ``python benchmarks/bench_sweep.py [--quick] [--size N] [--samples M] [--workers W]``.

1. ``sweep``: the certified rate of the paper's set-up over a ``size x size`` grid (default
   40 x 40 = 1600 certifications) of (c1, c2) (kinematic: 2 x 40 distinct LMIs, cheap points) and
   of (c3, c4) (dynamic: one LMI per point), serially in this process and on
   ``workers`` local worker processes (:class:`formation_verify.parallel.Backend`).  The
   distributed time includes starting the cluster (the worker processes import the package and
   derive the subsystems once each): it is what a user waits for.  Matched accuracy means
   identical results: the script fails unless both grids are equal point for point.
   Target: distributed >= 1.7x serial on 2 workers.
2. ``simulate --monte-carlo``: ``samples`` (default 10 000) random initial conditions of the
   paper's kinematic scenario (120 s, recorded every 5 s), serially with 1 and 2 threads and on
   ``workers`` local workers, again checked equal.

``--samples 0`` skips the Monte Carlo, ``--size 0`` the sweeps.  ``--quick`` runs a 6 x 6 grid and 200 samples (to show that it works; the figures quoted in
the README are from the full size on an idle machine).
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from formation_verify import scenarios
from formation_verify.certification.sweep import grid, sweep
from formation_verify.parallel import Backend
from formation_verify.simulation import monte_carlo
from formation_verify.spec import paper_spec


#: The swept gains per model: kinematic (c1, c2): the nominal subsystem (20) depends on c2 and the
#: heading (17b) on c1 only, so a grid of N x N points has only 2N distinct LMI problems and the points
#: are cheap; dynamic (c3, c4): the nominal subsystem (32) depends on both, one LMI per point.
AXES = {"kinematic": (("c1", "0.5", "6"), ("c2", "0.5", "12")), "dynamic": (("c3", "2", "30"), ("c4", "1", "12"))}


def bench_sweep(model: str, size: int, workers: int) -> dict:
    spec = paper_spec(model)
    axes = tuple((name, grid(lo, hi, size, key)) for (name, lo, hi), key in zip(AXES[model], ("--x", "--y")))
    t0 = time.perf_counter()
    serial = sweep(spec, *axes, target=1.0, progress=False)
    t_serial = time.perf_counter() - t0
    t0 = time.perf_counter()
    dist = sweep(spec, *axes, target=1.0, backend=Backend(workers=workers), progress=False)
    t_dist = time.perf_counter() - t0
    if dist.points != serial.points:
        raise SystemExit("FAIL: the distributed sweep differs from the serial one")
    return {"points": serial.size, "serial": t_serial, "dist": t_dist, "best": serial.best,
            "region": serial.count_at_least(1.0)}


def bench_monte_carlo(samples: int, workers: int) -> dict:
    sc = scenarios.paper("kinematic")
    record = 5.0
    monte_carlo(sc, 2, 0, record_step=record, progress=False)  # compile (cached on disk) before timing
    times, results = {}, {}
    for label, kw in (("serial, 1 thread", dict(threads=1)), ("serial, 2 threads", dict(threads=2)),
                      (f"{workers} local workers", dict(backend=Backend(workers=workers)))):
        t0 = time.perf_counter()
        results[label] = monte_carlo(sc, samples, 0, record_step=record, progress=False, **kw)
        times[label] = time.perf_counter() - t0
    first = next(iter(results.values()))
    for label, r in results.items():
        if not (np.array_equal(r.errors, first.errors) and np.array_equal(r.final_states, first.final_states)):
            raise SystemExit(f"FAIL: Monte Carlo '{label}' differs from the serial run")
    return {"times": times, "reached": int(first.reached.sum()), "samples": samples}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="6 x 6 grid, 200 samples")
    ap.add_argument("--size", type=int, default=None, help="grid points per axis (default 40; 0: no sweep)")
    ap.add_argument("--samples", type=int, default=None, help="Monte Carlo samples (default 10000)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--models", nargs="+", default=["kinematic", "dynamic"], choices=sorted(AXES),
                    help="set-ups swept (default both)")
    args = ap.parse_args()
    size = args.size if args.size is not None else (6 if args.quick else 40)
    samples = args.samples if args.samples is not None else (200 if args.quick else 10_000)
    for model in args.models if size else ():
        s = bench_sweep(model, size, args.workers)
        (xn, _, _), (yn, _, _) = AXES[model]
        print(f"sweep {size} x {size} = {s['points']} certifications of the paper's {model} set-up ({xn}, {yn}):")
        print(f"  serial (this process)            {s['serial']:8.1f} s")
        print(f"  {args.workers} local workers (incl. start-up) {s['dist']:8.1f} s   ratio "
              f"{s['serial'] / s['dist']:.2f}x (target >= 1.7x)")
        print(f"  identical grids; best rate {s['best'][2]:.6g} at {xn} = {s['best'][0]:.4g}, {yn} = "
              f"{s['best'][1]:.4g}; {s['region']} points >= 1")
    if args.samples == 0:
        return
    m = bench_monte_carlo(samples, args.workers)
    print(f"monte carlo of {m['samples']} initial conditions, paper kinematic scenario (120 s):")
    base = m["times"]["serial, 1 thread"]
    for label, t in m["times"].items():
        print(f"  {label:32s} {t:8.1f} s   {base / t:.2f}x vs 1 thread")
    print(f"  identical results; {m['reached']} of {m['samples']} reached the formation")


if __name__ == "__main__":
    main()
