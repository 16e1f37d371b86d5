"""Benchmark: this toolkit's simulation vs a plain scipy ``solve_ivp`` baseline, in one process.

Run with ``python benchmarks/bench_simulate.py [--quick]``.  For the paper scenario
(5 robots, kinematic, triangle -> line at 70 s, 120 s) and chains of 100 and 1000
robots (120 s, :func:`formation_verify.scenarios.chain`) it times

* the toolkit: :func:`formation_verify.simulation.simulate` (compiled DOP853: fixed step
  for the paper scenario, error-controlled ``dop853-adaptive`` for the chains;
  compilation is timed separately - it is cached on disk and paid once);
* the baseline: ``scipy.integrate.solve_ivp(method="RK45", rtol=1e-8, atol=1e-10)``
  with the vectorized numpy right-hand side :func:`numpy_rhs`;

compares both with a tight reference (``solve_ivp`` DOP853, rtol = atol = 1e-13, on
the same numpy right-hand side) on the toolkit's output grid, prints the errors, and
prints the speed ratio.  The toolkit's step (paper) or tolerance (chains) is the
loosest of a few candidates whose error does not exceed the baseline's (matched accuracy).  Last, it
times a Monte Carlo of 1000 initial conditions of the paper scenario.
"""
from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np
from scipy.integrate import solve_ivp

from formation_verify import scenarios
from formation_verify.defaults import GRID_TOL
from formation_verify.simulation import monte_carlo, simulate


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


def scipy_run(sc: scenarios.Scenario, t_eval: np.ndarray, method: str, rtol: float, atol: float) -> np.ndarray:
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


def bench_case(label: str, sc: scenarios.Scenario, steps: list, output_step: float, repeat: int) -> dict:
    """``steps``: fixed steps [s], or (rtol, atol) pairs for ``sc.method == "dop853-adaptive"``
    (largest step = ``output_step``); the first candidate at least as accurate as the baseline wins."""
    grid = np.arange(int(round(sc.duration / output_step)) + 1) * output_step
    t0 = time.perf_counter()
    ref = scipy_run(sc, grid, "DOP853", 1e-13, 1e-13)
    t_ref = time.perf_counter() - t0
    t_base, base = timed(lambda: scipy_run(sc, grid, "RK45", 1e-8, 1e-10), max(1, repeat // 2))
    err_base = float(np.max(np.abs(base - ref)))
    chosen = None
    adaptive = sc.method == "dop853-adaptive"
    for h in steps:
        run_sc = (sc.with_options(step=output_step, output_step=output_step, rtol=h[0], atol=h[1]) if adaptive
                  else sc.with_options(step=h, output_step=output_step))
        t0 = time.perf_counter()
        simulate(run_sc, progress=False)  # compile (or load from the disk cache) and warm up
        t_first = time.perf_counter() - t0
        t_tool, traj = timed(lambda: simulate(run_sc, progress=False), repeat)
        err_tool = float(np.max(np.abs(toolkit_states(traj) - ref)))
        what = (f"adaptive rtol {h[0]:g} atol {h[1]:g} ({traj.integrator['steps']} steps, "
                f"{traj.integrator['rejected_steps']} rejected, {traj.integrator['rhs_evaluations']} RHS evaluations, "
                f"{traj.integrator['interpolated_outputs']} outputs interpolated)" if adaptive else f"step {h:g} s")
        print(f"  {label}: toolkit {what}: {t_tool * 1e3:9.1f} ms (first call incl. compile "
              f"{t_first:.1f} s), max state error {err_tool:.2e}")
        h = f"rtol {h[0]:g}" if adaptive else f"{h:g}"
        chosen = (h, t_tool, err_tool)
        if err_tool <= err_base:
            break
    h, t_tool, err_tool = chosen
    matched = err_tool <= err_base
    print(f"  {label}: baseline RK45 {t_base * 1e3:9.1f} ms, max state error {err_base:.2e} "
          f"(reference DOP853 1e-13 took {t_ref:.1f} s)")
    print(f"  {label}: ratio baseline/toolkit = {t_base / t_tool:.1f}x at step {h} "
          + ("(toolkit at least as accurate)" if matched else "(ACCURACY NOT MATCHED: toolkit less accurate)"))
    return {"label": label, "toolkit_s": t_tool, "baseline_s": t_base, "ratio": t_base / t_tool,
            "toolkit_error": err_tool, "baseline_error": err_base, "step": h, "matched": matched}


#: Candidate (rtol, atol) of the chains, loosest first; the first whose error does not exceed the
#: baseline's is reported.  With dense output the steps are no longer cut at the output times, so
#: a given tolerance gives larger steps and a larger global error than before: the ladder has
#: intermediate rungs (5e-8, 3e-8) between the decades.
CHAIN_TOLERANCES = [(1e-7, 1e-9), (5e-8, 5e-10), (3e-8, 3e-10), (1e-8, 1e-10), (1e-9, 1e-11)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="skip the 1000-robot chain, 200 Monte Carlo samples")
    args = parser.parse_args()
    results = []
    print("paper scenario (5 robots, kinematic, 120 s):")
    results.append(bench_case("paper", scenarios.paper("kinematic"), [0.1, 0.05, 0.025], 0.1, 7))
    sizes = (100,) if args.quick else (100, 1000)
    for n in sizes:
        print(f"chain of {n} robots (kinematic, 120 s):")
        results.append(bench_case(f"chain{n}", scenarios.chain(n), CHAIN_TOLERANCES, 0.5, 5))
    samples = 200 if args.quick else 1000
    sc = scenarios.paper("kinematic")
    monte_carlo(sc, 4, 1, progress=False)  # compile
    t0 = time.perf_counter()
    mc = monte_carlo(sc, samples, 0, threads=2, progress=False)
    t_mc = time.perf_counter() - t0
    reached = np.isfinite(mc.formation_time).all(axis=1).mean()
    print(f"Monte Carlo: {samples} initial conditions of the paper scenario in {t_mc:.1f} s "
          f"(2 threads; triangle reached by {100 * reached:.0f}% of the samples)")
    print("\nsummary:")
    for r in results:
        print(f"  {r['label']:9s} toolkit {r['toolkit_s'] * 1e3:9.1f} ms  baseline {r['baseline_s'] * 1e3:9.1f} ms"
              f"  ratio {r['ratio']:6.1f}x  errors {r['toolkit_error']:.1e} / {r['baseline_error']:.1e}"
              f"  step {r['step']}{'' if r['matched'] else '  (not matched)'}")
    print(f"  monte carlo {samples}: {t_mc:.1f} s")


if __name__ == "__main__":
    main()
