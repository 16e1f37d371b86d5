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
    from formation_verify.symbolic.stacked import Stack
    from formation_verify.symbolic.symbols import PAIR as P

    stack = Stack([0, 1, 2], "kinematic", {1: 0, 2: 0, 3: 0})
    good = Stack.pair_velocity_recursion

    def broken(self):
        out = dict(good(self))
        out[P.w] = out[P.w] + P.vL * P.e_th  # the leader's velocity leaks into every robot's own step
        return out

    assert sh.velocity_sum_induction(stack, "w").verdict == "verified"
    monkeypatch.setattr(Stack, "pair_velocity_recursion", broken)
    bad = sh.velocity_sum_induction(stack, "w")
    assert bad.verdict == "refuted" and "robot 1" in bad.evidence and "v_0" in bad.evidence


def test_heading_subsystem_depending_on_x1_breaks_the_cascade(monkeypatch):
    from formation_verify.proofs import _shared as sh
    from formation_verify.symbolic.stacked import Stack
    from formation_verify.symbolic.symbols import PAIR as P

    stack = Stack([0, 1], "kinematic", {1: 0, 2: 0})
    assert sh.cascade_check(stack).verdict == "verified"
    good = Stack.pair_closed_loop

    def broken(self):
        rows = dict(good(self))
        rows[P.e_th] = rows[P.e_th] + P.e_x  # f2 now sees x1
        return rows

    monkeypatch.setattr(Stack, "pair_closed_loop", broken)
    bad = sh.cascade_check(stack)
    assert bad.verdict == "refuted" and "robot 1" in bad.evidence


# ---------------------------------------------------------------- the substitution-class argument
def test_renaming_factors_through_the_substitution_class():
    """rho_i = sigma_i o tau_c, sigma_i one-to-one onto fresh symbols with the same assumptions."""
    import sympy as sp

    from formation_verify.symbolic.stacked import Stack
    from formation_verify.symbolic.symbols import PAIR as P

    stack = Stack([0, 1, 1, 0, 4, 2], "dynamic", {1: 0, 2: sp.Rational(3, 10), 3: 0, 4: 0, 5: sp.Rational(3, 10)})
    pair_symbols = set(P.by_name().values()) | set(P.gains.values())
    keys = [c.robots for c in stack.classes()]
    assert keys == [(1, 4), (2, 5), (3,), (6,)]  # (dth 0, R0), (3/10, not R0), (0, not R0), (dth symbolic)
    for i in stack.robots:
        cls = stack.class_of(i)
        assert i in cls.robots
        sigma = stack.robot_renaming(i)
        images = list(sigma.values())
        assert len(set(images)) == len(images)                 # one-to-one
        assert not set(images) & pair_symbols                   # fresh: no pair expression contains them
        for s, img in sigma.items():
            assert img.is_Symbol and img.assumptions0 == s.assumptions0
        for s in pair_symbols:
            assert stack.rename(cls.pair(s), i) == stack.instantiate(s, i), (i, s)


def _rows_identical_robot_by_robot(stack, printed, derived, free):
    """The definition, without the argument: the first robot whose instantiated rows differ."""
    import sympy as sp

    from formation_verify.claims import identical

    for i in stack.robots:
        p = sp.Matrix([stack.instantiate(e, i) for e in printed])
        d = sp.Matrix([stack.instantiate(e, i) for e in derived])
        if sp.expand(p - d) != sp.zeros(*p.shape) and \
                identical(p, d, free=[stack.instantiate(s, i) for s in free]).verdict != "verified":
            return i
    return None


