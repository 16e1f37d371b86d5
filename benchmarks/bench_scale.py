"""Scaling benchmark (issue 14): time and peak memory of the commands at 1000, 3000, 10 000 robots.

Run: ``python benchmarks/bench_scale.py [--sizes 1000 3000 10000] [--only prove]``.

Every measurement is a fresh process (cold caches, nothing shared between runs), so the
figures are what a user sees. For each command and size it prints the wall-clock time, the
peak resident memory of the process tree (``wait4``'s ``ru_maxrss``, which covers the
forked workers that ``prove --model all`` uses), and the growth exponent
``log(t2 / t1) / log(n2 / n1)`` between successive sizes and between the smallest and the
largest (1 = linear; a fixed start-up cost makes it smaller). ``prove`` is also measured
per model through the library (``formation_verify.proofs.prove`` on a chain), with peak
traced Python memory (``tracemalloc``).

The acceptance target of issue 14: at 10 000 robots each command under 60 s and 4 GB on the
project's 2-core machine, growth from 1000 to 10 000 at most n log n.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MODELS = ("kinematic", "dynamic")

# One entry per command: name -> function(n) giving the argv after ``python -m formation_verify``.
# The CLI runs end to end, output discarded.
CLI: dict[str, object] = {
    "prove --model all": lambda n: ["prove", "--robots", str(n), "--model", "all"],
    # CERTIFY: add here, e.g. "certify --model all": lambda n: ["certify", "--robots", str(n)]
    # SIMULATE: add here, e.g. "simulate": lambda n: ["simulate", "--robots", str(n), "--duration", "30"]
}

# Library-level measurements, per model: name -> Python source run in a fresh process with ``n`` and
# ``model`` bound; it must leave its result in ``out``.
LIBRARY: dict[str, str] = {
    "prove": ("from formation_verify.spec import chain_spec\n"
              "from formation_verify.proofs import prove\n"
              "out = prove(chain_spec(n, model))\n"),
    # CERTIFY: add here (certify(chain_spec(n, model)))
    # SIMULATE: add here
}

_CHILD = r"""
import json, resource, sys, time, tracemalloc
n, model, code = int(sys.argv[1]), sys.argv[2], sys.argv[3]
tracemalloc.start()
t0 = time.perf_counter()
scope = {"n": n, "model": model}
exec(code, scope)
dt = time.perf_counter() - t0
_, peak = tracemalloc.get_traced_memory()
print(json.dumps({"seconds": dt, "traced_peak_mb": peak / 2**20,
                  "maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def run_cli(argv: list[str]) -> tuple[float, float, int]:
    """(seconds, peak RSS of the process tree in MB, exit status) of one CLI run."""
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "formation_verify", *argv], cwd=ROOT, env=_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    dt = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    return dt, usage.ru_maxrss / 1024, proc.returncode


def run_library(code: str, n: int, model: str) -> dict:
    """Time (excluding interpreter start and imports) and peak memory of one library call."""
    res = subprocess.run([sys.executable, "-c", _CHILD, str(n), model, code], cwd=ROOT, env=_env(),
                         capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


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
    args = ap.parse_args(argv)
    sizes = sorted(args.sizes)
    print(f"{'measurement':<34s} {'robots':>7s} {'seconds':>9s} {'peak MB':>9s}")
    for name, make in CLI.items():
        if args.only and not name.startswith(args.only):
            continue
        times = []
        for n in sizes:
            dt, mb, rc = run_cli(make(n))
            times.append(dt)
            print(f"{'CLI ' + name:<34s} {n:>7d} {dt:>9.2f} {mb:>9.0f}   exit {rc}")
        if len(sizes) > 1:
            print(f"  growth exponent {_growth(sizes, times)}")
    for name, code in LIBRARY.items():
        if args.only and not name.startswith(args.only):
            continue
        for model in MODELS:
            times = []
            for n in sizes:
                r = run_library(code, n, model)
                times.append(r["seconds"])
                print(f"{name + ' (' + model + ')':<34s} {n:>7d} {r['seconds']:>9.2f} {r['maxrss_mb']:>9.0f}"
                      f"   traced peak {r['traced_peak_mb']:.0f} MB")
            if len(sizes) > 1:
                print(f"  growth exponent {_growth(sizes, times)}")


if __name__ == "__main__":
    main()
