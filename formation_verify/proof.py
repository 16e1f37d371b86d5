"""What the proof modules (``proofs/``) work with: the set-up under proof and claim helpers.

A :class:`ProofContext` binds one :class:`~formation_verify.spec.Spec` (formation
tree, offsets, gains, reference) to the symbolic stack of its model; each proof
module turns it into an ordered list of claims. The runner is
:func:`formation_verify.proofs.prove`.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Callable, Iterable, Sequence

import sympy as sp

from formation_verify.claims import CONDITIONAL, INCONCLUSIVE, REFUTED, VERIFIED, Check, Claim, identical
from formation_verify.models import RobotModel, get_model
from formation_verify.spec import Spec
from formation_verify.symbolic.stacked import Stack, SubstitutionClass, robot

__all__ = ["ProofContext", "rows_identical", "all_hold", "first_failing_class", "class_note"]


@dataclass(frozen=True)
class ProofContext:
    """One set-up under proof: the spec and the symbolic stack of its model."""

    spec: Spec

    @property
    def model(self) -> str:
        """The model's registered name."""
        return self.spec.model

    @property
    def robot_model(self) -> RobotModel:
        """The model's declaration."""
        return get_model(self.spec.model)

    @property
    def formation(self):
        return self.spec.formation

    @cached_property
    def stack(self) -> Stack:
        """The stacked closed loop with this formation's exact heading offsets (13c)."""
        f = self.spec.formation
        return Stack(f.leaders, self.model, {i: f.offset(i)[2] for i in range(1, f.n + 1)})

    def gain_values(self) -> dict[sp.Symbol, sp.Expr]:
        """robot(i).c*_i -> this spec's exact gain value."""
        g = self.spec.gains
        return {robot(i).gains[name]: g.of(name, i) for name in g.names for i in range(1, self.spec.robots + 1)}

    def gains_of(self, i: int) -> dict[str, sp.Expr]:
        """Robot i's exact gain values by name (``c1`` -> ...)."""
        g = self.spec.gains
        return {name: g.of(name, i) for name in g.names}

    @property
    def v0(self) -> sp.Expr:
        return self.spec.reference.v0_expr

    @property
    def w0(self) -> sp.Expr:
        return self.spec.reference.w0_expr


def all_hold(checks: Iterable[Check], *, label: str) -> Check:
    """Conjunction of checks: verified iff all are; the first failure names itself."""
    checks = list(checks)
    for c in checks:
        if c.verdict != VERIFIED:
            return Check(c.verdict if c.verdict != CONDITIONAL else INCONCLUSIVE,
                         f"{label}: {c.evidence}", residual=c.residual, condition=c.condition)
    return Check(VERIFIED, f"{label}: all {len(checks)} checks verified")


def first_failing_class(stack: Stack, holds: Callable[[SubstitutionClass], bool]) -> SubstitutionClass | None:
    """The first substitution class (by smallest robot) for which ``holds`` is false, or None.

    ``holds(cls)`` must decide a statement about *pair* expressions with the class's
    substitution applied (``cls.pair(e)``); see :func:`rows_identical` for why such a
    decision is the decision for every robot of the class.
    """
    for cls in stack.classes():
        if not holds(cls):
            return cls
    return None


def class_note(stack: Stack) -> str:
    """Evidence suffix: how many substitution classes the robots form."""
    k = len(stack.classes())
    return f" (decided once per substitution class: {k} class{'es' if k != 1 else ''})"


def rows_identical(stack: Stack, printed: Sequence[sp.Expr], derived: Sequence[sp.Expr], *, label: str,
                   free: Iterable[sp.Symbol] = ()) -> Check:
    """For every robot i: printed rows of robot i == derived rows of robot i.

    ``printed`` and ``derived`` are *pair* expressions (a printed block statement's
    rows from :mod:`formation_verify.blocks`, rows of the derived pair closed loop);
    robot i's rows are their images under robot i's renaming rho_i
    (:meth:`Stack.instantiate`). ``free`` are the pair symbols in which the identity
    must hold (their images are handed to :func:`~formation_verify.claims.identical`).

    Why one decision per substitution class suffices. rho_i = sigma_i o tau_c
    (:class:`~formation_verify.symbolic.stacked.SubstitutionClass`): tau_c substitutes the
    values that the robots of class c share (their exact heading offset dth; v_0, w_0 for
    v_L, w_L when the leader is R0), and sigma_i renames the remaining pair symbols
    one-to-one onto robot i's symbols, which carry the same assumptions and occur in no
    pair expression. For E = printed - derived, rho_i(E) = sigma_i(tau_c(E)). A renaming
    of variables that is one-to-one and keeps their domains maps an identity to an
    identity and a non-identity to a non-identity (sigma_i^-1 maps back, and a witness
    point maps to a witness point). Hence rho_i(E) == 0 for one robot of the class iff
    tau_c(E) == 0 iff rho_j(E) == 0 for every robot j of the class. Only the non-injective
    part (dth's value, the R0 leader) can make robots differ, and it is the class key.

    Fast path per class: tau_c(E) expands to 0. Otherwise the class's smallest robot gets
    the exact residual, condition and witness from ``identical``; the first class (by
    smallest robot) that fails names the first robot whose rows differ.
    """
    p, d = list(printed), list(derived)
    if len(p) != len(d):
        return Check(REFUTED, f"{label}: robot {stack.robots[0]} has {len(p)} printed rows but {len(d)} derived")
    free = tuple(free)
    failure: list[Check] = []

    def holds(cls: SubstitutionClass) -> bool:
        if all(sp.expand(cls.pair(a - b)) == 0 for a, b in zip(p, d)):
            return True
        i = cls.representative
        out = identical(sp.Matrix([stack.instantiate(a, i) for a in p]),
                        sp.Matrix([stack.instantiate(b, i) for b in d]),
                        free=[stack.instantiate(s, i) for s in free], label=f"{label}, robot {i}")
        if out.verdict == VERIFIED:
            return True
        failure.append(out)
        return False

    if first_failing_class(stack, holds) is not None:
        return failure[0]
    return Check(VERIFIED, f"{label}: printed - derived = 0 for all {stack.n} robots{class_note(stack)}")
