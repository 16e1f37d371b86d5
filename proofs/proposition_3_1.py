"""Proposition 3.1: kinematic formation control (13)-(21) is UGES iff w0 is PE.

The proof: derive the pair error dynamics (14) from (1) and (13), close the loop with
(15) to get (16), stack along the tree to get the cascade (17)-(18), split it as (20)
and check the hypotheses A1 (21), (36), (37) and A2 (38) of Theorem 6.1.
"""
from __future__ import annotations

import sympy as sp

from formation_verify import blocks
from formation_verify.symbolic.cascade import pair_f1, pair_f1_rows
from formation_verify.claims import Check, REFUTED, VERIFIED, claim, identical, positive_definite
from formation_verify.lyapunov import derivative_along, quadratic_constants, quadratic_diagonal
from formation_verify.paper import BLOCKS, PRINTED, printed, read, read_vector, texts
from formation_verify.proof import all_hold, rows_identical
from formation_verify.models import KINEMATIC
from formation_verify.symbolic import pair
from formation_verify.symbolic.stacked import robot
from formation_verify.symbolic.symbols import PAIR as P

from formation_verify.proofs import _shared as sh

RESULT = "Proposition 3.1: kinematic formation, (13)-(21)"
MODELS = (KINEMATIC,)

FREE = (P.e_x, P.e_y, P.e_th, P.v, P.w, P.vL, P.wL)

CORRECTED_14 = ("w*e_y - v + v_L*cos(e_th + dth)", "-w*e_x + v_L*sin(e_th + dth)", "w_L - w")
CORRECTED_16 = ("w_L*e_y - c2*e_x + c1*e_th*e_y + v_L*(cos(e_th + dth) - 1)",
                "-w_L*e_x - c1*e_th*e_x + v_L*sin(e_th + dth)", "-c1*e_th")




