"""The n-robot closed loop, built by instantiating the generic pair along the tree.

Robot i's rows of the stacked systems (17)-(18), (28)-(30) are the pair's closed loop
(16)/(27) with the pair's symbols renamed to robot i's and its leader's; the leader's
velocities v_L(i), w_L(i) stay symbols ``v_k, w_k`` tied by the one-step recursions
(15)/(24) (``velocity_definitions``). Nothing grows with the depth of the tree.

Checks that hold robot by robot are decided once per :class:`SubstitutionClass`: robot i's
renaming is the class's substitution (the exact heading offset, R0 as leader) followed by
a one-to-one renaming of symbols, so a statement about pair expressions decided for the
class is decided for each of its robots (:func:`formation_verify.proof.rows_identical`).
A chain with equal offsets has two classes, whatever its length.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Iterable, Mapping

import sympy as sp

from formation_verify.models import RobotModel, get_model
from formation_verify.symbolic import pair as _pair
from formation_verify.symbolic.symbols import PAIR, declared_gain_names, gain_symbol

__all__ = ["RobotSymbols", "robot", "Stack", "SubstitutionClass"]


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


@dataclass(frozen=True)
class SubstitutionClass:
    """Robots whose rows are the pair's under the same non-injective part of the renaming.

    Robot i's renaming rho_i (:meth:`Stack.renaming`) factors as ``rho_i = sigma_i o tau``:
    ``tau`` (this class's :attr:`substitution`) substitutes the heading offset dth by the
    robots' common exact value of (13c) (``dth = None``: dth stays a symbol, renamed
    ``dth_i``) and, for followers of R0 (``root_leader``), the leader's velocities
    v_L, w_L by the reference's v_0, w_0; ``sigma_i`` (:meth:`Stack.robot_renaming`) renames
    the remaining pair symbols to robot i's (and its leader's) symbols, one-to-one, onto
    symbols with the same assumptions (real / positive) that occur in no pair expression.
    """

    dth: sp.Expr | None
    root_leader: bool
    robots: tuple[int, ...]

    @property
    def representative(self) -> int:
        """The smallest robot of the class (classes are ordered by it)."""
        return self.robots[0]

    @property
    def substitution(self) -> dict[sp.Symbol, sp.Expr]:
        """tau: pair symbol -> the value shared by every robot of the class."""
        out: dict[sp.Symbol, sp.Expr] = {}
        if self.dth is not None:
            out[PAIR.dth] = self.dth
        if self.root_leader:
            out[PAIR.vL], out[PAIR.wL] = PAIR.v0, PAIR.w0
        return out

    def pair(self, expr: sp.Expr) -> sp.Expr:
        """tau(expr): a pair expression with this class's shared values substituted."""
        return sp.sympify(expr).xreplace(self.substitution)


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

    def class_key(self, i: int) -> tuple[sp.Expr | None, bool]:
        """(exact dth of robot i or None when it is kept symbolic, whether its leader is R0)."""
        return (self._dth[i] if i in self._dth else None, self.leader(i) == 0)

    def classes(self) -> tuple[SubstitutionClass, ...]:
        """The robots grouped by :meth:`class_key`, ordered by their smallest robot (one pass, O(n))."""
        def build():
            groups: dict[tuple, list[int]] = {}
            for i in self.robots:
                groups.setdefault(self.class_key(i), []).append(i)
            return tuple(SubstitutionClass(k[0], k[1], tuple(v)) for k, v in groups.items())
        return self.memo("classes", build)

    def class_of(self, i: int) -> SubstitutionClass:
        """The substitution class of robot i."""
        index = self.memo("class_index", lambda: {r: c for c in self.classes() for r in c.robots})
        return index[i]

    def robot_renaming(self, i: int) -> dict[sp.Symbol, sp.Expr]:
        """sigma_i: robot i's renaming without its class's substitution (symbol -> symbol, one-to-one)."""
        def build():
            tau = self.class_of(i).substitution
            return {k: v for k, v in self.renaming(i).items() if k not in tau}
        return self.memo(("robot_renaming", i), build)

    def rename(self, expr: sp.Expr, i: int) -> sp.Expr:
        """sigma_i(expr) for an expression of robot i's class (``class.pair(e)``): equals ``instantiate(e, i)``."""
        return sp.sympify(expr).xreplace(self.robot_renaming(i))

    def pair_closed_loop(self) -> dict[sp.Symbol, sp.Expr]:
        """The pair's closed loop (16)/(27): error symbol -> right-hand side, in pair symbols."""
        return _pair.closed_loop(self.robot_model).rhs

    def pair_velocity_recursion(self) -> dict[sp.Symbol, sp.Expr]:
        """The pair's one-step recursion (15)/(24): {PAIR.v: .., PAIR.w: ..} in the leader's v_L, w_L."""
        return self.robot_model.velocity_recursion()

    def instantiate(self, expr: sp.Expr, i: int) -> sp.Expr:
        """A pair expression, rewritten for robot i of this tree."""
        return sp.sympify(expr).xreplace(self.renaming(i))

    def closed_loop(self, i: int) -> dict[sp.Symbol, sp.Expr]:
        """Derived closed-loop rows of robot i: (16) or (27), instantiated."""
        if i not in self._closed:
            ren = self.renaming(i)
            self._closed[i] = {ren[s]: e.xreplace(ren) for s, e in self.pair_closed_loop().items()}
        return self._closed[i]

    def velocity_definition(self, i: int) -> dict[sp.Symbol, sp.Expr]:
        """Robot i's own velocities in terms of its leader's: the model's recursion, (15) or (24)."""
        r = robot(i)
        rec = self.pair_velocity_recursion()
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
