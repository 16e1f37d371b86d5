"""``formation-verify reproduce``: the paper's Figures 3-13, PE and chain figures, and a comparison."""
from __future__ import annotations

import argparse
import sys

from formation_verify.commands.simulate import atomic_output_dir

__all__ = ["HELP", "add_arguments", "run"]

HELP = ("Regenerate Figures 3-13 of the paper's Section 4 as PNG, PDF or SVG (plus the PE-necessity and chain figures) "
        "and print how each reported outcome compares with the simulation.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="figures", metavar="DIR", help="output folder (default: ./figures)")
    parser.add_argument("--force", action="store_true", help="replace an existing non-empty output folder")
    parser.add_argument("--quick", action="store_true",
                        help="shorter PE run, smaller chains (5, 20, 50 robots over 10 s), no sensitivity run")
    parser.add_argument("--format", choices=("png", "pdf", "svg"), default="png",
                        help="figure file format (default: png)")
    parser.add_argument("--no-progress", action="store_true", help="never show a progress bar")


def run(args: argparse.Namespace) -> int:
    from formation_verify.report.figures import reproduce
    with atomic_output_dir(args.out, args.force) as tmp:
        text, files = reproduce(tmp, quick=args.quick, progress=False if args.no_progress else None,
                                fmt=args.format)
    sys.stdout.write(text)
    sys.stdout.write(f"\nwrote {len(files)} files into {args.out}/\n")
    return 0
