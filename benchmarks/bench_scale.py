"""Scaling benchmark (issue 14): time and peak memory of the commands at 1000, 3000, 10 000 robots.

Run: ``python benchmarks/bench_scale.py [--sizes 1000 3000 10000] [--only prove]``.

Every measurement is a fresh process (cold caches, nothing shared between runs), so the
figures are what a user sees. For each command and size it prints the wall-clock time, the
peak resident memory of the process tree (``wait4``'s ``ru_maxrss``, which covers the
forked workers that ``prove --model all`` uses), and the growth exponent
``log(t2 / t1) / log(n2 / n1)`` of CPU time between successive sizes and between the smallest and the
largest (1 = linear; a fixed start-up cost makes it smaller). ``prove`` is also measured
per model through the library (``formation_verify.proofs.prove`` on a chain), with peak
peak resident memory (and, with ``--tracemalloc``, the peak of traced Python allocations).

``certify`` runs both models (its default) and writes the certificate file, whose size is
printed; ``check`` then re-checks that file (a fresh ``certify`` run prepares it, untimed, if
``certify`` was skipped with ``--only``).  ``simulate`` is measured through its CLI only (the
``--robots N`` column layout lives in the command), writing into a temporary folder.

The acceptance target of issue 14: at 10 000 robots each command under 60 s and 4 GB on the
project's 2-core machine, growth from 1000 to 10 000 at most n log n.  The machine's load
average is printed with every row: wall-clock times on a shared machine are not comparable
across loads, CPU times (and their exponents) mostly are.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MODELS = ("kinematic", "dynamic")


def _cert_file(n: int, tmp: Path) -> Path:
    return tmp / f"certificate-{n}.json"


def _certify_argv(n: int, tmp: Path) -> list[str]:
    return ["certify", "--robots", str(n), "--json", str(_cert_file(n, tmp))]


# One entry per command: name -> function(n, tmp) giving the argv after ``python -m formation_verify``
# (tmp: a temporary folder of this run).  The CLI runs end to end, output discarded.
CLI: dict[str, object] = {
    "prove --model all": lambda n, tmp: ["prove", "--robots", str(n), "--model", "all"],
    "certify (both models)": _certify_argv,
    "check (certify's file)": lambda n, tmp: ["check", str(_cert_file(n, tmp))],
    "simulate --duration 30": lambda n, tmp: ["simulate", "--robots", str(n), "--duration", "30",
                                              "--out", str(tmp / f"simulation-{n}"), "--force"],
}
#: name -> function(n, tmp): an untimed run that must exist before the entry (when its output is missing).
PREPARE: dict[str, object] = {
    "check (certify's file)": lambda n, tmp: None if _cert_file(n, tmp).exists() else _certify_argv(n, tmp),
}
#: name -> function(n, tmp): a file whose size is printed after the entry ran.
OUTPUT: dict[str, object] = {
    "certify (both models)": _cert_file,
}

# Library-level measurements, per model: name -> Python source run in a fresh process with ``n`` and
# ``model`` bound; it must leave its result in ``out``.
LIBRARY: dict[str, str] = {
    "prove": ("from formation_verify.spec import chain_spec\n"
              "from formation_verify.proofs import prove\n"
              "out = prove(chain_spec(n, model))\n"),
    "certify": ("from formation_verify.spec import chain_spec\n"
                "from formation_verify.certification import certify\n"
                "out = certify(chain_spec(n, model))\n"
                "assert out.certified, out.reason\n"),
    # simulate: measured through its CLI above (the --robots N column layout is the command's)
}

_CHILD = r"""
import json, resource, sys, time, tracemalloc
n, model, code, traced = int(sys.argv[1]), sys.argv[2], sys.argv[3], sys.argv[4] == "1"
if traced:
    tracemalloc.start()
