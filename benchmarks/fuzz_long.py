"""Long run of the fuzz suite (tests/test_fuzz.py): many more examples, valid set-ups end to end.

    python benchmarks/fuzz_long.py --examples 2000          # every property, 2000 examples each
    python benchmarks/fuzz_long.py --examples 300 -k check  # only the certificate-file property

CI runs the same properties with the small ``ci`` profile.  Here the ``long`` profile is used
(no per-example deadline: each CLI run has its own 90 s limit inside the test) and
``FV_FUZZ_FULL=1`` also runs the generated set-ups that validate, through prove / certify /
simulate, so they must end with exit 0, 1 or 2 within the limit and without a traceback.
Examples are random (not derandomized); a failure prints hypothesis' minimal example.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=2000, help="examples per property (default 2000)")
    parser.add_argument("--no-full", action="store_true", help="skip the end-to-end runs of valid set-ups")
    parser.add_argument("-k", default=None, help="pytest -k expression selecting properties")
    args = parser.parse_args()
    env = dict(os.environ, FV_FUZZ_PROFILE="long", FV_FUZZ_EXAMPLES=str(args.examples),
               FV_FUZZ_FULL="0" if args.no_full else "1")
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    cmd = [sys.executable, "-m", "pytest", "-q", "-x", str(ROOT / "tests" / "test_fuzz.py"),
           "-p", "no:cacheprovider", "--durations=5"]
    if args.k:
        cmd += ["-k", args.k]
    return subprocess.call(cmd, env=env, cwd=ROOT)


if __name__ == "__main__":
    raise SystemExit(main())
