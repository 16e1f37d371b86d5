"""The paper's arguments as ordered claim lists, one module per result, and their runner.

Each module exposes ``RESULT`` (what it proves), either ``MODELS`` (the declarations of
the models whose set-up it concerns) or ``applies(model)``, and ``claims(ctx, earlier)``
returning its claims in the order the proof reads; ``earlier`` maps the ids of the claims
proved before it to the claims. :func:`prove` runs them on a set-up. Installed as
``formation_verify.proofs``.
"""
from __future__ import annotations

from typing import Sequence

from formation_verify.claims import Claim
from formation_verify.models import RobotModel
from formation_verify.proof import ProofContext
from formation_verify.proofs import (
    cascade_hypotheses, leader_tracking, proposition_3_1, proposition_3_2, theorem_2_1, theorem_6_1,
)
from formation_verify.spec import Spec

MODULES = (leader_tracking, theorem_2_1, proposition_3_1, proposition_3_2, theorem_6_1, cascade_hypotheses)

__all__ = ["MODULES", "prove", "applies", "leader_tracking", "theorem_2_1", "proposition_3_1",
           "proposition_3_2", "theorem_6_1", "cascade_hypotheses"]


def applies(module, model: RobotModel) -> bool:
    """Whether a proof module concerns ``model``."""
    if hasattr(module, "applies"):
        return bool(module.applies(model))
    return model in module.MODELS


def prove(spec: Spec, *, modules: Sequence | None = None) -> list[Claim]:
    """All claims of the proofs that concern the spec's model, in the order of the paper."""
    ctx = ProofContext(spec)
    out: list[Claim] = []
    seen: set[str] = set()
    for module in modules or MODULES:
        if not applies(module, ctx.robot_model):
            continue
        # later results (Theorem 6.1's hypotheses) cite the claims proved before them
        for c in module.claims(ctx, {c.id: c for c in out}):
            if c.id not in seen:
                seen.add(c.id)
                out.append(c)
    return out
