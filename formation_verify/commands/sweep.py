"""``formation-verify sweep [CONFIG]``: the certified rate over a grid of gains or reference parameters.

Axes: ``--x NAME=LO:HI:N`` and ``--y NAME=LO:HI:N`` where NAME is a gain of every robot
(``c2``), a gain of one robot (``R3.c2``) or a parameter of a reference template
(``--w0 'a*sin(t)' --x a=0.5:3:20``).  Output: a PNG heatmap (``--png``), or with ``--out DIR``
the heatmap and the data (``sweep.csv``, ``sweep.json``) in one folder.  ``--workers N`` runs
the grid on a local Dask cluster, ``--scheduler ADDRESS`` on a running one; the numbers are the
serial ones.
"""
from __future__ import annotations

import argparse
import csv
import io
import json
import sys

from formation_verify.commands import _regions
from formation_verify.commands._common import (add_backend_arguments, add_config_arguments, check_output_path,
                                               specs_from_args)
from formation_verify.errors import SpecError

HELP = ("Certified closed-loop decay rate over a grid of two gains (of every robot, c2, or of one, R3.c2) or "
        "reference parameters (--w0 'a*sin(t)' --x a=1:4:10); writes a PNG heatmap (and with --out DIR also CSV "
        "and JSON data), reports the best point and the region at or above --target; --workers N / --scheduler "
        "ADDRESS run it on Dask with the serial numbers.")

# CLI defaults: the gain axes swept for the paper's two models; any other registered model
# sweeps its first two declared gains over _GENERIC_GRID.
_DEFAULT_AXES = {"kinematic": ("c1=0.5:6:12", "c2=0.5:12:12"), "dynamic": ("c3=2:30:10", "c4=1:12:10")}
_GENERIC_GRID = "0.5:10:10"


def _default_axes(model: str) -> tuple[str, str]:
    from formation_verify.models import get_model

    if model in _DEFAULT_AXES:
        return _DEFAULT_AXES[model]
    gains = get_model(model).gains
    if len(gains) < 2:
        raise SpecError("--x", f"the {model} model has fewer than two gains to sweep")
    return f"{gains[0]}={_GENERIC_GRID}", f"{gains[1]}={_GENERIC_GRID}"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser, allow_all=False)
    parser.add_argument("--x", default=None, metavar="NAME=LO:HI:N",
                        help="first axis: a gain of every robot (c2), of robot i (R3.c2) or a parameter of --w0/--v0; "
                             "N grid points from LO to HI (default c1 / c3)")
    parser.add_argument("--y", default=None, metavar="NAME=LO:HI:N", help="second axis (default c2 / c4)")
    parser.add_argument("--w0", default=None, metavar="EXPR",
                        help="replace w0 by this expression in t and the swept parameters, e.g. 'a*sin(t)'")
    parser.add_argument("--v0", default=None, metavar="EXPR", help="replace v0 likewise")
    parser.add_argument("--target", type=float, default=None,
                        help="target rate of the reported region (default: the CONFIG's certify.target_rate, or 0)")
    parser.add_argument("--png", default=None, metavar="PATH",
                        help="heatmap output (default sweep.png, or DIR/sweep.png with --out)")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="write sweep.png, sweep.csv (one row per grid point) and sweep.json into DIR")
    parser.add_argument("--force", action="store_true", help="replace a non-empty --out folder")
    add_backend_arguments(parser, "run")
    parser.add_argument("--quiet", action="store_true", help="no progress bar (none is shown when not a terminal)")
    _regions.add_arguments(parser)


def _axis(text: str | None, default: str, key: str) -> tuple[str, tuple]:
    from formation_verify.certification.sweep import grid

    if text is None:
        text = default
    name, eq, rng = text.partition("=")
    parts = rng.split(":")
    if not eq or not name.strip() or len(parts) != 3:
        raise SpecError(key, f"expected NAME=LO:HI:N (e.g. c2=1:12:40 or R3.c2=1:12:40), got {text!r}")
    try:
        n = int(parts[2])
    except ValueError:
        n = parts[2]  # grid() reports it
    return name.strip(), grid(parts[0].strip(), parts[1].strip(), n, key)


def _csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def run(args: argparse.Namespace) -> int:
    if args.regions:
        return _regions.run(args)
    import formation_verify.certification.sweep as sweep_mod
    from formation_verify.commands.simulate import atomic_output_dir
    from formation_verify.files import write_text_atomic
    from formation_verify.parallel import Backend
    from formation_verify.report.plots import plot_sweep

    png = args.png if args.png is not None else (None if args.out is not None else "sweep.png")
    check_output_path(png, "--png")  # before any computation
    backend = Backend(workers=args.workers, scheduler=args.scheduler)
    if args.model is None and args.config is None:
        args.model = "kinematic"
    (spec,) = specs_from_args(args, default_model="kinematic")
    dx, dy = _default_axes(spec.model)
    x = _axis(args.x, dx, "--x")
    y = _axis(args.y, dy, "--y")
    reference = {k: v for k, v in (("v0", args.v0), ("w0", args.w0)) if v is not None}
    progress = False if args.quiet else None
    if args.out is not None:
        with atomic_output_dir(args.out, args.force) as tmp:
            result = sweep_mod.sweep(spec, x, y, reference=reference, target=args.target, backend=backend,
                                     progress=progress)
            plot_sweep(result, tmp / "sweep.png")
            write_text_atomic(tmp / "sweep.csv", _csv(result.rows()))
            write_text_atomic(tmp / "sweep.json", json.dumps(result.as_dict(), indent=1) + "\n")
        if png is not None:
            plot_sweep(result, png)
        wrote = f"wrote {args.out}/sweep.png, sweep.csv, sweep.json" + (f" and {png}" if png else "")
    else:
        result = sweep_mod.sweep(spec, x, y, reference=reference, target=args.target, backend=backend,
                                 progress=progress)
        plot_sweep(result, png)
        wrote = f"heatmap {png}"
    sys.stdout.write(summary(result) + f"; {wrote}\n")
    return 0


def summary(result) -> str:
    """One line: the best point and the certified region of a SweepResult."""
    bx, by, br = result.best
    xn, yn = result.xname, result.yname
    head = (f"certified rate over {xn} x {yn} ({result.model}, {result.size} points, {result.backend}, "
            f"{result.wall_time:.1f} s): ")
    if br <= 0:
        return head + "no grid point certified"
    reg = result.region()
    region = (f"certified region (rate >= {result.target:g}): {len(reg)} of {result.size} points"
              + (f", {xn} in [{min(p[0] for p in reg):.4g}, {max(p[0] for p in reg):.4g}], "
                 f"{yn} in [{min(p[1] for p in reg):.4g}, {max(p[1] for p in reg):.4g}]" if reg else ""))
    return head + f"max {br:.6g} at {xn} = {bx:.4g}, {yn} = {by:.4g}; " + region
