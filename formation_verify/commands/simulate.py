"""``formation-verify simulate``: integrate a scenario, write trajectories, a summary and plots.

Also holds :func:`atomic_output_dir`, used by ``reproduce`` and ``codegen``: output
goes into a temporary folder next to ``--out`` that is renamed at the end, so a
failure never leaves a half-written folder and an existing folder is replaced only
with ``--force``.
"""
from __future__ import annotations

import argparse
import contextlib
import ctypes
import math
import os
import shutil
import stat
import sys
import tempfile
from pathlib import Path
from typing import Iterator

from formation_verify.commands._common import add_backend_arguments
from formation_verify.errors import SpecError

__all__ = ["HELP", "add_arguments", "run", "atomic_output_dir", "scenario_from_args"]

HELP = ("Simulate the closed loop (default: the paper's Section 4 set-up) and write trajectories (npz), "
        "a per-robot summary (JSON, CSV) and PNG plots into --out.")


@contextlib.contextmanager
def atomic_output_dir(out: str | Path, force: bool) -> Iterator[Path]:
    """Yield a fresh temporary folder that replaces ``out`` when the block succeeds.

    The folder is ``.<name>.tmp-<random>`` next to ``out`` (hidden, never mistaken for
    output).  On any exception, KeyboardInterrupt included, it is deleted and ``out`` is
    left as it was.  On success it gets the mode a new folder would get (or the replaced
    folder's) and is renamed to ``out``; an existing ``out`` (``force``) is swapped with it
    in one atomic exchange where the system has one (Linux ``renameat2``), else renamed
    away to ``.<name>.old-<random>/`` first and deleted only after the new folder is in
    place.  So a run killed at any point (SIGKILL included) leaves ``out`` as it was or
    complete; what a SIGKILL can leave behind is a hidden ``.<name>.tmp-*`` or
    ``.<name>.old-*`` folder, safe to delete.  A symbolic link ``out`` is followed (its
    target is replaced).

    Raises
    ------
    SpecError
        ``--out`` is a file, is a non-empty folder and ``force`` is false, or its
        parent cannot be written.
    """
    shown = Path(out)
    out = Path(os.path.realpath(shown))
    if out.exists() and not out.is_dir():
        raise SpecError("--out", f"{shown} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise SpecError("--out", f"folder {shown} exists and is not empty; use --force to replace it")
    parent = out.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=parent))
    except OSError as err:
        raise SpecError("--out", f"cannot write into {parent}: {err.strerror or err}") from None
    try:
        yield tmp
        os.chmod(tmp, stat.S_IMODE(os.stat(out).st_mode) if out.is_dir() else 0o777 & ~_umask())
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if out.exists() and _exchange(tmp, out):
        shutil.rmtree(tmp, ignore_errors=True)  # now the old content
        return
    old = None
    try:
        if out.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=parent))
            os.replace(out, old / out.name)
        os.replace(tmp, out)
    except OSError as err:
        if old is not None and not out.exists():
            os.replace(old / out.name, out)
        shutil.rmtree(tmp, ignore_errors=True)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        raise SpecError("--out", f"cannot replace {shown}: {err.strerror or err}") from None
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _umask() -> int:
    """The process's umask (read by setting it and restoring it)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _exchange(a: Path, b: Path) -> bool:
    """Swap the folders ``a`` and ``b`` atomically (Linux ``renameat2(RENAME_EXCHANGE)``).

    Returns False, changing nothing, where that call does not exist or the file system does
    not support it; the caller then renames in two steps."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return False
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    renameat2.restype = ctypes.c_int
    at_fdcwd, rename_exchange = -100, 2
    return renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from formation_verify.models import model_names
    parser.add_argument("config", nargs="?", metavar="CONFIG",
                        help="TOML set-up file with optional [simulation], [schedule], [disturbance] sections "
                             "(default: the paper's Section 4 set-up)")
    parser.add_argument("--model", choices=model_names(), default=None,
                        help="model (default: the CONFIG's, or kinematic)")
    parser.add_argument("--robots", type=int, default=None, metavar="N",
                        help="a chain of N robots in a column with seeded initial poses (N = 5: the paper's set-up)")
    parser.add_argument("--duration", type=float, default=None, metavar="S", help="simulated time [s]")
    parser.add_argument("--disturbance", action="store_true",
                        help="add the paper's disturbance: Gaussian delta_v on R2's kinematics, clipped to +-0.5")
    parser.add_argument("--out", default="simulation", metavar="DIR", help="output folder (default: ./simulation)")
    parser.add_argument("--force", action="store_true", help="replace an existing non-empty output folder")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    parser.add_argument("--no-progress", "--quiet", action="store_true", help="never show a progress bar")
    parser.add_argument("--estimate-error", action="store_true",
                        help="repeat with half the step and report the integration error estimate")
    parser.add_argument("--monte-carlo", type=int, default=None, metavar="N",
                        help="run N random initial poses instead (seeded by --seed; sample k depends only on the seed "
                             "and k) and write monte_carlo.npz, .csv (one row per sample) and .json (statistics)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the Monte Carlo initial poses (default 0)")
    add_backend_arguments(parser, "Monte Carlo")
    parser.add_argument("--quantities", default=None, metavar="LIST",
                        help="comma-separated arrays to store in trajectory.npz, out of states, errors, commands, "
                             "velocities, disturbance, offsets (default: all; errors are always needed)")
    parser.add_argument("--float32", action="store_true",
                        help="store the arrays as float32 (half the size; the integration is float64 either way)")
    parser.add_argument("--memory-budget", type=float, default=None, metavar="GIB",
                        help="refuse (exit 2) a run whose output would need more than GIB GiB (default: "
                             "defaults.SIMULATION_MEMORY_BUDGET, 4 GiB), or more than the memory available now")
    parser.add_argument("--no-compress", action="store_true",
                        help="write trajectory.npz uncompressed (faster for large runs)")