@pytest.mark.parametrize("seed", range(5))
def test_class_decision_matches_robot_by_robot(seed):
    """On random trees and heading offsets, one decision per class finds exactly the robot a
    robot-by-robot check finds first (or none)."""
    import random

    import sympy as sp

    from formation_verify import blocks
    from formation_verify.proof import rows_identical
    from formation_verify.symbolic.stacked import Stack
    from formation_verify.symbolic.symbols import PAIR as P

    rng = random.Random(seed)
    n = 9
    leaders = [0] + [rng.randrange(0, i) for i in range(2, n + 1)]
    # robots before 3 + seed keep dth = 0, so the first one that differs is not robot 1 (seed 4: none does)
    dth = {i: rng.choice([0, 0, sp.Rational(1, 5), sp.Rational(-2, 7)]) if 2 + seed < i and seed < 4 else 0
           for i in range(1, n + 1)}
    first_offset = next((i for i in range(1, n + 1) if dth[i] != 0), None)
    stack = Stack(leaders, "kinematic", dth)
    cl = stack.pair_closed_loop()
    derived = [cl[P.e_x], cl[P.e_y]]
    free = (P.e_x, P.e_y, P.e_th, P.vL, P.wL, P.w0)
    f1_g = [a + b for a, b in zip(blocks.printed_rows("(20)"), blocks.printed_rows("(20)g"))]
    found = []
    for printed in (blocks.printed_rows("(17)"), f1_g):
        want = _rows_identical_robot_by_robot(stack, printed, derived, free)
        got = rows_identical(stack, printed, derived, label="x", free=free)
        if want is None:
            assert got.verdict == "verified", got.evidence
        else:
            assert got.verdict != "verified" and f"robot {want} " in got.evidence, (want, got.evidence)
        found.append(want)
    assert found == [first_offset] * 2  # the rows differ exactly where dth != 0


def test_one_robot_with_another_heading_offset_is_caught():
    """Nine robots of a ten-robot chain share a class; the one with dth != 0 is named."""
    offsets = [[0, 0, 0]] * 6 + [[1, 0, "1/4"]] + [[0, 0, 0]] * 3
    for model, gains in (("kinematic", {"c1": 2, "c2": 5}), ("dynamic", {"c3": 12, "c4": 5, "c5": 10, "c6": 10})):
        f = Formation.from_lists(list(range(10)), offsets)
        claims = {c.id: c for c in prove(_spec(model, robots=10, formation=f,
                                               gains=Gains.from_user(gains, 10, model)))}
        prefix = "P31" if model == "kinematic" else "P32"
        vanish = claims[f"{prefix}.A2-vanish"]
        assert vanish.verdict == "conditional" and "robot 7" in vanish.evidence
        growth = claims[f"{prefix}.A2-growth"]
        rows = 2 if model == "kinematic" else 3
        assert growth.verdict == "inconclusive" and f"row {6 * rows} " in growth.evidence and "e_7th" in growth.evidence
        if model == "kinematic":
            c17 = claims["P31.eq17-18"]
            assert c17.verdict == "refuted" and "robot 7 " in c17.evidence


