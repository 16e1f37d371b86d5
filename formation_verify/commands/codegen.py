"""``formation-verify codegen``: write the C99 export of the controllers (15), (26) and RK4 steps."""
from __future__ import annotations

import argparse
import sys

from formation_verify.commands.simulate import atomic_output_dir

__all__ = ["HELP", "add_arguments", "run"]

HELP = ("Write C99 sources and a header with the per-robot controllers (15), (26) and closed-loop RK4 steps "
        "(no CasADi needed at run time), an example main.c and a CMakeLists.txt.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", nargs="?", metavar="CONFIG",
                        help="TOML set-up file; only validated (the exported functions take the gains and "
                             "offsets as arguments, so they serve any set-up)")
    parser.add_argument("--out", default="c_export", metavar="DIR", help="output folder (default: ./c_export)")
    parser.add_argument("--prefix", default="fv", help="C identifier prefixing every symbol and file (default: fv)")
    parser.add_argument("--force", action="store_true", help="replace an existing non-empty output folder")


def run(args: argparse.Namespace) -> int:
    from formation_verify.codegen import export_c
    from formation_verify.spec import load_spec
    if args.config is not None:
        load_spec(args.config)
    with atomic_output_dir(args.out, args.force) as tmp:
        files = export_c(tmp, prefix=args.prefix, force=True)
    names = ", ".join(f.name for f in files)
    sys.stdout.write(f"wrote {args.out}/: {names}\n"
                     f"build: cmake -S {args.out} -B {args.out}/build && cmake --build {args.out}/build\n"
                     f"   or: gcc -std=c99 -O2 {args.out}/main.c {args.out}/{args.prefix}.c "
                     f"{args.out}/{args.prefix}_casadi.c -lm\n")
    return 0
