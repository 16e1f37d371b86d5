"""The cascade argument for a robot model the paper does not treat (a user's registered model).

The paper proves Propositions 3.1 and 3.2 for its two models; for any other registered
:class:`~formation_verify.models.RobotModel` this module checks, on the model's own
derivation, the hypotheses under which the same cascade argument goes through:

1. the pair error dynamics close in error coordinates (no global pose survives);
2. the declared split: f2 (the x2 rows) does not depend on x1, g(t, x1, 0) = 0, and the
   x1 rows at x2 = 0 are linear in x1 and affine in w_0 (f1 = A0 + w_0 A1);
3. Sigma2 = f2 is linear with a Hurwitz matrix for this set-up's gains (exact
   Routh-Hurwitz), so UGES;
4. Sigma1 = f1: for a constant w_0, Hurwitz (exact); for a time-varying w_0 the exact
   decay-rate certificate of ``formation-verify certify`` is the proof (left open here);
5. A2: the growth bound (38) derived for this tree, and the bounds (19) and PE (11) of w_0;
6. gains and parameters positive.

With them, the corrected Theorem 6.1 (``T61.statement``'s correction) gives UGAS with
exponential convergence uniform on each ball; ``certify`` computes the constants.
"""
from __future__ import annotations

import sympy as sp

from formation_verify.claims import INCONCLUSIVE, REFUTED, VERIFIED, Check, claim, hurwitz, one_line
from formation_verify.proof import all_hold
from formation_verify.symbolic import pair
from formation_verify.symbolic.cascade import f1_rows, f2_rows
from formation_verify.symbolic.stacked import robot
from formation_verify.symbolic.symbols import PAIR

from formation_verify.proofs import _shared as sh

RESULT = "Cascade hypotheses of a registered model without a result in the paper"


def applies(model) -> bool:
    """Every model the paper does not treat (the paper's own are proved by Propositions 3.1/3.2)."""
    return model.paper_result is None


def _linear_matrix(rows, state, *, label: str) -> tuple[Check, sp.Matrix | None]:
    """rows = J state exactly (linear, no constant term, J free of the state)."""
    J = sp.Matrix(rows).jacobian(list(state))
    if any(J.has(s) for s in state) or sp.expand(sp.Matrix(rows) - J * sp.Matrix(state)) != sp.zeros(len(rows), 1):
        return Check(REFUTED, f"{label}: the rows are not linear in {[str(s) for s in state]}: {list(rows)}"), None
    return Check(VERIFIED, f"{label}: linear, matrix {one_line(J)}"), J


def claims(ctx, earlier=None) -> list:
    model, spec, stack = ctx.robot_model, ctx.spec, ctx.stack
    eq = model.equations
    tag = f"CAS.{model.name}"
    out = []
    ed = pair.open_loop(model)
    out.append(claim(f"{tag}.errors-autonomous", [eq.get("open_loop", "?")],
                     "the pair error dynamics close in the error coordinates (13)/(2)",
                     Check(VERIFIED, "the follower's global pose drops out of d/dt e") if not ed.residual_global
                     else Check(REFUTED, f"global coordinates survive: {ed.residual_global}")))
    out.append(claim(f"{tag}.cascade", [eq.get("heading", "?"), "(4)"], "f2 does not depend on x1",
                     sh.cascade_check(stack)))
    out.append(claim(f"{tag}.A2-vanish", ["(38)"], "A2: x2 = 0 implies g = 0", sh.g_vanishes(stack)))
    # Robots with the same substitution class and gain values have f1, f2 rows that are one pair
    # expression under a one-to-one renaming (argument: formation_verify.proof.rows_identical), so
    # each such group is checked once, on its smallest robot, and stands for all of its robots.
    groups: dict = {}
    for i in stack.robots:
        groups.setdefault((stack.class_key(i), tuple(sorted(ctx.gains_of(i).items(), key=str))), []).append(i)
    decided: dict[int, tuple] = {}
    for members in groups.values():
        i = members[0]
        gains = {robot(i).gain(name): v for name, v in ctx.gains_of(i).items()}
        rows = [r.xreplace(gains) for r in f1_rows(stack, i)]
        lin, J = _linear_matrix(rows, stack.x1(i), label=f"f1 of robot {i}")
        if J is not None and (J.diff(PAIR.w0).has(PAIR.w0) or J.free_symbols - {PAIR.w0}):
            lin = Check(REFUTED, f"f1 of robot {i} is not affine in w_0 with constant coefficients: {one_line(J)}")
        lin2, J2 = _linear_matrix([r.xreplace(gains) for r in f2_rows(stack, i)], stack.x2(i),
                                  label=f"f2 of robot {i}")
        f2 = lin2 if J2 is None else all_hold([lin2, hurwitz(J2, label=f"f2 of robot {i}")],
                                              label=f"Sigma2 of robot {i}")
        for k in members:
            decided[k] = ((lin, J), f2)
    f1_checks = [decided[i][0] for i in stack.robots]
    f2_checks = [decided[i][1] for i in stack.robots]
    out.append(claim(f"{tag}.f1-form", [eq.get("nominal", "?")],
                     "f1 = (A0 + w_0 A1) x1: linear in x1, affine in w_0",
                     all_hold([c for c, _ in f1_checks], label="f1 rows")))
    out.append(claim(f"{tag}.sigma2", [eq.get("heading", "?")], "Sigma2: x2' = f2(x2) is linear and Hurwitz, so UGES",
                     all_hold(f2_checks, label="f2 rows")))
    w0 = ctx.w0
    if w0.free_symbols:
        sigma1 = Check(INCONCLUSIVE, f"w_0 = {w0} is time-varying: UGES of Sigma1 needs the decay-rate certificate "
                                     "(`formation-verify certify`)")
    else:
        mats = {sp.ImmutableMatrix(J.subs(PAIR.w0, w0)) for _, J in f1_checks if J is not None}
        sigma1 = all_hold([hurwitz(sp.Matrix(A), label=f"f1 with w_0 = {w0}") for A in sorted(mats, key=str)],
                          label=f"Sigma1 with constant w_0 = {w0} is Hurwitz (LTI, so UGES)") if mats else \
            Check(REFUTED, "f1 is not of the form (A0 + w_0 A1) x1")
    out.append(claim(f"{tag}.sigma1", [eq.get("nominal", "?")], "Sigma1: x1' = f1(t, x1) is UGES", sigma1))
    growth, th1, th2 = sh.growth_check(stack, ctx.gains_of)
    out.append(claim(f"{tag}.A2-growth", ["(38)"], "A2: |g| <= theta1(|x2|) + theta2(|x2|) |x1|", growth,
                     expressions={"theta1": th1, "theta2": th2}))
    out.append(claim(f"{tag}.gains", [eq.get("controller", "?")], "gains and parameters positive",
                     sh.gains_positive(spec, model.all_gains)))
    b, _ = sh.reference_bounds(spec)
    out.append(claim(f"{tag}.eq19", ["(19)"], "max{sup|v_0(t)|, sup|w_0(t)|, sup|w_0'(t)|} <= b_mu", b))
    out.append(claim(f"{tag}.eq11", ["(11)"], "w_0 is persistently exciting", sh.reference_pe(spec)))
    return out