def scenario_from_args(args: argparse.Namespace):
    """The scenario the arguments describe (validated; bad input raises SpecError)."""
    from formation_verify import scenarios
    from formation_verify.spec import load_spec
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise SpecError("--duration", f"expected a positive number of seconds, got {args.duration!r}")
    if args.config is not None:
        if args.robots is not None:
            raise SpecError("--robots", "give either CONFIG or --robots, not both")
        spec = load_spec(args.config)
        if args.model not in (None, spec.model):
            raise SpecError("--model", f"{args.config} is a {spec.model} set-up; its gains do not fit the "
                                       f"{args.model} model")
        sc = scenarios.scenario_from_spec(spec, name=Path(args.config).stem)
        if args.disturbance:
            sc = scenarios.with_paper_disturbance(sc, key="--disturbance")
    else:
        model = args.model or "kinematic"
        if args.robots is not None and args.robots < 1:
            raise SpecError("--robots", f"expected a positive integer, got {args.robots}")
        if args.robots in (None, 5):
            sc = scenarios.paper(model, disturbance=args.disturbance)
        else:
            sc = scenarios.chain(args.robots, model)
            if args.disturbance:
                sc = scenarios.with_paper_disturbance(sc, key="--disturbance")
    if args.duration is not None:
        switches = tuple(s for s in sc.switches if s.time < args.duration)
        sc = sc.with_options(duration=args.duration, switches=switches)
    return sc


def _quantities(args: argparse.Namespace, plot: bool) -> tuple[str, ...] | None:
    """The ``--quantities`` list, validated (errors always; the plots need states and velocities)."""
    from formation_verify.simulation.trajectory import QUANTITIES
    if args.quantities is None:
        return None
    names = tuple(q.strip() for q in args.quantities.split(",") if q.strip())
    unknown = [q for q in names if q not in QUANTITIES]
    if unknown:
        raise SpecError("--quantities", f"unknown {', '.join(unknown)}; expected names out of {', '.join(QUANTITIES)}")
    if "errors" not in names:
        raise SpecError("--quantities", "must include errors (the summary is computed from them)")
    missing = [q for q in ("states", "velocities") if q not in names]
    if plot and missing:
        raise SpecError("--quantities", f"the plots need {' and '.join(missing)}; add them or use --no-plots")
    return names


def run(args: argparse.Namespace) -> int:
    from formation_verify.defaults import PLOT_MAX_ROBOTS
    from formation_verify.report import plots
    from formation_verify.simulation import check_memory, save_npz, save_summary, simulate, summarize
    if args.monte_carlo is not None or args.workers is not None or args.scheduler is not None:
        return _run_monte_carlo(args)
    scenario = scenario_from_args(args)
    plot = not args.no_plots
    if plot and scenario.n > PLOT_MAX_ROBOTS:
        plot = False
        sys.stderr.write(f"formation-verify: note: no plots for {scenario.n} robots (more than {PLOT_MAX_ROBOTS}; "
                         f"they draw one line per robot); the data are in trajectory.npz\n")
    quantities = _quantities(args, plot)
    dtype = "float32" if args.float32 else "float64"
    if args.memory_budget is not None and not (math.isfinite(args.memory_budget) and args.memory_budget > 0):
        raise SpecError("--memory-budget", f"expected a positive number of GiB, got {args.memory_budget!r}")
    budget = None if args.memory_budget is None else args.memory_budget * 2**30
    check_memory(scenario, quantities, dtype, budget, estimate_error=args.estimate_error)  # before any work
    with atomic_output_dir(args.out, args.force) as tmp:
        traj = simulate(scenario, estimate_error=args.estimate_error, progress=False if args.no_progress else None,
                        quantities=quantities, dtype=dtype, memory_budget=budget)
        summary = summarize(traj)
        save_npz(traj, tmp / "trajectory.npz", compress=not args.no_compress)
        save_summary(summary, tmp / "summary.json", tmp / "summary.csv")
        if plot:
            plots.plot_overview(traj, tmp / "errors.png", title=scenario.name)
            split = scenario.switches[0].time if scenario.switches else None
            plots.plot_paths(traj, tmp / "paths.png", split=split)
    _print_summary(summary, args.out, plots=plot)
    return 0


