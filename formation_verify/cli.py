"""Command-line interface: argument parsing only; each subcommand lives in ``commands/``.

Exit status: 0 done/certified, 1 refuted/inconclusive/not certified (with the reason),
2 bad input (one line on stderr, never a traceback).
"""
from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from typing import Sequence

from formation_verify import __version__
from formation_verify.errors import SpecError

__all__ = ["main", "COMMANDS"]

# Subcommand modules under formation_verify/commands/, in the order --help lists them.
# Each has HELP, add_arguments(parser) and run(args) -> int; a name whose module is not
# part of this installation is left out of the parser.
COMMANDS = ("prove", "simulate", "reproduce", "codegen", "certify", "check", "sweep")


class _Parser(argparse.ArgumentParser):
    """argparse with usage errors as one line and exit status 2."""

    def error(self, message: str) -> None:  # pragma: no cover - exercised through main
        where = self.prog.removeprefix("formation-verify").strip()
        raise SpecError(where, message)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="formation-verify",
                     description="Machine-check and certify leader-follower formation control of unicycles "
                                 "(Dasdemir & Loria, IJC 2014).")
    parser.add_argument("--version", action="version", version=f"formation-verify {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMANDS:
        if importlib.util.find_spec(f"formation_verify.commands.{name}") is None:
            continue
        module = importlib.import_module(f"formation_verify.commands.{name}")
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if not getattr(args, "command", None):
            parser.print_help()
            return 2
        return int(args._run(args))
    except SpecError as err:
        print(f"formation-verify: error: {err}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into e.g. `head`
        sys.stderr.close()
        return 1
    except KeyboardInterrupt:  # pragma: no cover
        print("formation-verify: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
