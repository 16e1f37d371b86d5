"""Every generic check decides correct inputs and rejects deliberately broken ones."""
from __future__ import annotations

import dataclasses
import json

import pytest
import sympy as sp

from formation_verify.bounds import B_MU, R, S, growth_bound, monotone_nonnegative, superlinear_witness, trig_lemmas
from formation_verify.claims import (REFUTED, VERDICTS, VERIFIED, BoundCheck, Check, GrowthCheck, Verdict, claim,
                                     hurwitz, identical, independent_of, negative_definite, negative_semidefinite,
                                     positive_definite, vanishes)
from formation_verify.lyapunov import quadratic_constants
from formation_verify.certification.reference import persistently_exciting, sup_bound
from formation_verify.symbolic.symbols import PAIR as P, t

x, y, th = P.e_x, P.e_y, P.e_th


def test_identical_verified_and_wrong_sign_refuted():
    assert identical(sp.sin(th + P.dth), sp.sin(th) * sp.cos(P.dth) + sp.cos(th) * sp.sin(P.dth)).verdict == "verified"
    bad = identical(-P.c2 * x + P.w0 * y, P.c2 * x + P.w0 * y, free=[x, y, P.w0])
    assert bad.verdict == "refuted" and bad.witness is not None


def test_identical_missing_term_refuted():
    out = identical(P.w0 * y - P.c2 * x, P.w0 * y - P.c2 * x + P.c1 * th * y, free=[x, y, th, P.w0])
    # it would hold only for c1 = 0, which the positive gain c1 cannot be
    assert out.verdict == "refuted" and "no admissible solution" in out.evidence
    assert identical(P.w0 * y, P.w0 * y + 2 * th * y, free=[y, th, P.w0]).verdict == "refuted"


def test_identical_condition_is_exact():
    out = identical(P.w0 * x * y * (P.c3 - 1), 0, free=[x, y, P.w0])
    assert out.verdict == "conditional" and "c3 = 1" in out.condition


def test_identical_shape_mismatch_refuted():
    assert identical(sp.Matrix([[1, 2]]), sp.Matrix([[1], [2]])).verdict == "refuted"


def test_independent_of():
    assert independent_of(-P.c1 * th, [x, y]).verdict == "verified"
    assert independent_of(-P.c1 * th + 0 * x + x * y, [x, y]).verdict == "refuted"


def test_vanishes():
    psi = sp.Matrix([P.c1 * th * y + P.v0 * (sp.cos(th) - 1), -P.c1 * th * x + P.v0 * sp.sin(th)])
    assert vanishes(psi, {th: 0}).verdict == "verified"
    assert vanishes(psi + sp.Matrix([P.v0, 0]), {th: 0}).verdict == "refuted"


def test_definiteness_checks():
    assert positive_definite(sp.diag(P.c3, 1)).verdict == "verified"
    assert positive_definite(sp.diag(P.c3, -1)).verdict == "refuted"
    assert positive_definite(sp.Matrix([[1, 2], [0, 1]])).verdict == "refuted"  # not symmetric
    assert negative_definite(sp.Matrix([[-2 * P.c2]])).verdict == "verified"
    assert negative_definite(sp.Matrix([[2 * P.c2]])).verdict == "refuted"
    assert negative_semidefinite(sp.diag(0, -2 * P.c4)).verdict == "verified"
    assert negative_semidefinite(sp.diag(1, -2 * P.c4)).verdict == "refuted"


def test_hurwitz():
    assert hurwitz(sp.Matrix([[0, -1], [P.c5, -P.c6]])).verdict == "verified"
    assert hurwitz(sp.Matrix([[0, 1], [P.c5, -P.c6]])).verdict == "refuted"   # sign flipped
    assert hurwitz(sp.Matrix([[0, -1, P.w0], [P.c3, -P.c4, 0], [-P.w0, 0, 0]])).verdict == "conditional"


def test_trig_lemmas_and_a_false_lemma():
    assert all(c.verdict == "verified" for _, c in trig_lemmas())
    z = sp.Symbol("z", real=True)
    assert monotone_nonnegative(z / 2 - sp.sin(z), z, label="false").verdict == "refuted"


def test_growth_bound_linear_superlinear_and_nonvanishing():
    K, Sn = sp.symbols("K_1 S_1", real=True)
    table = {x: R, y: R, th: S, K: S, Sn: S, P.v0: B_MU}
    ok, th1, th2 = growth_bound([P.c1 * th * y + P.v0 * K, -P.c1 * th * x + P.v0 * Sn], table | {P.c1: 1})
    assert ok.verdict == "verified" and th1 == 2 * B_MU * S and th2 == 2 * S
    sup, _, _ = growth_bound([th * y**2], table)
    assert sup.verdict == "inconclusive"
    assert superlinear_witness([th * y**2], [x, y], [th]).verdict == "refuted"
    bad, _, _ = growth_bound([P.v0 + th * y], table)       # g does not vanish at x2 = 0
    assert bad.verdict == "refuted"


def test_quadratic_constants():
    assert quadratic_constants([1, 1], 2, 1, 1).verdict == "verified"
    assert quadratic_constants([1, 1], 1, 1, 1).verdict == "refuted"          # c1 too small
    assert quadratic_constants([17, 1, 1], 34, 1, 1).verdict == "refuted"     # c2 too small
    assert quadratic_constants([17, 1, 1], 34, 17, 1).verdict == "verified"


@pytest.mark.parametrize("w0, verdict", [("3", "verified"), ("3*sin(t)", "verified"), ("0", "refuted"),
                                         ("exp(-t)", "refuted"), ("1/(1+t)", "refuted")])