def _run_monte_carlo(args: argparse.Namespace) -> int:
    """``simulate --monte-carlo N [--workers N | --scheduler ADDRESS]``."""
    import csv
    import io
    import json

    import numpy as np

    from formation_verify.files import write_text_atomic
    from formation_verify.parallel import Backend
    from formation_verify.simulation import monte_carlo
    if args.monte_carlo is None:
        raise SpecError("--workers" if args.workers is not None else "--scheduler",
                        "runs a Monte Carlo: give --monte-carlo N")
    if args.monte_carlo < 1:
        raise SpecError("--monte-carlo", f"expected a positive number of samples, got {args.monte_carlo}")
    if args.estimate_error:
        raise SpecError("--estimate-error", "not available with --monte-carlo")
    backend = Backend(workers=args.workers, scheduler=args.scheduler)
    scenario = scenario_from_args(args)
    with atomic_output_dir(args.out, args.force) as tmp:
        mc = monte_carlo(scenario, args.monte_carlo, args.seed, progress=False if args.no_progress else None,
                         backend=backend)
        np.savez_compressed(tmp / "monte_carlo.npz", t=mc.t, initial_poses=mc.initial_poses, errors=mc.errors,
                            final_states=mc.final_states, formation_time=mc.formation_time,
                            peak_errors=mc.peak_errors)
        rows = mc.rows()
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
        write_text_atomic(tmp / "monte_carlo.csv", buf.getvalue())
        summary = {**mc.summary(), "backend": backend.describe()}
        write_text_atomic(tmp / "monte_carlo.json", json.dumps(summary, indent=1) + "\n")
    ft = summary["formation_time"]
    sys.stdout.write(
        f"monte carlo {summary['scenario']}: {summary['samples']} samples (seed {args.seed}), {summary['robots']} "
        f"robots, {backend.describe()}, {mc.wall_time:.1f} s: {summary['reached']} reached the formation"
        + (f" (slowest robot: mean {ft['mean']:.2f} s, max {ft['max']:.2f} s)" if ft else "")
        + f"; peak |e_x| {summary['peak_error']['x']:.3g}, final max |e| {summary['final_error']:.3g}\n"
        f"  wrote {args.out}/monte_carlo.npz, monte_carlo.csv, monte_carlo.json\n")
    return 0


def _print_summary(summary: dict, out: str, *, plots: bool = True) -> None:
    integ = summary["integrator"]
    lines = [f"simulated {summary['scenario']['name']}: {summary['scenario']['robots']} robots, "
             f"{summary['scenario']['model']} model, {summary['scenario']['duration']:g} s "
             + (f"({integ['method']}, max step {integ['max_step']:g} s, rtol {integ['rtol']:g}, "
                f"atol {integ['atol']:g}: {integ['steps']} steps, {integ.get('interpolated_outputs', 0)} "
                f"outputs interpolated)" if "rtol" in integ else f"({integ['method']}, step {integ['step']:g} s)")]
    if "error_estimate_states" in integ:
        lines.append(f"  integration error estimate: states {integ['error_estimate_states']:.2e}, "
                     f"errors {integ['error_estimate_errors']:.2e}")
    for k, ph in enumerate(summary["phases"]):
        ft = ph["formation_time"]
        lines.append(f"  phase {k} [{ph['start']:g}, {ph['end']:g}] s: formation reached after "
                     + (f"{ft:.2f} s" if ft is not None else "- (not reached)"))
    if len(summary["robots"]) <= 10:
        lines.append("  robot  steady |e_x|    |e_y|      |e_th|     peak |v|   peak |w|")
        for r in summary["robots"]:
            ss = r["steady_state_error"][-1]
            pv = r.get("peak_velocity", {"v": math.nan, "w": math.nan})
            lines.append(f"  R{r['robot']:<5d} {ss['x']:.3e}  {ss['y']:.3e}  {ss['th']:.3e}  "
                         f"{pv['v']:8.3f}   {pv['w']:8.3f}")
    lines.append(f"  wrote {out}/trajectory.npz, summary.json, summary.csv" + (", errors.png and paths.png" if plots else ""))
    sys.stdout.write("\n".join(lines) + "\n")