def claims(ctx, earlier=None) -> list:
    spec, stack = ctx.spec, ctx.stack
    out = []
    ed, cl = pair.open_loop(KINEMATIC), pair.closed_loop(KINEMATIC)
    offsets_ok = sh.heading_offsets_zero(spec.formation)
    here = sh.offsets_note(offsets_ok)
    fix16 = identical(read_vector(*CORRECTED_16), cl.vector())  # the corrected (16), used by several claims

    out.append(claim("P31.errors-autonomous", ["(13)", "(14)"],
                     "Using the same transformation given in (2) we obtain (14): errors in error coordinates alone",
                     Check(VERIFIED, "the follower's global pose drops out of d/dt e") if not ed.residual_global
                     else Check(REFUTED, f"global coordinates survive: {ed.residual_global}")))

    p14 = sp.Matrix([printed("(14a)"), printed("(14b)"), printed("(14c)")])
    c14 = identical(p14, ed.vector(), free=FREE)
    out.append(claim("P31.eq14", ["(13)", "(14)"], texts("(14a)", "(14b)", "(14c)"), c14,
                     correction="with the heading offset dth of (13c): e_ix' = w_i e_iy - v_i + v_(i-1) cos(e_ith + dth), "
                                "e_iy' = -w_i e_ix + v_(i-1) sin(e_ith + dth), e_ith' = w_(i-1) - w_i",
                     correction_check=identical(read_vector(*CORRECTED_14), ed.vector()),
                     evidence=f"{c14.evidence}; {here}",
                     expressions={"printed": p14, "derived": ed.vector()}))

    p16 = sp.Matrix([printed("(16a)"), printed("(16b)"), printed("(16c)")])
    from_15 = ed.subs({P.w: printed("(15a)"), P.v: printed("(15b)")}).vector()
    c16 = identical(p16, from_15, free=FREE)
    out.append(claim("P31.eq16", ["(14)", "(15)", "(16)"], texts("(15a)", "(15b)", "(16a)", "(16b)", "(16c)"), c16,
                     correction="e_ix' = w_(i-1) e_iy - c2i e_ix + [c1i e_ith e_iy + v_(i-1)(cos(e_ith + dth) - 1)], "
                                "e_iy' = -w_(i-1) e_ix + [-c1i e_ith e_ix + v_(i-1) sin(e_ith + dth)]; with dth != 0 the "
                                "origin is not an equilibrium unless v_(i-1) = 0",
                     correction_check=fix16,
                     evidence=f"{c16.evidence}; {here}",
                     expressions={"printed": p16, "derived": cl.vector()}))

    out.append(claim("P31.heading-offsets", ["(13c)", "(16)"],
                     "the set-up's formation satisfies the condition under which (14), (16) hold (dth = 0)",
                     offsets_ok,
                     correction="use the corrected (14)/(16) with cos(e_ith + dth), sin(e_ith + dth); constant global "
                                "offsets with dth != 0 admit no equilibrium at e = 0 while v_(i-1) != 0",
                     correction_check=fix16))

    for kind, eq, text in (("w", "(16)", "w_i = w_0(t) + sum_{j=1..i} c1j e_jth for all i >= 1"),
                           ("v", "(18)", "v_i = v_0(t) + sum_{j=1..i} c2j e_jx for all i >= 1")):
        ind = sh.velocity_sum_induction(stack, kind)
        path = sh.printed_sum_is_path_sum(spec.formation)
        both = all_hold([ind, path], label="path sums")
        out.append(claim(f"P31.sum-{kind}", [eq], text, both,
                         correction=f"{kind}_i = {kind}_0 + the sum over the robots on the path from R1 to Ri "
                                    "(j = 1..i only for the chain)",
                         correction_check=ind))

    # Every rows_identical below compares PAIR expressions; robot i's rows are their renaming
    # (decided once per substitution class, see formation_verify.proof.rows_identical).
    cl_pair = stack.pair_closed_loop()
    x1_pair = [cl_pair[s] for s in KINEMATIC.x1]
    c17 = rows_identical(stack, blocks.printed_rows("(17)"), x1_pair, label="(17a)+(18)",
                         free=tuple(KINEMATIC.error_state) + (P.vL, P.wL))
    out.append(claim("P31.eq17-18", ["(16)", "(17)", "(18)"], f"{BLOCKS['(17)']['text']}; {BLOCKS['(18)']['text']}",
                     c17, correction="(17)-(18) with cos(e_ith + dth) - 1 and sin(e_ith + dth) in Psi",
                     correction_check=fix16))

    c17b = rows_identical(stack, blocks.printed_rows("(17b)"), [cl_pair[P.e_th]], label="(17b)")
    out.append(claim("P31.eq17b", ["(17b)"], BLOCKS["(17b)"]["text"], c17b))

    psi0 = sh.psi_vanishes(stack, blocks.psi_rows("(18)"), name="Psi", label="Psi(t, e_x, e_y, 0)")
    out.append(claim("P31.psi-vanishes", ["(18)"], "Note that Psi(t, e_x, e_y, 0) == 0", psi0))

    c20 = rows_identical(stack, [a + b for a, b in zip(blocks.printed_rows("(20)"), blocks.printed_rows("(20)g"))],
                         x1_pair, label="f1 (20) + g (20)")
    out.append(claim("P31.eq20", ["(20)"], f"{BLOCKS['(20)']['text']}; {BLOCKS['(20)g']['text']}", c20,
                     correction="(20) with Psi corrected for dth as in (16)",
                     correction_check=fix16))
    f1_printed = rows_identical(stack, blocks.printed_rows("(20)"), pair_f1_rows(KINEMATIC),
                                label="f1 (20) vs derived x1 rows at x2 = 0")
    out.append(claim("P31.W0", ["(20)"], "W(t, 0) = w_0(t) I, so f1 is (20)", f1_printed))

    out.append(claim("P31.cascade", ["(17b)", "(20)", "(4)"], "f2(t, x2) := -C1 e_th does not depend on x1",
                     sh.cascade_check(stack)))

    # A1 with (21): V = 1/2 (|e_x|^2 + |e_y|^2), decoupled per robot since f1 is block diagonal.
    V = (P.e_x**2 + P.e_y**2) / 2
    f1_pair = pair_f1(KINEMATIC)
    dV = derivative_along(V, list(f1_pair), list(f1_pair.values()))
    out.append(claim("P31.eq21-pd", ["(21)"], "V(t, x1) = 1/2 (|e_x|^2 + |e_y|^2) is positive definite and "
                     "radially unbounded", positive_definite(sp.hessian(V, [P.e_x, P.e_y]), label="Hessian of V")))
    out.append(claim("P31.eq21-dV", ["(21)"], "V' along x1' = f1(t, x1) is V' = -e_x^T C2 e_x <= 0",
                     identical(-P.c2 * P.e_x**2, dV, free=[P.e_x, P.e_y, P.w0], label="printed V' - derived V'"),
                     expressions={"dV": dV}))
    out.append(claim("P31.eq36-37", ["(21)", "(36)", "(37)"], "A1 holds with (21), c1 = 2 and c2 = eta = 1",
                     quadratic_constants(quadratic_diagonal(V, [P.e_x, P.e_y]), 2, 1, 1)))

    out.append(claim("P31.A2-vanish", ["(20)", "(38)"], "A2: x2 = 0 implies g = 0", sh.g_vanishes(stack)))
    growth, th1, th2 = sh.growth_check(stack, ctx.gains_of)
    out.append(claim("P31.A2-growth", ["(38)"],
                     "A2: Psi and W(t, e_th) - W(t, 0) are linear in [e_x, e_y], so |g| <= theta1(|x2|) + "
                     "theta2(|x2|)|x1|", growth, expressions={"theta1": th1, "theta2": th2}))

    out.append(claim("P31.gains", ["Prop. 3.1"], "c1i, c2i > 0", sh.gains_positive(spec, ("c1", "c2"))))
    b, _ = sh.reference_bounds(spec)
    out.append(claim("P31.eq19", ["(19)"], "max{sup|v_0(t)|, sup|w_0(t)|, sup|w_0'(t)|} <= b_mu", b))
    out.append(claim("P31.necessity", ["(20)", "(11)", "Prop. 3.1"],
                     "only if: without persistency of excitation (w_0 = 0) the origin is not UGES",
                     sh.necessity_check(KINEMATIC)))
    out.append(claim("P31.eq11", ["(11)"], "w_0 is persistently exciting: mu <= int_t^{t+T} |w_0|^2 for all t >= 0",
                     sh.reference_pe(spec)))
    return out
