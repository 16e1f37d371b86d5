"""``formation-verify certify [CONFIG] [--json PATH]``: certify a gain set (or the paper's two)."""
from __future__ import annotations

import argparse
import json
import sys

from formation_verify.commands._common import add_config_arguments, check_output_path, specs_from_args

HELP = ("Certify exponential stability of the closed loop (PE constants, exact LMI certificates, cascade "
        "envelope, robustness); exit 0 certified, 1 not certified (with the reason), 2 bad input.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)
    parser.add_argument("--json", metavar="PATH", default=None,
                        help="write the certificate as JSON to PATH ('-' for stdout); with several models, one "
                             "file holding all of them (`check PATH` checks each)")
    parser.add_argument("--necessity", action=argparse.BooleanOptionalAction, default=None,
                        help="simulate the paper's 'only if' (robot 1 from e_y = 1) and report it; default: only "
                             "when refusing because the reference is not PE")
    parser.add_argument("--pe-curve", metavar="PNG", default=None,
                        help="write the mu(T) curve of the reference as a PNG (and its data into the JSON); with "
                             "several models PNG-<model>.png")


def _curve_paths(base: str, models: list[str]) -> list[str]:
    from pathlib import Path

    if len(models) == 1:
        return [base]
    b = Path(base)
    return [str(b.with_name(f"{b.stem}-{m}{b.suffix or '.png'}")) for m in models]


def run(args: argparse.Namespace) -> int:
    from formation_verify.certification import certify, options_from_spec, render, save_certificates

    # every output path first: nothing is computed for an unwritable destination
    check_output_path(args.json, "--json")
    specs = specs_from_args(args)
    pngs = _curve_paths(args.pe_curve, [s.model for s in specs]) if args.pe_curve else []
    for png in pngs:
        check_output_path(png, "--pe-curve")
    opts = [options_from_spec(s) for s in specs]  # validate every [certify] before any work
    certs = [certify(s, o, necessity=args.necessity, pe_curve=args.pe_curve is not None)
             for s, o in zip(specs, opts)]
    out = sys.stdout if args.json != "-" else sys.stderr
    for c in certs:
        out.write(render(c))
    if pngs:
        from formation_verify.report.plots import plot_mu_curve
        for c, png in zip(certs, pngs):
            if not c.pe.get("curve"):
                sys.stderr.write(f"--pe-curve: {c.pe.get('curve_note')}\n")
                continue
            plot_mu_curve(c.pe["curve"], png, title=f"mu(T), w0 = {c.reference['w0']}")
            out.write(f"wrote {png}: mu(T) curve of the {c.model} set-up\n")
    if args.json == "-":
        data = [c.to_json() for c in certs]
        json.dump(data[0] if len(data) == 1 else {"format": _set_format(), "certificates": data}, sys.stdout,
                  indent=1)
        sys.stdout.write("\n")
    elif args.json:
        path = save_certificates(certs, args.json)
        what = " and ".join(f"{c.model} ({'certified' if c.certified else 'NOT certified'})" for c in certs)
        out.write(f"wrote {path}: {len(certs)} certificate(s): {what}\n")
    return 0 if all(c.certified for c in certs) else 1


def _set_format() -> str:
    from formation_verify.certification.certificate import SET_FORMAT

    return SET_FORMAT
