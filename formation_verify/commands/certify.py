"""``formation-verify certify [CONFIG] [--json PATH]``: certify a gain set (or the paper's two)."""
from __future__ import annotations

import argparse
import json
import sys

from formation_verify.commands._common import add_config_arguments, specs_from_args

HELP = ("Certify exponential stability of the closed loop (PE constants, exact LMI certificates, cascade "
        "envelope, robustness); exit 0 certified, 1 not certified (with the reason), 2 bad input.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)
    parser.add_argument("--json", metavar="PATH", default=None,
                        help="write the certificate(s) as JSON to PATH ('-' for stdout)")


def run(args: argparse.Namespace) -> int:
    from formation_verify.certificate import save_certificate
    from formation_verify.certify import certify, options_from_spec, render

    specs = specs_from_args(args)
    opts = [options_from_spec(s) for s in specs]  # validate every [certify] before any work
    certs = [certify(s, o) for s, o in zip(specs, opts)]
    out = sys.stdout if args.json != "-" else sys.stderr
    for c in certs:
        out.write(render(c))
    if args.json == "-":
        data = [c.to_json() for c in certs]
        json.dump(data[0] if len(data) == 1 else data, sys.stdout, indent=1)
        sys.stdout.write("\n")
    elif args.json:
        if len(certs) == 1:
            save_certificate(certs[0], args.json)
        else:
            from pathlib import Path
            base = Path(args.json)
            for c in certs:
                save_certificate(c, base.with_name(f"{base.stem}-{c.model}{base.suffix or '.json'}"))
    return 0 if all(c.certified for c in certs) else 1
