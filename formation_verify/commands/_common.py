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

__all__ = ["add_config_arguments", "add_backend_arguments", "specs_from_args", "check_output_path"]


def add_config_arguments(parser: argparse.ArgumentParser, *, allow_all: bool = True, many: bool = False) -> None:
    """CONFIG (several with ``many``), ``--model`` (the registered models, plus ``all`` if ``allow_all``) and
    ``--robots N``."""
    from formation_verify.models import model_names
    parser.add_argument("config", nargs="*" if many else "?", metavar="CONFIG",
                        help=f"TOML set-up file{'(s)' if many else ''} (default: the paper's Section 4 set-up)")
    choices = model_names() + (("all",) if allow_all else ())
    parser.add_argument("--model", choices=choices, default=None,
                        help="which model; default: the CONFIG's, or " + ("all" if allow_all else "kinematic")
                             + " for the paper's set-up")
    parser.add_argument("--robots", type=int, default=None, metavar="N",
                        help="use a chain of N robots with zero offsets and the paper's gains (no CONFIG)")


def specs_from_args(args: argparse.Namespace, *, default_model: str = "all") -> list[Spec]:
    """The set-ups a command runs on: the CONFIG's (each CONFIG's, in order), or the paper's / a chain, per model."""
    from formation_verify.models import model_names
    from formation_verify.spec import chain_spec, load_spec, paper_spec
    configs = args.config if isinstance(args.config, list) else ([] if args.config is None else [args.config])
    if configs:
        if args.robots is not None:
            raise SpecError("--robots", "give either CONFIG or --robots, not both (set robots in the CONFIG)")
        specs = []
        for path in configs:  # every file read and validated before any work
            spec = load_spec(path)
            if args.model not in (None, "all", spec.model):
                raise SpecError("--model", f"{path} is a {spec.model} set-up; its gains do not fit the "
                                           f"{args.model} model")
            specs.append(spec)
        return specs
    if args.robots is not None and args.robots < 1:
        raise SpecError("--robots", f"expected a positive integer, got {args.robots}")
    model = args.model or default_model
    models: Sequence[str] = model_names() if model == "all" else (model,)
    if args.robots is None:
        return [paper_spec(m) for m in models]
    return [chain_spec(args.robots, m) for m in models]


def add_backend_arguments(parser: argparse.ArgumentParser, what: str) -> None:
    """``--workers N`` and ``--scheduler ADDRESS`` (:class:`~formation_verify.parallel.Backend`): ``what`` runs
    on a local Dask cluster or on a running scheduler."""
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help=f"{what} on a local Dask cluster of N worker processes (the serial numbers)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help=f"{what} on the running Dask scheduler at ADDRESS (tcp://HOST:PORT)")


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
