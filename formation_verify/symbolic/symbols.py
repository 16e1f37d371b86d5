"""Symbols of the generic leader-follower pair, shared by every derivation.

A *pair* is a follower robot R_i and its leader R_(i-1) (in a tree: the robot it
names as leader; for i = 1 the virtual reference R0). All of Sections 2 and 3 is
derived once for this pair (eqs. (2), (13)-(16), (24)-(27)) and instantiated per
robot of the formation, so symbolic cost does not grow with the number of robots.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import sympy as sp

__all__ = ["PAIR", "PairSymbols", "t", "gain_symbol", "declare_gain_names", "declared_gain_names"]

t = sp.Symbol("t", real=True)

#: Names of every gain and physical parameter of the registered robot models, in
#: registration order; :mod:`formation_verify.models` declares them when a model registers.
_GAIN_NAMES: list[str] = []


def declare_gain_names(names) -> None:
    """Make gain/parameter ``names`` known to :attr:`PairSymbols.gains` and robot renamings."""
    for name in names:
        if name not in _GAIN_NAMES:
            _GAIN_NAMES.append(name)


def declared_gain_names() -> tuple[str, ...]:
    """Every gain/parameter name declared by a registered model."""
    return tuple(_GAIN_NAMES)


@lru_cache(maxsize=None)
def gain_symbol(name: str, suffix: str = "") -> sp.Symbol:
    """The (positive) symbol of gain or parameter ``name``; ``suffix`` "_3" gives robot 3's."""
    return sp.Symbol(f"{name}{suffix}", positive=True)


@dataclass(frozen=True)
class PairSymbols:
    """Named symbols of one leader-follower pair.

    Errors ``e_x, e_y, e_th`` are (2)/(13) expressed in the follower frame;
    ``e_v, e_w`` are the velocity errors (24). ``vL, wL`` are the leader's
    velocities v_(i-1), w_(i-1) (v_0, w_0 for R1), ``vL_dot, wL_dot`` its
    accelerations, ``v, w`` the follower's own velocities v_i, w_i.
    Gains are declared positive, as Propositions 3.1 and 3.2 assume;
    offsets ``dx, dy, dth`` are the constant desired offsets of (13).
    """

    e_x: sp.Symbol = sp.Symbol("e_x", real=True)
    e_y: sp.Symbol = sp.Symbol("e_y", real=True)
    e_th: sp.Symbol = sp.Symbol("e_th", real=True)
    e_v: sp.Symbol = sp.Symbol("e_v", real=True)
    e_w: sp.Symbol = sp.Symbol("e_w", real=True)
    v: sp.Symbol = sp.Symbol("v", real=True)
    w: sp.Symbol = sp.Symbol("w", real=True)
    vL: sp.Symbol = sp.Symbol("v_L", real=True)
    wL: sp.Symbol = sp.Symbol("w_L", real=True)
    vL_dot: sp.Symbol = sp.Symbol("vdot_L", real=True)
    wL_dot: sp.Symbol = sp.Symbol("wdot_L", real=True)
    u1: sp.Symbol = sp.Symbol("u_1", real=True)
    u2: sp.Symbol = sp.Symbol("u_2", real=True)
    m: sp.Symbol = sp.Symbol("m", positive=True)
    j: sp.Symbol = sp.Symbol("j", positive=True)
    dx: sp.Symbol = sp.Symbol("dx", real=True)
    dy: sp.Symbol = sp.Symbol("dy", real=True)
    dth: sp.Symbol = sp.Symbol("dth", real=True)
    c1: sp.Symbol = sp.Symbol("c1", positive=True)
    c2: sp.Symbol = sp.Symbol("c2", positive=True)
    c3: sp.Symbol = sp.Symbol("c3", positive=True)
    c4: sp.Symbol = sp.Symbol("c4", positive=True)
    c5: sp.Symbol = sp.Symbol("c5", positive=True)
    c6: sp.Symbol = sp.Symbol("c6", positive=True)
    v0: sp.Symbol = sp.Symbol("v_0", real=True)
    w0: sp.Symbol = sp.Symbol("w_0", real=True)

    @property
    def pose_errors(self) -> tuple[sp.Symbol, ...]:
        """(e_x, e_y, e_th): the follower-frame formation errors (2)/(13)."""
        return (self.e_x, self.e_y, self.e_th)

    @property
    def velocity_errors(self) -> tuple[sp.Symbol, ...]:
        """(e_v, e_w): the velocity errors (24) of models whose velocities are states."""
        return (self.e_v, self.e_w)

    @property
    def gains(self) -> dict[str, sp.Symbol]:
        """Gain and parameter symbols of every registered model, by name (``c1``, ..., ``m``, ``j``)."""
        return {name: gain_symbol(name) for name in _GAIN_NAMES}

    def gain(self, name: str) -> sp.Symbol:
        """The pair's symbol of gain or parameter ``name`` (any identifier)."""
        return gain_symbol(name)

    def by_name(self) -> dict[str, sp.Symbol]:
        """Every symbol keyed by its printed name (used to read transcribed equations)."""
        return {s.name: s for s in (getattr(self, f) for f in self.__dataclass_fields__)}


PAIR = PairSymbols()
