"""``formation-verify prove``: check every printed equation and proof step against the derivation."""
from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import multiprocessing as mp
import sys
from dataclasses import replace

from formation_verify.commands._common import add_config_arguments, specs_from_args

HELP = ("Check the paper's equations and proof steps (Sections 2-3, appendix) against the sympy derivation; "
        "exit 0 when every claim is decided, 1 if one is inconclusive or the set-up fails a hypothesis, "
        "2 for bad input.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)
    out = parser.add_mutually_exclusive_group()
    out.add_argument("--json", action="store_true", help="print the claims as JSON instead of a table")
    out.add_argument("--verbose", "-v", action="store_true",
                     help="print every claim in full (statement, evidence, residual, condition, correction), "
                          "nothing cut")


_FORKED_SPECS: list = []


def _prove_forked(k: int) -> list:
    from formation_verify.proofs import prove
    # the spec reaches the worker through fork; only the (picklable) claim texts come back
    return [replace(c, expressions={}) for c in prove(_FORKED_SPECS[k])]


def _prove_all(specs) -> list[list]:
    """Each model's proofs are independent: with two large set-ups, use two processes."""
    from formation_verify.proofs import prove
    if len(specs) > 1 and max(s.robots for s in specs) >= 50 and "fork" in mp.get_all_start_methods():
        _FORKED_SPECS[:] = specs
        with cf.ProcessPoolExecutor(max_workers=min(len(specs), 2), mp_context=mp.get_context("fork")) as pool:
            return list(pool.map(_prove_forked, range(len(specs))))
    return [prove(s) for s in specs]


def run(args: argparse.Namespace) -> int:
    from formation_verify.report.text import claims_json, claims_table
    specs = specs_from_args(args)
    claims = []
    seen = set()
    for found in _prove_all(specs):
        for c in found:
            if c.id not in seen:
                seen.add(c.id)
                claims.append(c)
    if args.json:
        json.dump(claims_json(claims, specs), sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        sys.stdout.write(claims_table(claims, specs, verbose=args.verbose))
    return 0 if all(c.decided for c in claims) else 1
