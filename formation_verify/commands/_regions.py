"""``sweep --regions --out DIR``: region certificates over the swept gains (not a command of its own).

The hook into ``sweep`` is two calls: :func:`add_arguments` adds ``--regions`` (``sweep`` has
``--x``, ``--y``, ``--target``, ``--out DIR``, ``--workers``, ``--scheduler``), and ``sweep``'s ``run``
hands over to :func:`run` when ``--regions`` is given.  With ``--workers``/``--scheduler`` each
level of the branch and bound runs on the parallel engine (:mod:`formation_verify.parallel`).  ``check
DIR/regions.json`` re-checks the file (:func:`check_file`).
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from formation_verify.errors import SpecError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--regions", action="store_true",
                        help="certify boxes of gains (every gain in a box) at or above --target by branch and bound; "
                             "writes DIR/regions.json and DIR/regions.png (needs --out DIR and a positive --target)")


def check_out_dir(path: str | None, key: str = "--out") -> Path:
    """Validate an output folder before any computation (exit 2, one line): an existing writable folder, or a
    new one in an existing writable folder."""
    if path is None:
        raise SpecError(key, "--regions needs --out DIR")
    p = Path(path)
    if p.exists():
        if not p.is_dir():
            raise SpecError(key, f"{path} exists and is not a folder")
        if not os.access(p, os.W_OK | os.X_OK):
            raise SpecError(key, f"folder {path} is not writable")
        for name in ("regions.json", "regions.png"):
            f = p / name
            if f.is_dir() or (f.exists() and not os.access(f, os.W_OK)):
                raise SpecError(key, f"{f} is not a writable file")
        return p
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise SpecError(key, f"folder {parent} of {path} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise SpecError(key, f"folder {parent} of {path} is not writable")
    return p


def _axis(text: str, key: str) -> tuple[str, tuple]:
    """``NAME=LO:HI:N`` with exact rational LO < HI and 2 <= N <= 60 (N: points of the background grid)."""
    from formation_verify.defaults import MAX_MAGNITUDE
    from formation_verify.expr import parse_constant

    name, eq, rng = text.partition("=")
    parts = rng.split(":")
    if not eq or not name.strip() or len(parts) != 3:
        raise SpecError(key, f"expected GAIN=LO:HI:N, got {text!r}")
    try:
        lo, hi = (parse_constant(p.strip(), key=key) for p in parts[:2])
        n = int(parts[2])
    except ValueError:
        raise SpecError(key, f"expected GAIN=LO:HI:N with exact rational LO, HI and an integer N, got {text!r}") from None
    if not (lo.is_Rational and hi.is_Rational and 0 < lo < hi <= MAX_MAGNITUDE) or not 2 <= n <= 60:
        raise SpecError(key, f"expected rationals 0 < LO < HI <= {MAX_MAGNITUDE:g} and 2 <= N <= 60, got {text!r}")
    return name.strip(), (lo, hi, n)


def run(args: argparse.Namespace) -> int:
    """Certify the region above ``--target`` over ``--x`` (and ``--y``), write DIR/regions.json and the plot."""
    out = check_out_dir(args.out)
    if args.x is None:
        raise SpecError("--x", "--regions needs --x GAIN=LO:HI:N (and optionally --y)")
    if args.target is None or not args.target > 0:
        raise SpecError("--target", f"--regions needs a positive target rate, got {args.target}")
    from formation_verify.parallel import Backend

    backend = Backend(workers=args.workers, scheduler=args.scheduler)
    from formation_verify.commands._common import specs_from_args

    if args.model is None and args.config is None:
        args.model = "kinematic"
    (spec,) = specs_from_args(args, default_model="kinematic")
    axes = [_axis(args.x, "--x")] + ([_axis(args.y, "--y")] if args.y is not None else [])
    if len(axes) == 2 and axes[0][0] == axes[1][0]:
        raise SpecError("--y", "choose two different gains")
    from formation_verify.models import get_model

    gains = get_model(spec.model).gains
    for (name, _), key in zip(axes, ("--x", "--y")):
        if name not in gains:
            raise SpecError(key, f"gain {name!r} is not a gain of the {spec.model} model ({', '.join(gains)})")
    import sympy as sp

    from formation_verify.certification.regions import RegionsRefused, cover, save_regions
    from formation_verify.report.plots import plot_regions

    domain = {name: (lo, hi) for name, (lo, hi, _) in axes}
    fixed = {g: spec.gains.of(g, 1) for g in gains if g not in domain}
    try:
        rs = cover(spec.model, spec.reference.as_dict(), fixed, domain, args.target, map_=engine_map(backend))
    except RegionsRefused as err:
        sys.stdout.write(f"NOT CERTIFIED: {err}\n")
        return 1
    sweep_result, curve = _background(spec, axes, args.target, backend)
    out.mkdir(exist_ok=True)
    path = save_regions(rs, out / "regions.json")
    plot_regions(rs, out / "regions.png", sweep=sweep_result, curve=curve)
    names = " x ".join(n for n, _ in axes)
    if not rs.boxes:
        sys.stdout.write(f"NOT CERTIFIED: no box of {names} certified at rate >= {args.target:g}; wrote {path}\n")
        return 1
    sys.stdout.write(f"{len(rs.boxes)} box(es) of {names} certified at rate >= {args.target:g} (every gain of each "
                     f"box), covering {100 * rs.covered_float:.2f} % of the domain; wrote {path} and "
                     f"{out / 'regions.png'}\n")
    return 0


def engine_map(backend):
    """``map_(fn, items)`` for :func:`~formation_verify.certification.regions.cover`: the builtin map when serial,
    else the parallel engine's ``map_tasks`` with ``fn`` as the shared context."""
    if backend.serial:
        return map
    from formation_verify.certification.regions import apply_task
    from formation_verify.parallel import map_tasks

    return lambda fn, items: map_tasks(apply_task, list(items), context=fn, backend=backend)


