"""Shared fixtures: the paper's set-ups and their claims (proved once per session)."""
from __future__ import annotations

import pytest

from formation_verify.proofs import prove
from formation_verify.spec import paper_spec


@pytest.fixture(scope="session")
def paper_claims():
    """{model: {claim id: Claim}} for the paper's Section 4 set-up."""
    return {m: {c.id: c for c in prove(paper_spec(m))} for m in ("kinematic", "dynamic")}


@pytest.fixture(autouse=True)
def _no_default_search(monkeypatch):
    """`certify` on the CLI runs the falsification search for a few seconds by default; the other CLI tests
    would each pay for it, so it is off here unless a test passes ``--search`` (tests/test_search.py)."""
    import formation_verify.defaults as defaults

    monkeypatch.setattr(defaults, "SEARCH_SECONDS", 0.0)
