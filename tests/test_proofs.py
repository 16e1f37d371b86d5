"""The paper's proofs: verdicts on the paper's set-up, and proof steps that must fail on broken input."""
from __future__ import annotations

import copy

import pytest

from formation_verify import paper
from formation_verify.proofs import prove
from formation_verify.spec import Formation, Gains, Reference, Spec, chain_spec, paper_spec

FINDINGS = {
    "kinematic": {"P31.eq14": "conditional", "P31.eq16": "conditional", "T21.dimensions": "conditional",
                  "T61.statement": "refuted", "T61.P31-conclusion": "refuted"},
    "dynamic": {"T21.dimensions": "conditional", "P32.eq25": "conditional", "P32.eq27": "conditional", "P32.eq28-29": "refuted",
                "P32.g": "refuted", "P32.eq33-dV": "conditional", "T21.at-32": "refuted",
                "T21.32-constant": "conditional", "T61.statement": "refuted", "T61.P32-conclusion": "refuted"},
}


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_every_claim_decided_and_findings_as_expected(paper_claims, model):
    claims = paper_claims[model]
    assert all(c.decided for c in claims.values()), [c.id for c in claims.values() if not c.decided]
    for cid, verdict in FINDINGS[model].items():
        assert claims[cid].verdict == verdict, (cid, claims[cid].evidence)
        assert claims[cid].correction_verified is True
    others = {cid: c.verdict for cid, c in claims.items() if cid not in FINDINGS[model]}
    assert set(others.values()) == {"verified"}, others


def test_dynamic_lyapunov_condition_is_c3_equal_one(paper_claims):
    c = paper_claims["dynamic"]["P32.eq33-dV"]
    assert "c3 = 1" in c.condition
    assert "e_x*e_y*w_0" in c.residual


def test_psi2_finding_shows_the_swapped_rows(paper_claims):
    c = paper_claims["dynamic"]["P32.eq28-29"]
    assert "v_0*sin(e_1th)" in c.residual


def test_growth_bound_is_explicit(paper_claims):
    c = paper_claims["kinematic"]["P31.A2-growth"]
    assert c.verdict == "verified"
    from formation_verify.bounds import S
    th1, th2 = c.expressions["theta1"], c.expressions["theta2"]
    assert th1.subs(S, 0) == 0 and th2.free_symbols  # theta2 grows with |x2|: not a constant


def test_swapped_block_in_a_printed_grid_is_refuted(monkeypatch):
    broken = copy.deepcopy(paper.BLOCKS)
    broken["(17)"]["grid"] = (("-W", "-c2"), ("W", "0"))  # blocks swapped
    monkeypatch.setattr(paper, "BLOCKS", broken)
    from formation_verify import blocks
    monkeypatch.setattr(blocks, "BLOCKS", broken)
    claims = {c.id: c for c in prove(paper_spec("kinematic"))}
    assert claims["P31.eq17-18"].verdict == "refuted"


def test_wrong_sign_in_a_transcription_is_refuted(monkeypatch):
    entry = paper.PRINTED["(16c)"]
    monkeypatch.setitem(paper.PRINTED, "(16c)", paper.Printed(entry.number, entry.text, "c1*e_th"))
    claims = {c.id: c for c in prove(paper_spec("kinematic"))}
    assert claims["P31.eq16"].verdict == "refuted"


def _spec(model, **changes):
    base = paper_spec(model)
    fields = dict(model=base.model, robots=base.robots, reference=base.reference, gains=base.gains,
                  formation=base.formation, source="test")
    fields.update(changes)
    return Spec(**fields)


def test_heading_offset_breaks_the_printed_stacked_form():
    f = Formation.from_lists([0, 1, 2, 3, 4], [[0, 0, 0], [1, 0, 0.3], [0, -1, 0], [0, 1, 0], [0, 2, 0]])
    claims = {c.id: c for c in prove(_spec("kinematic", formation=f))}
    assert claims["P31.heading-offsets"].verdict == "refuted"
    assert claims["P31.eq17-18"].verdict in ("refuted", "conditional")
    assert claims["P31.A2-vanish"].verdict != "verified"  # g(t, x1, 0) != 0: not a cascade


def test_nonpositive_gain_and_non_pe_reference_fail_the_hypotheses():
    g = Gains.from_user({"c1": [2, 2, -1, 2, 2], "c2": 5}, 5, "kinematic")
    claims = {c.id: c for c in prove(_spec("kinematic", gains=g, reference=Reference("15", "exp(-t)")))}
    assert claims["P31.gains"].verdict == "refuted"
    assert claims["P31.eq11"].verdict == "refuted"
    assert not claims["P31.gains"].decided


def test_tree_with_branches():
    f = Formation.from_lists([0, 1, 1, 2, 3], [[0, 0, 0]] * 5)
    claims = {c.id: c for c in prove(_spec("dynamic", formation=f))}
    assert claims["P32.sum-w"].verdict == "refuted"           # printed j = 1..i is not the path
    assert claims["P32.sum-w"].correction_verified is True     # the path sum is
    assert claims["P32.eq30"].verdict == "verified"
    assert claims["P32.A2-growth"].verdict == "verified"


def test_chain_of_many_robots_scales():
    claims = prove(chain_spec(40, "dynamic"))
    assert all(c.decided for c in claims)


def test_broken_velocity_recursion_is_refuted(monkeypatch):
    """The induction behind the printed sums fails if a robot's increment uses another robot's state."""
    from formation_verify.proofs import _shared as sh
    from formation_verify.symbolic.stacked import Stack, robot

    stack = Stack([0, 1, 2], "kinematic", {1: 0, 2: 0, 3: 0})
    good = Stack.velocity_definition

    def broken(self, i):
        out = dict(good(self, i))
        if i == 3:
            out[robot(3).w] = out[robot(3).w] + robot(1).e_th  # robot 1's error leaks into robot 3's step
        return out

    assert sh.velocity_sum_induction(stack, "w").verdict == "verified"
    monkeypatch.setattr(Stack, "velocity_definition", broken)
    assert sh.velocity_sum_induction(stack, "w").verdict == "refuted"


def test_heading_subsystem_depending_on_x1_breaks_the_cascade(monkeypatch):
    from formation_verify.proofs import _shared as sh
    from formation_verify.symbolic.stacked import Stack, robot

    stack = Stack([0, 1], "kinematic", {1: 0, 2: 0})
    assert sh.cascade_check(stack).verdict == "verified"
    good = Stack.closed_loop

    def broken(self, i):
        rows = dict(good(self, i))
        rows[robot(i).e_th] = rows[robot(i).e_th] + robot(1).e_x  # f2 now sees x1
        return rows

    monkeypatch.setattr(Stack, "closed_loop", broken)
    assert sh.cascade_check(stack).verdict == "refuted"


def test_necessity_check_rejects_a_system_that_decays_without_excitation(monkeypatch):
    import sympy as sp

    from formation_verify.proofs import _shared as sh
    from formation_verify.symbolic.symbols import PAIR as P

    assert sh.necessity_check("kinematic").verdict == "verified"
    damped = {P.e_x: -P.c2 * P.e_x + P.w0 * P.e_y, P.e_y: -P.w0 * P.e_x - P.e_y}  # e_y damped: no PE needed
    monkeypatch.setattr(sh, "pair_f1", lambda model: damped)  # the f1 the checker reads
    assert sh.necessity_check("kinematic").verdict == "refuted"