def test_persistency_of_excitation(w0, verdict):
    from formation_verify.expr import parse_expression
    assert persistently_exciting(parse_expression(w0, key="w0"), t)[0].verdict == verdict


def test_sup_bound():
    assert sup_bound(3 * sp.sin(t), t, label="w0")[0].verdict == "verified"
    assert sup_bound(t, t, label="w0")[0].verdict == "refuted"


def test_claim_without_correction_is_not_decided():
    c = claim("x", ["(1)"], "s", Check("refuted", "no"))
    assert c.verdict == "refuted" and not c.decided
    c = claim("x", ["(1)"], "s", Check("refuted", "no"), correction="fix", correction_check=Check("refuted", "still no"))
    assert c.verdict == "refuted" and not c.decided
    c = claim("x", ["(1)"], "s", Check("refuted", "no"), correction="fix", correction_check=Check("verified", "ok"))
    assert c.decided


def test_quadratic_constants_sharp_boundary():
    """(36) is decided at the sharp constant (M + m)/sqrt(M m) (Kantorovich): just inside passes, just outside fails."""
    sharp = sp.Integer(18) / sp.sqrt(17)
    assert quadratic_constants([17, 1], sharp, 17, 1).verdict == "verified"
    assert quadratic_constants([17, 1], sharp - sp.Rational(1, 10**6), 17, 1).verdict == "refuted"
    assert quadratic_constants([17, 1], sharp, 17 - sp.Rational(1, 10**6), 1).verdict == "refuted"


def test_verdict_is_a_string_valued_enum_that_prints_and_serializes_as_its_value():
    assert VERIFIED is Verdict.VERIFIED and VERDICTS == tuple(Verdict)
    assert [v.value for v in Verdict] == ["verified", "refuted", "conditional", "inconclusive"]
    for v in Verdict:
        assert v == v.value and str(v) == v.value and f"{v}" == v.value and f"[{v:>12}]" == f"[{v.value:>12}]"
        assert json.dumps({"v": v}) == json.dumps({"v": v.value}) and hash(v) == hash(v.value)
    assert Verdict("refuted") is REFUTED


def test_check_is_frozen_and_coerces_its_verdict():
    c = Check("verified", "ok")
    assert c.verdict is Verdict.VERIFIED and c.holds
    assert Check(REFUTED, "no").verdict is Verdict.REFUTED and not Check(REFUTED, "no").holds
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.verdict = REFUTED
    with pytest.raises(ValueError, match="unknown verdict 'proved'"):
        Check("proved", "a verdict that does not exist")
    with pytest.raises(ValueError, match="unknown verdict"):
        Check("Verified", "case matters: the value is the spelling")


def test_claim_coerces_its_verdict_and_writes_plain_strings():
    c = claim("x", ["(1)"], "s", Check("verified", "ok"))
    assert c.verdict is Verdict.VERIFIED
    doc = c.as_json()
    assert type(doc["verdict"]) is str and doc["verdict"] == "verified"
    with pytest.raises(ValueError, match="claim y: unknown verdict 'maybe'"):
        dataclasses.replace(c, id="y", verdict="maybe")


def test_bound_check_carries_its_bound_exactly_when_verified():
    ok = BoundCheck(VERIFIED, "sup|w0| <= 3", bound=sp.Integer(3))
    assert isinstance(ok, Check) and ok.holds and ok.bound == 3
    assert BoundCheck(REFUTED, "unbounded").bound is None
    with pytest.raises(ValueError, match="must carry a bound"):
        BoundCheck(VERIFIED, "a verified bound without its value")
    with pytest.raises(ValueError, match="cannot carry a bound"):
        BoundCheck(REFUTED, "a refuted bound with a value", bound=sp.Integer(3))


def test_growth_check_carries_theta1_theta2_and_a_stable_superlinear_flag():
    ok = GrowthCheck(VERIFIED, "(38) holds", theta1=2 * B_MU * S, theta2=2 * S)
    assert ok.holds and (ok.theta1, ok.theta2) == (2 * B_MU * S, 2 * S) and not ok.superlinear
    sup = GrowthCheck("inconclusive", "degree 2 in x2", superlinear=True)
    assert sup.superlinear and sup.theta1 is None
    with pytest.raises(ValueError, match="must carry theta1 and theta2"):
        GrowthCheck(VERIFIED, "(38) without theta2", theta1=sp.Integer(1))
    with pytest.raises(ValueError, match="cannot carry theta1 and theta2"):
        GrowthCheck(REFUTED, "refuted with constants", theta1=sp.Integer(1), theta2=sp.Integer(1))
    with pytest.raises(ValueError, match="cannot be superlinear"):
        GrowthCheck(VERIFIED, "both", theta1=sp.Integer(1), theta2=sp.Integer(1), superlinear=True)


def test_enclosure_refuses_functions_accumbounds_mishandles():
    """sympy evaluates floor(t) - floor(t/2) over [0, oo) to the number 0 (it grows like t/2): the
    generic enclosure must claim nothing there, and still enclose elementary expressions."""
    import sympy as sp

    from formation_verify.bounds import enclosure
    t = sp.Symbol("t")
    assert sp.sympify(sp.floor(t) - sp.floor(t / 2)).subs(t, sp.AccumBounds(0, sp.oo)) == 0  # the sympy fault
    for bad in (sp.floor(t) - sp.floor(t / 2), sp.ceiling(t) - t, sp.Abs(sp.sin(t)), sp.sign(sp.sin(t)),
                sp.Max(sp.sin(t), 0), sp.frac(t)):
        assert enclosure(bad, t, 0, sp.oo) is None, bad
    lo, hi = enclosure(1 - sp.cos(t), t, 0, sp.oo)
    assert lo == 0 and hi == 2
