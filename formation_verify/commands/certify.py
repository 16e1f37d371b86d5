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
    parser.add_argument("--necessity", action=argparse.BooleanOptionalAction, default=None,
                        help="simulate the paper's 'only if' (robot 1 from e_y = 1) and report it; default: only "
                             "when refusing because the reference is not PE")
    parser.add_argument("--pe-curve", metavar="PNG", default=None,
                        help="write the mu(T) curve of the reference as a PNG (and its data into the JSON)")


def run(args: argparse.Namespace) -> int:
    from formation_verify.certification import certify, options_from_spec, render, save_certificate

    specs = specs_from_args(args)
    opts = [options_from_spec(s) for s in specs]  # validate every [certify] before any work
    certs = [certify(s, o, necessity=args.necessity, pe_curve=args.pe_curve is not None)
             for s, o in zip(specs, opts)]
    if args.pe_curve:
        from pathlib import Path

        from formation_verify.report.plots import plot_mu_curve
        base = Path(args.pe_curve)
        for c in certs:
            if not c.pe.get("curve"):
                sys.stderr.write(f"--pe-curve: {c.pe.get('curve_note')}\n")
                continue
            png = base if len(certs) == 1 else base.with_name(f"{base.stem}-{c.model}{base.suffix or '.png'}")
            plot_mu_curve(c.pe["curve"], png, title=f"mu(T), w0 = {c.reference['w0']}")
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
