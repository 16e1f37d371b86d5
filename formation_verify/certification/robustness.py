"""Robustness to a bounded velocity disturbance: ultimate bounds of the nominal errors.

Soundness.  An additive disturbance ``|delta| <= d`` on robot q's linear velocity enters q's rows
through ``E_F`` and its followers' rows through ``E_L(e_th)`` (both derived from the error map
(13)/(2): ``e = R(th_F) (p_L - p_F - d)``, and a disturbance moves a robot by
``delta (cos th, sin th)``).  The headings are unaffected, so the interconnection terms ``a, b``
of the envelope vanish in the limit and, with the nominal certificate's
``V = x^T P x``, ``V' <= -2 l1 V + 2 |P x1| |E| d``:
``limsup |x1| <= sqrt(kappa) |E(0)| d / l1`` for q and its followers (``E`` at ``e_th = 0``),
and 0 for every other robot.
"""
from __future__ import annotations

import math
from fractions import Fraction
from functools import lru_cache
from typing import Sequence

import numpy as np
import sympy as sp

from formation_verify.certification.certificate import LyapunovCertificate
from formation_verify.certification.family import family
from formation_verify.defaults import ROBUSTNESS_SLACK
from formation_verify.symbolic.pair import frame_rotation
from formation_verify.symbolic.symbols import PAIR

__all__ = ["disturbance_columns", "disturbance_gains", "ultimate_bound"]


def _error_map_columns(sub_leader_heading) -> tuple[sp.Matrix, sp.Matrix]:
    xL, yL, thL, xF, yF, thF, dx, dy = sp.symbols("xL yL thL xF yF thF dx dy", real=True)
    e = frame_rotation(thF) * sp.Matrix([xL - xF - dx, yL - yF - dy, thL - thF])
    EF = e.jacobian([xF, yF]) * sp.Matrix([sp.cos(thF), sp.sin(thF)])
    EL = e.jacobian([xL, yL]) * sp.Matrix([sp.cos(thL), sp.sin(thL)])
    sub = {thL: sub_leader_heading(thF)}
    return sp.simplify(EF.subs(sub)), sp.simplify(EL.subs(sub))


@lru_cache(maxsize=None)
def disturbance_columns() -> tuple[tuple[sp.Expr, sp.Expr], tuple[sp.Expr, sp.Expr]]:
    """``E_F``, ``E_L(e_th)`` on ``(e_x, e_y)`` in the pair symbols, derived from (13)/(2)."""
    EF, EL = _error_map_columns(lambda thF: thF + PAIR.e_th + PAIR.dth)
    return (EF[0], EF[1]), (EL[0], EL[1])


@lru_cache(maxsize=None)
def disturbance_gains(model: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Input columns (on x1) at ``e_th = 0`` of a velocity disturbance of the follower and of its leader.

    The columns live on ``(e_x, e_y)``; they are placed at those components of the model's
    nominal state x1 (read from the derived family), zero on the others.
    """
    state = family(model, "nominal", {g: 1 for g in PAIR.gains}).state
    EF, EL = _error_map_columns(lambda thF: thF)
    cols = []
    for E in (EF, EL):
        place = {"ex": float(E[0]), "ey": float(E[1])}
        cols.append(tuple(place.get(s, 0.0) for s in state))
    return cols[0], cols[1]


def ultimate_bound(nominal: LyapunovCertificate, column: Sequence[float] | None, bound: float) -> float:
    """``sqrt(kappa) |E| d / l1`` (widened by :data:`~formation_verify.defaults.ROBUSTNESS_SLACK`); 0 without a column."""
    if column is None:
        return 0.0
    kappa = float(Fraction(nominal.pmax) / Fraction(nominal.pmin))
    return float(math.sqrt(kappa) * float(np.linalg.norm(column)) * float(bound) / nominal.rate_float) \
        * (1 + ROBUSTNESS_SLACK)
