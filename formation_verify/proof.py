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

from formation_verify.claims import INCONCLUSIVE, REFUTED, VERIFIED, Check, Claim, identical
from formation_verify.models import RobotModel, get_model
from formation_verify.spec import Spec
from formation_verify.symbolic.stacked import Stack, robot

__all__ = ["ProofContext", "rows_identical", "all_hold"]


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
            return Check(c.verdict if c.verdict != "conditional" else INCONCLUSIVE,
                         f"{label}: {c.evidence}", residual=c.residual, condition=c.condition)
    return Check(VERIFIED, f"{label}: all {len(checks)} checks verified")


def rows_identical(stack: Stack, printed: Callable[[int], Sequence[sp.Expr]],
                   derived: Callable[[int], Sequence[sp.Expr]], *, label: str,
                   free_of: Callable[[int], Iterable[sp.Symbol]] = lambda i: ()) -> Check:
    """Robot by robot: the printed rows equal the derived rows.

    Fast path: the expanded difference is exactly 0. The first robot whose rows do
    not cancel is handed to :func:`~formation_verify.claims.identical` for the
    exact residual, condition and witness.
    """
    for i in stack.robots:
        p, d = list(printed(i)), list(derived(i))
        if len(p) != len(d):
            return Check(REFUTED, f"{label}: robot {i} has {len(p)} printed rows but {len(d)} derived")
        if all(sp.expand(a - b) == 0 for a, b in zip(p, d)):
            continue
        out = identical(sp.Matrix(p), sp.Matrix(d), free=list(free_of(i)), label=f"{label}, robot {i}")
        if out.verdict != VERIFIED:
            return out
    return Check(VERIFIED, f"{label}: printed - derived = 0 for all {stack.n} robots")
