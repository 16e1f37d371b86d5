"""The paper's arguments as ordered claim lists, one module per result.

Each module exposes ``RESULT`` (what it proves), ``MODELS`` (which model's set-up it
concerns) and ``claims(ctx, earlier)`` returning its claims in the order the proof
reads; ``earlier`` maps the ids of the claims proved before it to the claims.
Installed as ``formation_verify.proofs``.
"""
from formation_verify.proofs import (  # noqa: F401
    leader_tracking, proposition_3_1, proposition_3_2, theorem_2_1, theorem_6_1,
)

MODULES = (leader_tracking, theorem_2_1, proposition_3_1, proposition_3_2, theorem_6_1)

__all__ = ["MODULES", "leader_tracking", "theorem_2_1", "proposition_3_1", "proposition_3_2", "theorem_6_1"]
