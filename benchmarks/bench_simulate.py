"""Benchmark: the documented simulation defaults vs a vectorized scipy ``solve_ivp`` RK45 baseline, in one process.

Run with ``python benchmarks/bench_simulate.py [--sizes 100,1000] [--repeat 5]``.  For the paper
scenario (5 robots, kinematic, triangle -> line at 70 s, 120 s) and chains of n robots (120 s)
it times, side by side in one process:

* the toolkit, exactly as the README shows it: ``fv.simulate(fv.scenarios.chain(n))`` and
  ``fv.simulate(fv.scenarios.paper("kinematic"))`` (the default of both: adaptive DOP853 in error
  coordinates, rtol 1e-8, atol 1e-10, outputs every 0.05 s), plus the paper scenario with the
  fixed-step DOP853 at 0.05 s (``method="dop853"``, the default before issue 10); the timed call
  includes reading ``traj.states`` (the quantity the baseline produces; the other arrays of a
  trajectory are built on first access).  Compilation is timed separately (cached on disk,
  paid once);
* the baseline, named: ``scipy.integrate.solve_ivp(method="RK45", rtol=1e-8, atol=1e-10)``
  with the vectorized numpy right-hand side :func:`numpy_rhs` (a hand-written copy of (1)+(15)
  for the benchmark only), on the same output grid (``t_eval``);

and states the accuracy of each as the max state error against a tight reference (``solve_ivp``
DOP853, rtol = atol = 1e-13, same numpy right-hand side, same grid).  A ratio is reported as
"matched" only when the toolkit's error does not exceed the baseline's.
"""
from __future__ import annotations

import argparse
import math
import os
import statistics
import time

import numpy as np
from scipy.integrate import solve_ivp

import formation_verify as fv
from formation_verify.defaults import GRID_TOL


def numpy_rhs(offsets: np.ndarray, c1: np.ndarray, c2: np.ndarray, v0: float, w0: float):
    """HAND-WRITTEN baseline: kinematic chain (1) + (15) as vectorized numpy, for the benchmark only.

    This is deliberately a second, hand-typed copy of the equations (the toolkit's own
    code never is): state = R0's pose then each robot's (x, y, th); robot i follows
    robot i-1; errors (13) rotated by (2); v_i = v_(i-1) + c2 e_x, w_i = w_(i-1) + c1 e_th,
    i.e. cumulative sums along the chain.
    """
    dx, dy, dth = offsets[:, 0], offsets[:, 1], offsets[:, 2]

    def rhs(t: float, z: np.ndarray) -> np.ndarray:
        X = z.reshape(-1, 3)
        x, y, th = X[:, 0], X[:, 1], X[:, 2]
        px, py, pth = x[:-1] - x[1:] - dx, y[:-1] - y[1:] - dy, th[:-1] - th[1:] - dth
        c, s = np.cos(th[1:]), np.sin(th[1:])
        ex = c * px + s * py
        v = v0 + np.cumsum(c2 * ex)
        w = w0 + np.cumsum(c1 * pth)
        out = np.empty_like(X)
        out[0] = (v0 * math.cos(th[0]), v0 * math.sin(th[0]), w0)
        out[1:, 0], out[1:, 1], out[1:, 2] = v * c, v * s, w
        return out.ravel()
    return rhs


def scipy_run(sc: fv.scenarios.Scenario, t_eval: np.ndarray, method: str, rtol: float, atol: float) -> np.ndarray:
    """Integrate a kinematic chain scenario with solve_ivp, one segment per schedule phase."""
    c1, c2 = sc.spec.gains.floats("c1"), sc.spec.gains.floats("c2")
    z = np.concatenate([sc.r0_pose, np.asarray(sc.initial_poses, float).ravel()])
    out = np.empty((z.size, t_eval.size))
    for start, end, off in sc.phases():
        last = end >= sc.duration
        mask = (t_eval >= start - GRID_TOL) & ((t_eval <= end + GRID_TOL) if last else (t_eval < end - GRID_TOL))
        sol = solve_ivp(numpy_rhs(off, c1, c2, 15.0, 3.0), (start, end), z, method=method, rtol=rtol, atol=atol,
                        t_eval=t_eval[mask], dense_output=not last)
        out[:, mask] = sol.y
        if not last:
            z = sol.sol(end)
    return out


def toolkit_states(traj) -> np.ndarray:
    """The toolkit's states in the baseline's layout (R0 then robots, (x, y, th) each), (n_state, T)."""
    return traj.states[:, :, :3].reshape(len(traj.t), -1).T


def timed(fn, repeat: int):
    times, result = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), result


