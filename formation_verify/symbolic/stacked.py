"""The n-robot closed loop, built by instantiating the generic pair along the tree.

Robot i's rows of the stacked systems (17)-(18), (28)-(30) are the pair's closed loop
(16)/(27) with the pair's symbols renamed to robot i's and its leader's; the leader's
velocities v_L(i), w_L(i) stay symbols ``v_k, w_k`` tied by the one-step recursions
(15)/(24) (``velocity_definitions``). Nothing grows with the depth of the tree, so
building and checking 1000 robots costs 1000 small expressions.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Iterable, Mapping

import sympy as sp

from formation_verify.symbolic import pair as _pair
from formation_verify.symbolic.symbols import PAIR

__all__ = ["RobotSymbols", "robot", "Stack"]

MODELS = ("kinematic", "dynamic")


@dataclass(frozen=True)
class RobotSymbols:
    """Symbols of robot i (i = 0 is the reference R0, whose velocities are v_0, w_0)."""

    i: int
    e_x: sp.Symbol
    e_y: sp.Symbol
    e_th: sp.Symbol
    e_v: sp.Symbol
    e_w: sp.Symbol
    v: sp.Symbol
    w: sp.Symbol
    gains: Mapping[str, sp.Symbol]

    def gain(self, name: str) -> sp.Symbol:
        return self.gains[name]


@lru_cache(maxsize=None)
def robot(i: int) -> RobotSymbols:
    """The (cached) symbols of robot i: e_ix, ..., v_i, w_i, c1_i, ..."""
    if i == 0:
        return RobotSymbols(0, *(sp.Symbol(f"e_0{k}", real=True) for k in ("x", "y", "th", "v", "w")),
                            PAIR.v0, PAIR.w0, {})
    real = lambda name: sp.Symbol(name, real=True)  # noqa: E731
    gains = {g: sp.Symbol(f"{g}_{i}", positive=True) for g in ("c1", "c2", "c3", "c4", "c5", "c6", "m", "j")}
    return RobotSymbols(i, real(f"e_{i}x"), real(f"e_{i}y"), real(f"e_{i}th"), real(f"e_{i}v"),
                        real(f"e_{i}w"), real(f"v_{i}"), real(f"w_{i}"), gains)


class Stack:
    """The stacked closed loop of one model on one formation tree.

    Parameters
    ----------
    leaders : sequence of int
        ``leaders[i-1]`` is robot i's leader (0 = R0), a validated spanning tree.
    model : "kinematic" or "dynamic"
    dth : mapping robot -> heading offset of (13c) (exact); absent robots keep the symbol.
    """

    def __init__(self, leaders: Iterable[int], model: str, dth: Mapping[int, sp.Expr] | None = None):
        if model not in MODELS:
            raise ValueError(f"model must be one of {MODELS}, got {model!r}")
        self.leaders = tuple(int(x) for x in leaders)
        self.model = model
        self.n = len(self.leaders)
        self._dth = dict(dth or {})
        self._closed: dict[int, dict[sp.Symbol, sp.Expr]] = {}
        self._memo: dict = {}

    def memo(self, key, compute):
        """Derived per-robot objects are computed once per stack (they are reused by several claims)."""
        if key not in self._memo:
            self._memo[key] = compute()
        return self._memo[key]

    # ----------------------------------------------------------------- structure
    def leader(self, i: int) -> int:
        return self.leaders[i - 1]

    @property
    def robots(self) -> range:
        return range(1, self.n + 1)

    def x1(self, i: int) -> tuple[sp.Symbol, ...]:
        """Robot i's part of x1: (e_x, e_y) for (20), (e_x, e_v, e_y) for (32)."""
        r = robot(i)
        return (r.e_x, r.e_y) if self.model == "kinematic" else (r.e_x, r.e_v, r.e_y)

    def x2(self, i: int) -> tuple[sp.Symbol, ...]:
        """Robot i's part of x2: e_th for (17b), (e_th, e_w) for (30)."""
        r = robot(i)
        return (r.e_th,) if self.model == "kinematic" else (r.e_th, r.e_w)

    def state(self, i: int) -> tuple[sp.Symbol, ...]:
        r = robot(i)
        return (r.e_x, r.e_y, r.e_th) if self.model == "kinematic" else (r.e_x, r.e_y, r.e_th, r.e_v, r.e_w)

    # ----------------------------------------------------------------- instantiation
    def renaming(self, i: int) -> dict[sp.Symbol, sp.Expr]:
        """Pair symbol -> robot i's symbol (leader quantities -> robot L(i)'s)."""
        r, lead = robot(i), robot(self.leader(i))
        m = {PAIR.e_x: r.e_x, PAIR.e_y: r.e_y, PAIR.e_th: r.e_th, PAIR.e_v: r.e_v, PAIR.e_w: r.e_w,
             PAIR.v: r.v, PAIR.w: r.w, PAIR.vL: lead.v, PAIR.wL: lead.w}
        m.update({PAIR.gains[g]: r.gains[g] for g in PAIR.gains})
        m.update({PAIR.m: r.gains["m"], PAIR.j: r.gains["j"]})
        if i in self._dth:
            m[PAIR.dth] = self._dth[i]
        else:
            m[PAIR.dth] = sp.Symbol(f"dth_{i}", real=True)
        m[PAIR.dx] = sp.Symbol(f"dx_{i}", real=True)
        m[PAIR.dy] = sp.Symbol(f"dy_{i}", real=True)
        return m

    def instantiate(self, expr: sp.Expr, i: int) -> sp.Expr:
        """A pair expression, rewritten for robot i of this tree."""
        return sp.sympify(expr).xreplace(self.renaming(i))

    def closed_loop(self, i: int) -> dict[sp.Symbol, sp.Expr]:
        """Derived closed-loop rows of robot i: (16) or (27), instantiated."""
        if i not in self._closed:
            ed = _pair.kinematic_closed_loop() if self.model == "kinematic" else _pair.dynamic_closed_loop()
            ren = self.renaming(i)
            self._closed[i] = {ren[s]: e.xreplace(ren) for s, e in ed.rhs.items()}
        return self._closed[i]

    def velocity_definition(self, i: int) -> dict[sp.Symbol, sp.Expr]:
        """Robot i's own velocities in terms of its leader's: (15) kinematic, (24) dynamic."""
        r = robot(i)
        if self.model == "kinematic":
            ctl = _pair.kinematic_controller()
            return {r.w: self.instantiate(ctl[PAIR.w], i), r.v: self.instantiate(ctl[PAIR.v], i)}
        return {r.w: self.instantiate(PAIR.wL + PAIR.e_w, i), r.v: self.instantiate(PAIR.vL + PAIR.e_v, i)}

    def x2_zero(self, i: int) -> dict[sp.Symbol, sp.Expr]:
        """Substitution x2 = 0 for robot i's rows: its own x2, and its and its leader's w set to w_0.

        Every w_k equals w_0 when x2 = 0 (e_th = 0, and e_w = 0 for the dynamic model), by
        induction down the tree on the one-step recursions; the ``sum`` claims of the proofs
        check those recursions.
        """
        out = {s: 0 for s in self.x2(i)}
        out.update({robot(k).w: PAIR.w0 for k in (i, self.leader(i)) if k})
        return out
