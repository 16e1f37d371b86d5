"""``formation-verify sweep [CONFIG] --png PATH``: heatmap of the certified rate over a gain grid."""
from __future__ import annotations

import argparse
import sys

from formation_verify.commands import _regions
from formation_verify.commands._common import add_config_arguments, check_output_path, specs_from_args
from formation_verify.errors import SpecError

HELP = ("Certified closed-loop decay rate over a grid of two gains (the others as in the set-up); writes a PNG "
        "heatmap and reports the maximizing gains and the region at or above --target.")


def _range(text: str, key: str) -> tuple[float, float, int]:
    try:
        lo, hi, n = text.split(":")
        lo_f, hi_f, n_i = float(lo), float(hi), int(n)
    except ValueError:
        raise SpecError(key, f"expected LO:HI:N, got {text!r}") from None
    from formation_verify.defaults import MAX_MAGNITUDE
    if not (0 < lo_f < hi_f <= MAX_MAGNITUDE) or not 2 <= n_i <= 60:
        raise SpecError(key, f"expected 0 < LO < HI <= {MAX_MAGNITUDE:g} and 2 <= N <= 60, got {text!r}")
    return lo_f, hi_f, n_i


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
    parser.add_argument("--x", default=None, metavar="GAIN=LO:HI:N", help="first gain and its grid (default c1 / c3)")
    parser.add_argument("--y", default=None, metavar="GAIN=LO:HI:N", help="second gain and its grid (default c2 / c4)")
    parser.add_argument("--target", type=float, default=0.0, help="target rate for the reported region")
    parser.add_argument("--png", default="sweep.png", metavar="PATH", help="heatmap output (default sweep.png)")
    _regions.add_arguments(parser)


def _axis(text: str | None, default: str, key: str) -> tuple[str, tuple[float, float, int]]:
    if text is None:
        text = default
    if "=" not in text:
        raise SpecError(key, f"expected GAIN=LO:HI:N, got {text!r}")
    name, rng = text.split("=", 1)
    return name.strip(), _range(rng, key)


def run(args: argparse.Namespace) -> int:
    if args.regions:
        return _regions.run(args)
    from formation_verify.certification.sweep import sweep
    from formation_verify.report.plots import plot_sweep

    check_output_path(args.png, "--png")  # before any computation
    if args.model is None and args.config is None:
        args.model = "kinematic"
    (spec,) = specs_from_args(args, default_model="kinematic")
    dx, dy = _default_axes(spec.model)
    xname, xr = _axis(args.x, dx, "--x")
    yname, yr = _axis(args.y, dy, "--y")
    result = sweep(spec, xname, xr, yname, yr, target=args.target)
    plot_sweep(result, args.png)
    best = result.best
    sys.stdout.write(f"certified rate over {xname} x {yname}: max {best[2]:.6g} at {xname} = {best[0]:.4g}, "
                     f"{yname} = {best[1]:.4g}; {result.count_at_least(args.target)} of {result.size} grid points "
                     f">= {args.target:g}; heatmap {args.png}\n")
    return 0
