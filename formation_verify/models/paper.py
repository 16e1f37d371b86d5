"""The paper's two closed loops, declared: (1) + (15) and (22) + (26).

These two declarations, and the registry that lists them, are the only places of the
library that name the models; everything else reads the declarations.
"""
from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from formation_verify.models.base import RobotModel, Unicycle
from formation_verify.symbolic.symbols import PAIR as P, t

__all__ = ["KinematicUnicycle", "ForceControlledUnicycle", "KINEMATIC", "DYNAMIC"]


@dataclass(frozen=True, repr=False, eq=False)
class KinematicUnicycle(RobotModel):
    """Kinematic unicycle (1) under the velocity controller (15), Section 2."""

    def plant_rules(self, body: Unicycle) -> dict[sp.Expr, sp.Expr]:
        """Eq. (1): the velocities v, w are the inputs."""
        return body.kinematics()

    def controller(self) -> dict[sp.Symbol, sp.Expr]:
        """Eq. (15): w_i = w_(i-1) + c1 e_th, v_i = v_(i-1) + c2 e_x."""
        return {P.w: P.wL + P.c1 * P.e_th, P.v: P.vL + P.c2 * P.e_x}

    def paper_gains(self, n: int) -> dict[str, object]:
        """Section 4: C1 = diag{2}, C2 = diag{5}."""
        return {"c1": 2, "c2": 5}


@dataclass(frozen=True, repr=False, eq=False)
class ForceControlledUnicycle(RobotModel):
    """Force-controlled unicycle (22) under the controller (26), Section 3."""

    def plant_rules(self, body: Unicycle) -> dict[sp.Expr, sp.Expr]:
        """Eq. (22): (1) plus v' = u1/m (22d) and w' = u2/j (22e)."""
        rules = body.kinematics()
        rules[sp.Derivative(body.v, t)] = P.u1 / P.m
        rules[sp.Derivative(body.w, t)] = P.u2 / P.j
        return rules

    def controller(self) -> dict[sp.Symbol, sp.Expr]:
        """Eq. (26): u1 = m (v'_(i-1) + c3 e_x - c4 e_v), u2 = j (w'_(i-1) + c5 e_th - c6 e_w)."""
        return {
            P.u1: P.m * (P.vL_dot + P.c3 * P.e_x - P.c4 * P.e_v),
            P.u2: P.j * (P.wL_dot + P.c5 * P.e_th - P.c6 * P.e_w),
        }

    def paper_gains(self, n: int) -> dict[str, object]:
        """Section 4: C3 = diag{12, 17, ..., 17}, C4 = diag{5}, C5 = C6 = diag{10} (m, j default 1)."""
        return {"c3": [12] + [17] * (n - 1), "c4": 5, "c5": 10, "c6": 10}


KINEMATIC = KinematicUnicycle(
    name="kinematic",
    title="kinematic unicycle (1) with controller (15)",
    gains=("c1", "c2"),
    inputs=(P.v, P.w),
    x1=(P.e_x, P.e_y),
    x2=(P.e_th,),
    equations={"plant": "(1)", "controller": "(15)", "open_loop": "(14)", "closed_loop": "(16)",
               "recursion": "(15)", "nominal": "(20)", "heading": "(17b)", "compact": "(17)"},
    open_loop_refs=("(13)", "(14)"),
    closed_loop_refs=("(14)", "(15)", "(16)"),
    paper_result="Proposition 3.1",
)

DYNAMIC = ForceControlledUnicycle(
    name="dynamic",
    title="force-controlled unicycle (22) with controller (26)",
    gains=("c3", "c4", "c5", "c6"),
    parameters={"m": 1, "j": 1},
    inputs=(P.u1, P.u2),
    velocity_states=True,
    x1=(P.e_x, P.e_v, P.e_y),
    x2=(P.e_th, P.e_w),
    equations={"plant": "(22)", "controller": "(26)", "open_loop": "(25)", "closed_loop": "(27)",
               "recursion": "(24)", "nominal": "(32)", "heading": "(30)", "compact": "(28)"},
    open_loop_refs=("(22)", "(24)", "(25)"),
    closed_loop_refs=("(25)", "(26)", "(27)"),
    paper_result="Proposition 3.2",
)
