"""Gain bounds: certified rate over a gain grid, the region at or above a target, the maximizer.

Every grid point is certified exactly like :func:`formation_verify.certification.certify` does for
robots with equal gains: exact Lyapunov certificates of the nominal and heading
subsystems (:func:`~formation_verify.certification.subsystem.select_certificate`), combined into the
closed-loop rate ``min(l1, l2, 0.95 max(l1, l2))`` of the cascade envelope
(:func:`~formation_verify.certification.envelope.envelope_rate`).  A point
whose certificate fails (or a non-positive gain) has rate 0.  Because the certified rate
never exceeds the true one, the reported region is an inner approximation of the set of
gains achieving the target.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sympy as sp

from formation_verify.certification.envelope import envelope_rate
from formation_verify.certification.reference import pe_constants
from formation_verify.certification.subsystem import select_certificate
from formation_verify.errors import SpecError
from formation_verify.expr import T as t
from formation_verify.models import get_model
from formation_verify.spec import Spec

__all__ = ["SweepResult", "pair_rate", "sweep"]


@dataclass(frozen=True)
class SweepResult:
    """Certified closed-loop rates ``rates[iy, ix]`` over ``xs`` x ``ys`` of gains ``xname``, ``yname``."""

    xname: str
    yname: str
    xs: np.ndarray
    ys: np.ndarray
    rates: np.ndarray
    target: float
    model: str

    @property
    def size(self) -> int:
        return int(self.rates.size)

    @property
    def best(self) -> tuple[float, float, float]:
        """(x, y, rate) of the grid point with the largest certified rate."""
        iy, ix = np.unravel_index(int(np.argmax(self.rates)), self.rates.shape)
        return float(self.xs[ix]), float(self.ys[iy]), float(self.rates[iy, ix])

    def region(self, target: float | None = None) -> list[tuple[float, float]]:
        """Grid gains certified at or above ``target`` (default: the sweep's target)."""
        tau = self.target if target is None else target
        return [(float(self.xs[ix]), float(self.ys[iy])) for iy, ix in zip(*np.nonzero(self.rates >= tau))]

    def count_at_least(self, target: float) -> int:
        return int(np.count_nonzero(self.rates >= target))


def pair_rate(model: str, gains: dict, w0: sp.Expr) -> float:
    """Certified closed-loop rate of one robot with ``gains`` (0 if not certified)."""
    if any(float(v) <= 0 for v in gains.values()):
        return 0.0
    nominal = select_certificate(model, "nominal", gains, w0).certificate
    heading = select_certificate(model, "heading", gains, w0).certificate
    if nominal is None or heading is None:
        return 0.0
    return float(envelope_rate(nominal.rate, heading.rate))


def sweep(spec: Spec, xname: str, xrange: tuple[float, float, int], yname: str,
          yrange: tuple[float, float, int], *, target: float = 0.0) -> SweepResult:
    """Certified rate over a grid of two gains; the other gains are robot 1's of ``spec``."""
    names = get_model(spec.model).gains
    for key, name in (("--x", xname), ("--y", yname)):
        if name not in names:
            raise SpecError(key, f"gain {name!r} is not a gain of the {spec.model} model ({', '.join(names)})")
    if xname == yname:
        raise SpecError("--y", "choose two different gains")
    xs = np.linspace(*xrange[:2], xrange[2])
    ys = np.linspace(*yrange[:2], yrange[2])
    rates = np.zeros((len(ys), len(xs)))
    w0 = spec.reference.w0_expr
    if pe_constants(w0, t).check.holds:
        base = {n: spec.gains.of(n, 1) for n in names}
        for iy, y in enumerate(ys):
            for ix, x in enumerate(xs):
                g = dict(base)
                g[xname], g[yname] = sp.nsimplify(round(x, 6)), sp.nsimplify(round(y, 6))
                rates[iy, ix] = pair_rate(spec.model, g, w0)
    return SweepResult(xname, yname, xs, ys, rates, target, spec.model)