t0, c0 = time.perf_counter(), time.process_time()
scope = {"n": n, "model": model}
exec(code, scope)
dt, cpu = time.perf_counter() - t0, time.process_time() - c0
peak = tracemalloc.get_traced_memory()[1] / 2**20 if traced else None
print(json.dumps({"seconds": dt, "cpu_seconds": cpu, "traced_peak_mb": peak,
                  "maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def run_cli(argv: list[str]) -> tuple[float, float, float, int]:
    """(wall seconds, CPU seconds and peak RSS in MB of the process tree, exit status) of one CLI run."""
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "formation_verify", *argv], cwd=ROOT, env=_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    dt = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    return dt, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024, proc.returncode


def run_library(code: str, n: int, model: str, traced: bool = False) -> dict:
    """Time (excluding interpreter start) and peak memory of one library call; ``traced``:
    also the peak of traced Python allocations (tracemalloc, which slows sympy several-fold)."""
    res = subprocess.run([sys.executable, "-c", _CHILD, str(n), model, code, "1" if traced else "0"],
                         cwd=ROOT, env=_env(),
                         capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def load_average() -> str:
    """The 1-minute load average (what else ran on the shared cores), or '?' where unavailable."""
    try:
        return f"{os.getloadavg()[0]:.1f}"
    except (OSError, AttributeError):
        return "?"


def exponent(n1: int, t1: float, n2: int, t2: float) -> float:
    return math.log(t2 / t1) / math.log(n2 / n1)


def _growth(sizes, times) -> str:
    parts = [f"{sizes[k]}->{sizes[k + 1]}: {exponent(sizes[k], times[k], sizes[k + 1], times[k + 1]):.2f}"
             for k in range(len(sizes) - 1)]
    if len(sizes) > 2:
        parts.append(f"{sizes[0]}->{sizes[-1]}: {exponent(sizes[0], times[0], sizes[-1], times[-1]):.2f}")
    return ", ".join(parts)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 3000, 10000])
    ap.add_argument("--only", default=None, help="run only the entries whose name starts with this")
    ap.add_argument("--baseline", type=int, default=10,
                    help="library runs: also time this small size; the growth of t(n) - t(baseline), the "
                         "part that depends on n, is printed too (0: off)")
    ap.add_argument("--repeat", type=int, default=1, help="library runs: keep the fastest of this many runs")
    ap.add_argument("--tracemalloc", action="store_true",
                    help="library runs also report tracemalloc's peak (their times are then not comparable)")
    args = ap.parse_args(argv)
    sizes = sorted(args.sizes)
    print(f"{'measurement':<34s} {'robots':>7s} {'seconds':>9s} {'CPU s':>9s} {'peak MB':>9s}")
    print("(growth exponents are of CPU time, which a loaded machine disturbs less than wall time; "
          "load = 1-minute load average before the run, on the machine's "
          f"{os.cpu_count()} cores)")
    with tempfile.TemporaryDirectory(prefix="bench-scale-") as tmpdir:
        _run_cli_entries(args, sizes, Path(tmpdir))
    for name, code in LIBRARY.items():
        if args.only and not name.startswith(args.only):
            continue
        for model in MODELS:
            def best(n):
                runs = [run_library(code, n, model, args.tracemalloc) for _ in range(max(1, args.repeat))]
                return min(runs, key=lambda r: r["cpu_seconds"])
            b = best(args.baseline) if args.baseline else None
            base = b["cpu_seconds"] if b else None
            if b:
                print(f"{name + ' (' + model + ')':<34s} {args.baseline:>7d} {b['seconds']:>9.2f} {base:>9.2f}"
                      f" {b['maxrss_mb']:>9.0f}   (baseline)")
            times = []
            for n in sizes:
                load = load_average()
                r = best(n)
                times.append(r["cpu_seconds"])
                traced = "" if r["traced_peak_mb"] is None else f"   traced peak {r['traced_peak_mb']:.0f} MB"
                print(f"{name + ' (' + model + ')':<34s} {n:>7d} {r['seconds']:>9.2f} {r['cpu_seconds']:>9.2f}"
                      f" {r['maxrss_mb']:>9.0f}   load {load}{traced}", flush=True)
            if len(sizes) > 1:
                print(f"  growth exponent {_growth(sizes, times)}")
                marginal = [t - base for t in times] if base is not None else []
                if marginal and min(marginal) > 0:
                    print(f"  growth exponent of t(n) - t({args.baseline}) {_growth(sizes, marginal)}")


def _run_cli_entries(args, sizes: list[int], tmp: Path) -> None:
    for name, make in CLI.items():
        if args.only and not name.startswith(args.only):
            continue
        times = []
        for n in sizes:
            prepare = PREPARE.get(name, lambda n, tmp: None)(n, tmp)
            if prepare is not None:
                run_cli(prepare)
            load = load_average()
            dt, cpu, mb, rc = run_cli(make(n, tmp))
            times.append(cpu)
            extra = ""
            if name in OUTPUT and OUTPUT[name](n, tmp).exists():
                extra = f"   file {OUTPUT[name](n, tmp).stat().st_size / 2**20:.1f} MB"
            print(f"{'CLI ' + name:<34s} {n:>7d} {dt:>9.2f} {cpu:>9.2f} {mb:>9.0f}   exit {rc}   load {load}{extra}",
                  flush=True)
        if len(sizes) > 1:
            print(f"  growth exponent {_growth(sizes, times)}", flush=True)


if __name__ == "__main__":
    main()
