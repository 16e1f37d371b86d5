"""What a robot model declares: the body, the plant's derivative rules, the controller.

A :class:`RobotModel` is a *declaration*: every layer of the toolkit (the symbolic
derivation, the proofs, the numeric code, the simulation, the C export, the certificates)
reads what it needs from it instead of branching on a model's name. The paper's two
models, the kinematic unicycle (1) with controller (15) and the force-controlled unicycle
(22) with controller (26), are the two entries registered in
:mod:`formation_verify.models.paper`; a user's model is one more subclass registered
with :func:`formation_verify.models.register_model`.

The family covered is that of the paper: a unicycle body (global pose x, y, th, eq. (1))
whose formation errors are (13) rotated by (2); the plant may add velocity states
(v, w), and then the velocity errors (24) ``e_v = v - v_L``, ``e_w = w - w_L`` join the
error state. The cascade split (4) of the closed loop is declared (``x1``, ``x2``) and
checked, never assumed, by the proofs and the certificates.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping

import sympy as sp

from formation_verify.symbolic.symbols import PAIR, t

__all__ = ["Unicycle", "unicycle", "RobotModel"]


@dataclass(frozen=True)
class Unicycle:
    """One unicycle body with global pose (x, y, th) and velocities (v, w) as functions of t."""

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

    @property
    def pose(self) -> tuple[sp.Function, sp.Function, sp.Function]:
        return (self.x, self.y, self.th)

    @property
    def velocities(self) -> tuple[sp.Function, sp.Function]:
        return (self.v, self.w)


def unicycle(name: str) -> Unicycle:
    """A unicycle whose pose and velocities are undetermined functions of time."""
    f = lambda s: sp.Function(f"{s}_{name}", real=True)(t)  # noqa: E731
    return Unicycle(name, f("x"), f("y"), f("th"), f("v"), f("w"))


@dataclass(frozen=True, eq=False)
class RobotModel(ABC):
    """Declaration of one closed loop: plant, controller, gains, cascade split, equation labels.

    Attributes
    ----------
    name : str
        Registry key, written in configs (``model = "..."``) and certificates.
    title : str
        One line for reports.
    gains : tuple of str
        Controller gains, one value per robot, required positive (Propositions 3.1/3.2).
    parameters : mapping of str to int
        Physical parameters (e.g. mass ``m`` and inertia ``j`` of (22d-e)) with defaults.
    inputs : tuple of sympy.Symbol
        What the controller commands, as pair symbols: ``(PAIR.v, PAIR.w)`` when the plant
        takes velocities, ``(PAIR.u1, PAIR.u2)`` when it takes forces.
    velocity_states : bool
        Whether v, w are states of the plant (then the velocity errors (24) are error states).
    x1, x2 : tuple of sympy.Symbol
        The declared cascade split (4) of the pair's error state: x1 the "nominal" part whose
        dynamics at x2 = 0 must be linear in x1 and affine in w_0, x2 the "heading" part whose
        dynamics must not depend on x1. Both are *checked* on the derivation.
    equations : mapping of str to str
        The paper's equation labels (or the user's own) for the pieces: ``plant``,
        ``controller``, ``open_loop``, ``closed_loop``, ``recursion``, ``nominal``,
        ``heading``; cited in docstrings, claims and certificates.
    open_loop_refs, closed_loop_refs : tuple of str
        Equations a derivation of the open/closed loop cites.
    paper_result : str or None
        The paper's result about this model (``"Proposition 3.1"``); None for a user's model,
        which the generic cascade argument (``proofs/cascade_hypotheses``) covers instead.
    """

    name: str
    title: str
    gains: tuple[str, ...]
    inputs: tuple[sp.Symbol, ...]
    x1: tuple[sp.Symbol, ...]
    x2: tuple[sp.Symbol, ...]
    equations: Mapping[str, str]
    parameters: Mapping[str, int] = field(default_factory=dict)
    velocity_states: bool = False
    open_loop_refs: tuple[str, ...] = ()
    closed_loop_refs: tuple[str, ...] = ()
    paper_result: str | None = None

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise ValueError(f"model name must be an identifier, got {self.name!r}")
        names = list(self.gains) + list(self.parameters)
        if len(set(names)) != len(names) or not all(n.isidentifier() for n in names):
            raise ValueError(f"model {self.name}: gain and parameter names must be distinct identifiers")
        if set(self.x1) & set(self.x2) or set(self.x1) | set(self.x2) != set(self.error_state):
            raise ValueError(f"model {self.name}: x1 and x2 must partition the error state "
                             f"{[str(s) for s in self.error_state]}")
        object.__setattr__(self, "equations", MappingProxyType(dict(self.equations)))
        object.__setattr__(self, "parameters", MappingProxyType(dict(self.parameters)))

    # -- what every model supplies ------------------------------------------------------
    @abstractmethod
    def plant_rules(self, body: Unicycle) -> dict[sp.Expr, sp.Expr]:
        """Derivative rules of the body's states (pose, and v, w if they are states).

        Inputs appear as the pair symbols :attr:`inputs` (when the inputs are the velocities
        v, w themselves, the rules are the kinematics (1) of ``body.v``, ``body.w``), and
        parameters as ``PAIR.gain(name)``.
        """

    @abstractmethod
    def controller(self) -> dict[sp.Symbol, sp.Expr]:
        """The control law: input symbol -> expression in the pair symbols.

        Available: the errors :attr:`error_state`, the leader's velocities ``PAIR.vL``,
        ``PAIR.wL`` (and accelerations ``PAIR.vL_dot``, ``PAIR.wL_dot``), the gains and
        parameters ``PAIR.gain(name)``.
        """

    # -- derived from the declaration -----------------------------------------------------
    @property
    def error_state(self) -> tuple[sp.Symbol, ...]:
        """(e_x, e_y, e_th) of (2)/(13), followed by (e_v, e_w) of (24) if v, w are states."""
        return PAIR.pose_errors + (PAIR.velocity_errors if self.velocity_states else ())

    @property
    def plant_state(self) -> tuple[str, ...]:
        """Names of one robot's global state: the pose, then v, w if they are states."""
        return ("x", "y", "th") + (("v", "w") if self.velocity_states else ())

    @property
    def all_gains(self) -> tuple[str, ...]:
        """Gain names, then parameter names: the per-robot constants of the loop."""
        return tuple(self.gains) + tuple(self.parameters)

    @property
    def uses_leader_acceleration(self) -> bool:
        """Whether the controller reads the leader's accelerations v'_L, w'_L (as (26) does)."""
        law = self.controller()
        return any(e.has(PAIR.vL_dot) or e.has(PAIR.wL_dot) for e in law.values())

    def velocity_recursion(self) -> dict[sp.Symbol, sp.Expr]:
        """Robot i's velocities in terms of its leader's and its own errors: (15) or (24).

        When v, w are the inputs this is the controller itself; when they are states it is
        the definition (24) of the velocity errors solved for v_i, w_i.
        """
        if self.velocity_states:
            return {PAIR.v: PAIR.vL + PAIR.e_v, PAIR.w: PAIR.wL + PAIR.e_w}
        law = self.controller()
        return {PAIR.v: law[PAIR.v], PAIR.w: law[PAIR.w]}

    def gain_symbols(self) -> dict[str, sp.Symbol]:
        """Pair symbol of every gain and parameter, by name."""
        return {name: PAIR.gain(name) for name in self.all_gains}

    def paper_gains(self, n: int) -> dict[str, object] | None:
        """The paper's gains for ``n`` robots (a ``[gains]`` table), or None if the paper has none."""
        return None

    def __repr__(self) -> str:
        return f"<RobotModel {self.name}: {self.title}>"
