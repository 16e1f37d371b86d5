"""Shared fixtures: the paper's set-ups and their claims (proved once per session)."""
from __future__ import annotations

import pytest

from formation_verify.proofs import prove
from formation_verify.spec import paper_spec


@pytest.fixture(scope="session")
def paper_claims():
    """{model: {claim id: Claim}} for the paper's Section 4 set-up."""
    return {m: {c.id: c for c in prove(paper_spec(m))} for m in ("kinematic", "dynamic")}