def _background(spec, axes, target, backend):
    """The certified rate at the grid points under the boxes: the sweep's heatmap (two gains, on the same
    engine) or the rate curve (one gain)."""
    import numpy as np
    import sympy as sp

    import formation_verify.certification.sweep as sweep_mod
    from formation_verify.certification.tuning import certified_rate
    from formation_verify.models import get_model

    if len(axes) == 2:
        (xn, (xlo, xhi, xnum)), (yn, (ylo, yhi, ynum)) = axes
        x = (xn, sweep_mod.grid(xlo, xhi, xnum, "--x"))
        y = (yn, sweep_mod.grid(ylo, yhi, ynum, "--y"))
        return sweep_mod.sweep(spec, x, y, target=target, backend=backend, progress=False), None
    base = {g: spec.gains.of(g, 1) for g in get_model(spec.model).gains}
    (name, (lo, hi, n)), = axes
    xs = np.linspace(float(lo), float(hi), n)
    ys = [certified_rate(spec.model, {**base, name: sp.Rational(str(round(float(x), 6)))}, spec.reference.w0_expr)
          for x in xs]
    return None, (xs, ys)


def is_regions_file(path: str) -> bool:
    """Whether ``path`` holds a regions file (by its format tag); anything unreadable is left to ``check``."""
    import json

    from formation_verify.certification.regions import is_regions_data

    try:
        return is_regions_data(json.loads(Path(path).read_text()))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError, TypeError):
        return False


def check_file(path: str) -> int:
    """``check DIR/regions.json``: VALID (exit 0) or REJECTED with the first failure (exit 1)."""
    from formation_verify.certification.certificate import MalformedCertificate
    from formation_verify.certification.regions import load_regions, recheck_regions

    try:
        rs = load_regions(path)
    except MalformedCertificate as err:
        sys.stdout.write(f"REJECTED: {path}: {' '.join(str(err).split())}\n")
        return 1
    chk = recheck_regions(rs)
    if not chk.holds:
        sys.stdout.write(f"REJECTED: {path}: {' '.join(chk.evidence.split())}\n")
        return 1
    sys.stdout.write(f"{chk.evidence}\nVALID: {path}\n")
    return 0
