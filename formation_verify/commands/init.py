"""``formation-verify init [PATH]``: write a commented template set-up file (the paper's Section 4)."""
from __future__ import annotations

import argparse
import sys
from importlib import resources
from pathlib import Path

from formation_verify.errors import SpecError
from formation_verify.files import write_text_atomic

__all__ = ["HELP", "TEMPLATE", "add_arguments", "run", "template_text"]

HELP = ("Write a commented template config (the paper's Section 4 set-up, every section documented) that every "
        "command reads; refuses to overwrite an existing file without --force.")

#: The template shipped in formation_verify/templates/.
TEMPLATE = "formation.toml"


def template_text() -> str:
    """The shipped template config, as text."""
    return resources.files("formation_verify").joinpath("templates", TEMPLATE).read_text(encoding="utf-8")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", nargs="?", default="formation.toml", metavar="PATH",
                        help="file to write (default: ./formation.toml)")
    parser.add_argument("--force", action="store_true", help="replace an existing file")


def run(args: argparse.Namespace) -> int:
    path = Path(args.path)
    if path.is_dir():
        raise SpecError("PATH", f"{path} is a folder; give a file name such as {path / TEMPLATE}")
    if path.exists() and not args.force:
        raise SpecError("PATH", f"{path} exists; use --force to replace it")
    parent = path.resolve().parent
    if not parent.is_dir():
        raise SpecError("PATH", f"folder {parent} does not exist")
    text = template_text()
    try:  # write next to the target and rename: never a half-written file
        write_text_atomic(path, text)
    except OSError as err:
        raise SpecError("PATH", f"cannot write {path}: {err.strerror or err}") from None
    sys.stdout.write(f"wrote {path}: the paper's Section 4 set-up, every section commented; try\n"
                     f"    formation-verify certify {path}\n")
    return 0
