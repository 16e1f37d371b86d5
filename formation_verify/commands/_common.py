"""Argument helpers shared by the subcommands.

:mod:`formation_verify.spec` and the model registry (and with them sympy) are imported by
the functions, not by this module: every command imports it at start-up, and
``formation-verify --help`` needs neither.
"""
from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, Sequence

from formation_verify.errors import SpecError

if TYPE_CHECKING:
    from formation_verify.spec import Spec

__all__ = ["add_config_arguments", "specs_from_args", "check_output_path"]


def add_config_arguments(parser: argparse.ArgumentParser, *, allow_all: bool = True) -> None:
    """CONFIG, ``--model`` (the registered models, plus ``all`` if ``allow_all``) and ``--robots N``."""
    from formation_verify.models import model_names
    parser.add_argument("config", nargs="?", metavar="CONFIG",
                        help="TOML set-up file (default: the paper's Section 4 set-up)")
    choices = model_names() + (("all",) if allow_all else ())
    parser.add_argument("--model", choices=choices, default=None,
                        help="which model; default: the CONFIG's, or " + ("all" if allow_all else "kinematic")
                             + " for the paper's set-up")
    parser.add_argument("--robots", type=int, default=None, metavar="N",
                        help="use a chain of N robots with zero offsets and the paper's gains (no CONFIG)")


def specs_from_args(args: argparse.Namespace, *, default_model: str = "all") -> list[Spec]:
    """The set-ups a command runs on: the CONFIG's, or the paper's / a chain, per model."""
    from formation_verify.models import model_names
    from formation_verify.spec import chain_spec, load_spec, paper_spec
    if args.config is not None:
        if args.robots is not None:
            raise SpecError("--robots", "give either CONFIG or --robots, not both (set robots in the CONFIG)")
        spec = load_spec(args.config)
        if args.model not in (None, "all", spec.model):
            raise SpecError("--model", f"{args.config} is a {spec.model} set-up; its gains do not fit the "
                                       f"{args.model} model")
        return [spec]
    if args.robots is not None and args.robots < 1:
        raise SpecError("--robots", f"expected a positive integer, got {args.robots}")
    model = args.model or default_model
    models: Sequence[str] = model_names() if model == "all" else (model,)
    if args.robots is None:
        return [paper_spec(m) for m in models]
    return [chain_spec(args.robots, m) for m in models]


def check_output_path(path: str | None, key: str) -> None:
    """Validate an output path before any computation: ``SpecError(key, ...)`` (exit 2, one line) if its
    folder is missing or not writable, or the path is a folder or an unwritable file.  ``None`` and
    ``"-"`` (stdout) pass."""
    import os
    from pathlib import Path

    if path is None or path == "-":
        return
    p = Path(path)
    folder = p.parent if str(p.parent) else Path(".")
    if p.is_dir():
        raise SpecError(key, f"{path} is a folder, expected a file path")
    if not folder.is_dir():
        raise SpecError(key, f"folder {folder} of {path} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise SpecError(key, f"folder {folder} of {path} is not writable")
    if p.exists() and not os.access(p, os.W_OK):
        raise SpecError(key, f"{path} exists and is not writable")
