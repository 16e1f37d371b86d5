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

from formation_verify.models import RobotModel, get_model
from formation_verify.symbolic import pair as _pair
from formation_verify.symbolic.symbols import PAIR, declared_gain_names, gain_symbol

__all__ = ["RobotSymbols", "robot", "Stack"]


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

    def gain(self, name: str) -> sp.Symbol:
        """Robot i's symbol of gain or parameter ``name`` (``c1_3``, ``m_3``, ...)."""
        return gain_symbol(name, f"_{self.i}")

    @property
    def gains(self) -> Mapping[str, sp.Symbol]:
        """Robot i's symbol of every gain/parameter that a registered model declares."""
        return {} if self.i == 0 else {name: self.gain(name) for name in declared_gain_names()}


@lru_cache(maxsize=None)
def robot(i: int) -> RobotSymbols:
    """The (cached) symbols of robot i: e_ix, ..., v_i, w_i, c1_i, ..."""
    if i == 0:
        return RobotSymbols(0, *(sp.Symbol(f"e_0{k}", real=True) for k in ("x", "y", "th", "v", "w")),
                            PAIR.v0, PAIR.w0)
    real = lambda name: sp.Symbol(name, real=True)  # noqa: E731
    return RobotSymbols(i, real(f"e_{i}x"), real(f"e_{i}y"), real(f"e_{i}th"), real(f"e_{i}v"),
                        real(f"e_{i}w"), real(f"v_{i}"), real(f"w_{i}"))


class Stack:
    """The stacked closed loop of one model on one formation tree.

    Parameters
    ----------
    leaders : sequence of int
        ``leaders[i-1]`` is robot i's leader (0 = R0), a validated spanning tree.
    model : RobotModel or the name of a registered one
    dth : mapping robot -> heading offset of (13c) (exact); absent robots keep the symbol.
    """

    def __init__(self, leaders: Iterable[int], model: str | RobotModel, dth: Mapping[int, sp.Expr] | None = None):
        self.leaders = tuple(int(x) for x in leaders)
        self.robot_model = get_model(model)
        self.model = self.robot_model.name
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

    def _own(self, i: int, pair_symbols: tuple[sp.Symbol, ...]) -> tuple[sp.Symbol, ...]:
        r = robot(i)
        own = {PAIR.e_x: r.e_x, PAIR.e_y: r.e_y, PAIR.e_th: r.e_th, PAIR.e_v: r.e_v, PAIR.e_w: r.e_w}
        return tuple(own[s] for s in pair_symbols)

    def x1(self, i: int) -> tuple[sp.Symbol, ...]:
        """Robot i's part of x1 as the model declares it: (e_x, e_y) for (20), (e_x, e_v, e_y) for (32)."""
        return self._own(i, self.robot_model.x1)

    def x2(self, i: int) -> tuple[sp.Symbol, ...]:
        """Robot i's part of x2: e_th for (17b), (e_th, e_w) for (30)."""
        return self._own(i, self.robot_model.x2)

    def state(self, i: int) -> tuple[sp.Symbol, ...]:
        """Robot i's error state in the model's order: (e_x, e_y, e_th[, e_v, e_w])."""
        return self._own(i, self.robot_model.error_state)

    # ----------------------------------------------------------------- instantiation
    def renaming(self, i: int) -> dict[sp.Symbol, sp.Expr]:
        """Pair symbol -> robot i's symbol (leader quantities -> robot L(i)'s); built once per robot, do not mutate."""
        return self.memo(("renaming", i), lambda: self._renaming(i))

    def _renaming(self, i: int) -> dict[sp.Symbol, sp.Expr]:
        r, lead = robot(i), robot(self.leader(i))
        m = {PAIR.e_x: r.e_x, PAIR.e_y: r.e_y, PAIR.e_th: r.e_th, PAIR.e_v: r.e_v, PAIR.e_w: r.e_w,
             PAIR.v: r.v, PAIR.w: r.w, PAIR.vL: lead.v, PAIR.wL: lead.w}
        m.update({PAIR.gain(g): r.gain(g) for g in declared_gain_names()})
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
            ed = _pair.closed_loop(self.robot_model)
            ren = self.renaming(i)
            self._closed[i] = {ren[s]: e.xreplace(ren) for s, e in ed.rhs.items()}
        return self._closed[i]

    def velocity_definition(self, i: int) -> dict[sp.Symbol, sp.Expr]:
        """Robot i's own velocities in terms of its leader's: the model's recursion, (15) or (24)."""
        r = robot(i)
        rec = self.robot_model.velocity_recursion()
        return {r.w: self.instantiate(rec[PAIR.w], i), r.v: self.instantiate(rec[PAIR.v], i)}

    def x2_zero(self, i: int) -> dict[sp.Symbol, sp.Expr]:
        """Substitution x2 = 0 for robot i's rows: its own x2, and its and its leader's w set to w_0.

        Every w_k equals w_0 when x2 = 0 (e_th = 0, and e_w = 0 for the dynamic model), by
        induction down the tree on the one-step recursions; the ``sum`` claims of the proofs
        check those recursions.
        """
        out = {s: 0 for s in self.x2(i)}
        out.update({robot(k).w: PAIR.w0 for k in (i, self.leader(i)) if k})
        return out
