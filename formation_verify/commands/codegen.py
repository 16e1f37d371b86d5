"""``formation-verify codegen``: write the C99 export of the controllers (15), (26) and RK4 steps."""
from __future__ import annotations

import argparse
import sys

from formation_verify.commands.simulate import atomic_output_dir

__all__ = ["HELP", "add_arguments", "run"]


def _fraction(text: str):
    from fractions import Fraction

    return Fraction(text)

HELP = ("Write C99 sources and a header with the per-robot controllers (15), (26) and closed-loop RK4 steps "
        "(no CasADi needed at run time), an example main.c and a CMakeLists.txt.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", nargs="?", metavar="CONFIG",
                        help="TOML set-up file; validated (the exported functions take the gains and offsets as "
                             "arguments, so they serve any set-up); with [certify] sample_time the sampled loop is "
                             "certified first and the certified sample time and rate are written into the header "
                             "(exit 1, nothing written, if that sample time is not certified)")
    parser.add_argument("--out", default="c_export", metavar="DIR", help="output folder (default: ./c_export)")
    parser.add_argument("--prefix", default="fv", help="C identifier prefixing every symbol and file (default: fv)")
    parser.add_argument("--force", action="store_true", help="replace an existing non-empty output folder")


class _NotCertified(Exception):
    """The CONFIG's sample time is not certified: nothing is written."""


def _certified_sampling(spec, opts):
    from formation_verify.certification import certify
    from formation_verify.codegen import SampledConstants

    cert = certify(spec, opts)
    if not cert.certified or cert.sampled is None or not cert.sampled.certificates:
        raise _NotCertified(cert.reason or "the sampled loop is not certified")
    return SampledConstants.from_certificate(cert)


def run(args: argparse.Namespace) -> int:
    from formation_verify.certification import options_from_spec
    from formation_verify.codegen import _C_IDENTIFIER, export_c
    from formation_verify.errors import SpecError
    from formation_verify.spec import load_spec
    spec = opts = None
    if args.config is not None:
        spec = load_spec(args.config)
        opts = options_from_spec(spec)
    if not isinstance(args.prefix, str) or not _C_IDENTIFIER.match(args.prefix):
        raise SpecError("--prefix", f"expected a C identifier, got {args.prefix!r}")
    try:
        with atomic_output_dir(args.out, args.force) as tmp:
            sampled = _certified_sampling(spec, opts) if opts is not None and opts.sample_time is not None else None
            files = export_c(tmp, prefix=args.prefix, force=True, sampled=sampled)
    except _NotCertified as err:
        sys.stdout.write(f"NOT CERTIFIED: {err}; nothing written\n")
        return 1
    if sampled is not None:
        sys.stdout.write(f"certified: sample time {float(_fraction(sampled.sample_time)):.6g} s, sampled rate "
                         f"{sampled.rate:.6g} 1/s, max_sample_time {float(_fraction(sampled.max_sample_time)):.6g} s "
                         f"(written into {args.prefix}.h)\n")
    names = ", ".join(f.name for f in files)
    sys.stdout.write(f"wrote {args.out}/: {names}\n"
                     f"build: cmake -S {args.out} -B {args.out}/build && cmake --build {args.out}/build\n"
                     f"   or: gcc -std=c99 -O2 {args.out}/main.c {args.out}/{args.prefix}.c "
                     f"{args.out}/{args.prefix}_casadi.c -lm\n")
    return 0
