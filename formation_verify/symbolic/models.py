"""Robot models of the paper: the kinematic unicycle (1) and the force-controlled unicycle (22).

The models are kept as *substitution rules* for time derivatives: differentiating an
expression in the robots' global coordinates and applying the rules is what
"using the model" means in every derivation of Sections 2 and 3.
"""
from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from formation_verify.symbolic.symbols import t

__all__ = ["Unicycle", "unicycle"]


@dataclass(frozen=True)
class Unicycle:
    """One unicycle robot with global pose (x, y, th) and velocities (v, w) as functions of t."""

    name: str
    x: sp.Function
    y: sp.Function
    th: sp.Function
    v: sp.Function
    w: sp.Function

    def kinematics(self) -> dict[sp.Expr, sp.Expr]:
        """Kinematic unicycle, eq. (1): x' = v cos th, y' = v sin th, th' = w."""
        return {
            sp.Derivative(self.x, t): self.v * sp.cos(self.th),
            sp.Derivative(self.y, t): self.v * sp.sin(self.th),
            sp.Derivative(self.th, t): self.w,
        }

    def force_controlled(self, u1: sp.Expr, u2: sp.Expr, m: sp.Expr, j: sp.Expr) -> dict[sp.Expr, sp.Expr]:
        """Dynamic unicycle, eq. (22): (1) plus v' = u1/m (22d) and w' = u2/j (22e)."""
        rules = self.kinematics()
        rules[sp.Derivative(self.v, t)] = u1 / m
        rules[sp.Derivative(self.w, t)] = u2 / j
        return rules


def unicycle(name: str) -> Unicycle:
    """A unicycle whose pose and velocities are undetermined functions of time."""
    f = lambda s: sp.Function(f"{s}_{name}", real=True)(t)  # noqa: E731
    return Unicycle(name, f("x"), f("y"), f("th"), f("v"), f("w"))
