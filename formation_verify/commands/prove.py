"""``formation-verify prove``: check every printed equation and proof step against the derivation."""
from __future__ import annotations

import argparse
import json
import sys

from formation_verify.commands._common import add_config_arguments, specs_from_args
from formation_verify.proof import prove
from formation_verify.report import claims_json, claims_table

HELP = ("Check the paper's equations and proof steps (Sections 2-3, appendix) against the sympy derivation; "
        "exit 0 when every claim is decided, 1 if one is inconclusive or the set-up fails a hypothesis, "
        "2 for bad input.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print the claims as JSON instead of a table")


def run(args: argparse.Namespace) -> int:
    specs = specs_from_args(args)
    claims = []
    seen = set()
    for spec in specs:
        for c in prove(spec):
            if c.id not in seen:
                seen.add(c.id)
                claims.append(c)
    if args.json:
        json.dump(claims_json(claims, specs), sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        sys.stdout.write(claims_table(claims, specs))
    return 0 if all(c.decided for c in claims) else 1