def bench_case(label: str, toolkit: dict, baseline_sc: fv.scenarios.Scenario, repeat: int) -> list[dict]:
    """``toolkit``: name -> Scenario run by ``fv.simulate`` (timed with reading ``traj.states``); the
    baseline integrates ``baseline_sc`` on the same output grid; both against the tight reference."""
    sc = baseline_sc
    grid = np.arange(int(round(sc.duration / sc.output_step)) + 1) * sc.output_step
    t0 = time.perf_counter()
    ref = scipy_run(sc, grid, "DOP853", 1e-13, 1e-13)
    t_ref = time.perf_counter() - t0
    rows = []
    for name, run_sc in toolkit.items():
        t0 = time.perf_counter()
        fv.simulate(run_sc, progress=False).states  # compile (or load from the disk cache) and warm up
        t_first = time.perf_counter() - t0

        def run():
            traj = fv.simulate(run_sc, progress=False)
            traj.states  # the quantity compared with the baseline (built on first access)
            return traj
        t_base_a, base = timed(lambda: scipy_run(sc, grid, "RK45", 1e-8, 1e-10), max(1, repeat // 2))
        t_tool, traj = timed(run, repeat)
        t_base_b, _ = timed(lambda: scipy_run(sc, grid, "RK45", 1e-8, 1e-10), max(1, repeat // 2))
        t_base = statistics.median([t_base_a, t_base_b])  # before and after: load drift shows in both
        err_base = float(np.max(np.abs(base - ref)))
        err_tool = float(np.max(np.abs(toolkit_states(traj) - ref)))
        integ = traj.integrator
        what = (f"{integ['method']}, {integ.get('coordinates', 'global')} coordinates, "
                + (f"rtol {integ['rtol']:g} atol {integ['atol']:g}, largest step {integ['max_step']:g} s: "
                   f"{integ['steps']} steps, {integ['rejected_steps']} rejected, {integ['rhs_evaluations']} RHS "
                   f"evaluations" if "rtol" in integ else f"step {integ['step']:g} s"))
        matched = err_tool <= err_base
        print(f"  {label} [{name}]: toolkit ({what}) {t_tool * 1e3:9.1f} ms (first call incl. compile "
              f"{t_first:.1f} s), max state error vs reference {err_tool:.2e}")
        print(f"  {label} [{name}]: baseline scipy RK45 rtol 1e-8 atol 1e-10 (vectorized numpy RHS) "
              f"{t_base * 1e3:9.1f} ms ({t_base_a * 1e3:.1f} before, {t_base_b * 1e3:.1f} after), "
              f"max state error vs reference {err_base:.2e}   (reference DOP853 1e-13 took {t_ref:.1f} s)")
        print(f"  {label} [{name}]: ratio baseline/toolkit = {t_base / t_tool:.1f}x "
              + ("(matched: toolkit at least as accurate)" if matched else "(NOT MATCHED: toolkit less accurate)"))
        rows.append({"label": f"{label} [{name}]", "toolkit_s": t_tool, "baseline_s": t_base,
                     "ratio": t_base / t_tool, "toolkit_error": err_tool, "baseline_error": err_base,
                     "matched": matched})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="100,1000", help="chain lengths, comma-separated (default 100,1000)")
    parser.add_argument("--repeat", type=int, default=5, help="timed repetitions per case (median)")
    parser.add_argument("--no-paper", action="store_true", help="skip the paper scenario")
    args = parser.parse_args()
    print(f"load average before: {' '.join(f'{v:.2f}' for v in os.getloadavg())} on {os.cpu_count()} cores")
    results = []
    if not args.no_paper:
        print("paper scenario (5 robots, kinematic, 120 s, outputs every 0.05 s):")
        paper = fv.scenarios.paper("kinematic")
        results += bench_case("paper", {"README default": paper,
                                        "fixed step 0.05 s": paper.with_options(method="dop853", step=0.05)},
                              paper, args.repeat)
    for n in [int(v) for v in args.sizes.split(",") if v]:
        print(f"chain of {n} robots (kinematic, 120 s, outputs every 0.05 s):")
        sc = fv.scenarios.chain(n)
        results += bench_case(f"chain{n}", {"README default": sc}, sc, args.repeat)
    print(f"load average after: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    print("\nsummary (ratio = baseline time / toolkit time, same process, same output grid):")
    for r in results:
        print(f"  {r['label']:38s} toolkit {r['toolkit_s'] * 1e3:8.1f} ms  baseline {r['baseline_s'] * 1e3:8.1f} ms"
              f"  ratio {r['ratio']:6.1f}x  max state errors {r['toolkit_error']:.1e} / {r['baseline_error']:.1e}"
              f"{'' if r['matched'] else '  (NOT matched)'}")


if __name__ == "__main__":
    main()
