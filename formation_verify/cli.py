"""Command-line interface: argument parsing only; each subcommand lives in ``commands/``.

Exit status: 0 done/certified, 1 refuted/inconclusive/not certified (with the reason),
2 bad input (one line on stderr, never a traceback), 3 internal error (any other exception
escaping a command: one line naming it; the global ``--debug`` flag prints the traceback),
130 interrupted (Ctrl-C), 143 terminated (SIGTERM): both unwind like an interruption, so that
temporary output folders are removed and no output is partially overwritten.
"""
from __future__ import annotations

import argparse
import importlib
import importlib.util
import signal
import sys
import traceback
from typing import Sequence

from formation_verify import __version__
from formation_verify.errors import SpecError

__all__ = ["main", "COMMANDS", "EXIT_INTERNAL", "EXIT_TERMINATED", "Terminated", "internal_error_line"]

# Subcommand modules under formation_verify/commands/, in the order --help lists them.
# Each has HELP, add_arguments(parser) and run(args) -> int; a name whose module is not
# part of this installation is left out of the parser.
COMMANDS = ("prove", "simulate", "reproduce", "codegen", "certify", "check", "sweep", "tune", "init")


class _Parser(argparse.ArgumentParser):
    """argparse with usage errors as one line and exit status 2."""

    def error(self, message: str) -> None:  # pragma: no cover - exercised through main
        where = self.prog.removeprefix("formation-verify").strip()
        raise SpecError(where, message)


def _selected_command(argv: Sequence[str]) -> str | None:
    """The subcommand named in ``argv``: its first token that is a command name.

    The top-level parser has no positional argument before the command and no option that
    takes a value, so that token is the command (a later one, e.g. a CONFIG file called
    ``prove``, is an argument of the command).
    """
    return next((a for a in argv if a in COMMANDS), None)


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The ``formation-verify`` parser; with ``argv``, only the selected command gets its arguments.

    Every command is listed (with its ``HELP``) either way; adding a command's arguments can
    load the model names (sympy), so ``formation-verify --help`` adds none and starts fast.
    """
    selected = None if argv is None else _selected_command(argv)
    parser = _Parser(prog="formation-verify",
                     description="Machine-check and certify leader-follower formation control of unicycles "
                                 "(Dasdemir & Loria, IJC 2014).")
    parser.add_argument("--version", action="version", version=f"formation-verify {__version__}")
    parser.add_argument("--debug", action="store_true",
                        help="on an internal error (exit 3), print the full traceback")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMANDS:
        if importlib.util.find_spec(f"formation_verify.commands.{name}") is None:
            continue
        module = importlib.import_module(f"formation_verify.commands.{name}")
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        # also accepted after the command; SUPPRESS keeps a --debug given before it
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
        if argv is None or name == selected:
            module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


#: Exit status of an internal error (an exception that is neither bad input nor an interruption).
EXIT_INTERNAL = 3
#: Exit status after SIGTERM (128 + 15, the shell's convention).
EXIT_TERMINATED = 128 + signal.SIGTERM


class Terminated(KeyboardInterrupt):
    """Raised in the main thread on SIGTERM, so that a `kill` (or a job scheduler's time limit) unwinds
    through the same ``finally``/``except KeyboardInterrupt`` clean-up paths as Ctrl-C."""


def _raise_terminated(signum: int, frame: object) -> None:
    raise Terminated()


def _install_sigterm_handler() -> None:
    """SIGTERM -> :class:`Terminated`; only possible from the main thread (not when embedded in a worker).

    SIGINT and SIGTERM are also unblocked in this thread: a blocked signal mask is inherited through fork
    and exec, and a run started by a parent thread that had them blocked ignored Ctrl-C and SIGTERM and ran
    to the end (exit 0; seen under pytest-xdist, where a library had left them blocked in a worker's main
    thread; tests/test_kill_safety.py reproduces it)."""
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        signal.signal(signal.SIGTERM, _raise_terminated)
    except ValueError:  # pragma: no cover - not the main thread of the main interpreter
        pass


def internal_error_line(err: BaseException) -> str:
    """The one line printed for an internal error ``err``."""
    message = " ".join(str(err).split())
    if len(message) > 300:
        message = message[:297] + "..."
    return (f"formation-verify: internal error: {type(err).__name__}: {message} "
            f"(run with --debug for the traceback; please report it)")


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    debug = "--debug" in argv
    _install_sigterm_handler()
    try:
        parser = build_parser(argv)
        args = parser.parse_args(argv)
        debug = bool(getattr(args, "debug", debug))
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
    except Terminated:
        print("formation-verify: terminated", file=sys.stderr)
        return EXIT_TERMINATED
    except KeyboardInterrupt:  # pragma: no cover
        print("formation-verify: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # anything else is a bug: one line, or the traceback with --debug
        if debug:
            traceback.print_exc()
        print(internal_error_line(err), file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