def test_an_entry_wrong_only_off_the_root_is_caught(monkeypatch):
    """A printed W read as w_0 is right for R0's followers (w_L = w_0) and wrong for the others:
    the class key (leader R0 or not) keeps them apart."""
    broken = copy.deepcopy(paper.BLOCKS)
    broken["(17)"]["W"] = "w_0"
    monkeypatch.setattr(paper, "BLOCKS", broken)
    from formation_verify import blocks
    monkeypatch.setattr(blocks, "BLOCKS", broken)
    star = Formation.from_lists([0, 0, 0], [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    claims = {c.id: c for c in prove(_spec("kinematic", robots=3, formation=star,
                                           gains=Gains.from_user({"c1": 2, "c2": 5}, 3, "kinematic")))}
    assert claims["P31.eq17-18"].verdict == "verified"
    tree = Formation.from_lists([0, 0, 2], [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    claims = {c.id: c for c in prove(_spec("kinematic", robots=3, formation=tree,
                                           gains=Gains.from_user({"c1": 2, "c2": 5}, 3, "kinematic")))}
    c = claims["P31.eq17-18"]
    assert c.verdict != "verified" and "robot 3 " in c.evidence


def test_growth_bound_matches_the_robot_by_robot_table():
    """The one-pass majorant equals bound_table + majorize of every robot's rows (the definition)."""
    import sympy as sp

    from formation_verify.bounds import growth_bound
    from formation_verify.proof import ProofContext
    from formation_verify.symbolic.cascade import bound_table, deviation_rows, growth_majorant

    for model, gains in (("kinematic", {"c1": [2, 3, 1, 2, 2, 3], "c2": [5, 4, 5, 1, 5, 4]}),
                         ("dynamic", {"c3": [12, 1, 3, 1, 2, 17], "c4": 5, "c5": 10, "c6": [10, 3, 3, 3, 3, 3]})):
        f = Formation.from_lists([0, 1, 1, 2, 0, 5], [[0, 0, 0]] * 6)
        ctx = ProofContext(_spec(model, robots=6, formation=f, gains=Gains.from_user(gains, 6, model)))
        values = ctx.gain_values()
        table = bound_table(ctx.stack, values)
        rows = [sp.expand(d.xreplace(values)) for i in ctx.stack.robots for d in deviation_rows(ctx.stack, i)]
        _, th1, th2 = growth_bound(rows, table)
        gm = growth_majorant(ctx.stack, ctx.gains_of)
        assert gm.failed is None
        from formation_verify.bounds import theta_check
        _, t1, t2 = theta_check(gm.total)
        assert sp.expand(t1 - th1) == 0 and sp.expand(t2 - th2) == 0 and th2 != 0


def test_printed_sum_is_path_sum_names_the_first_robot_off_the_chain():
    from formation_verify.proofs import _shared as sh

    f = Formation.from_lists([0, 1, 2, 1, 4], [[0, 0, 0]] * 5)
    c = sh.printed_sum_is_path_sum(f)
    brute = next(i for i in range(1, 6) if f.path_to_root(i) != tuple(range(1, i + 1)))
    assert c.verdict == "refuted" and c.evidence.startswith(f"robot {brute}:")
    assert sh.printed_sum_is_path_sum(Formation.chain(7)).verdict == "verified"


def test_necessity_check_rejects_a_system_that_decays_without_excitation(monkeypatch):
    import sympy as sp

    from formation_verify.proofs import _shared as sh
    from formation_verify.symbolic.symbols import PAIR as P

    assert sh.necessity_check("kinematic").verdict == "verified"
    damped = {P.e_x: -P.c2 * P.e_x + P.w0 * P.e_y, P.e_y: -P.w0 * P.e_x - P.e_y}  # e_y damped: no PE needed
    monkeypatch.setattr(sh, "pair_f1", lambda model: damped)  # the f1 the checker reads
    assert sh.necessity_check("kinematic").verdict == "refuted"


def test_psi_that_does_not_vanish_at_zero_heading_is_rejected(monkeypatch):
    broken = copy.deepcopy(paper.BLOCKS)
    broken["(18)"]["blocks"] = ("c1*e_th*e_y + v_L*cos(e_th)", "-c1*e_th*e_x + v_L*sin(e_th)")  # "- 1" dropped
    monkeypatch.setattr(paper, "BLOCKS", broken)
    from formation_verify import blocks
    monkeypatch.setattr(blocks, "BLOCKS", broken)
    from formation_verify.proofs import _shared as sh
    from formation_verify.symbolic.stacked import Stack

    stack = Stack([0, 1, 2], "kinematic", {1: 0, 2: 0, 3: 0})
    c = sh.psi_vanishes(stack, blocks.psi_rows("(18)"), name="Psi", label="Psi(t, e_x, e_y, 0)")
    assert c.verdict != "verified" and "robot 1" in c.evidence


@pytest.mark.slow
def test_dynamic_sigma1_with_a_periodic_reference_is_proved_by_its_certificate(monkeypatch):
    """Issue 9 item 4: Theorem 2.1 fails for (32); the exact decay-rate certificate proves Sigma1's UGES."""
    from formation_verify.certification.subsystem import Outcome, Selection
    from formation_verify.proofs import prove, theorem_6_1
    from formation_verify.spec import spec_from_dict

    spec = spec_from_dict({"model": "dynamic", "robots": 2, "gains": {"c3": 12, "c4": 5, "c5": 10, "c6": 10},
                           "reference": {"v0": "15", "w0": "3*sin(t)"}})
    ids = {c.id: c for c in prove(spec)}
    assert ids["T61.P32-hypotheses"].verdict == "verified", ids["T61.P32-hypotheses"].evidence
    assert all(c.decided for c in ids.values())
    # broken: without a certificate (the selection finds none) Sigma1 is not proved
    monkeypatch.setattr(theorem_6_1, "select_certificate",
                        lambda *a, **k: Selection(None, "planted: no certificate", Outcome.SOLVER_FAILED))
    bad = {c.id: c for c in prove(spec)}
    assert bad["T61.P32-hypotheses"].verdict == "inconclusive"
    assert "planted: no certificate" in bad["T61.P32-hypotheses"].evidence
