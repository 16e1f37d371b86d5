"""Proposition 3.2: dynamic (force-controlled) formation control (22)-(33).

The proof: derive (25) from (22), (13), (24); close the loop with (26) to get (27);
stack as the cascade (28)-(30); split as (31)-(32) and check A1 with (33) and A2.
Findings: the printed block order of Psi2 (29) is swapped, the printed lower-left
block of g after (32) lacks a transpose, and V' along f1 for (33) equals
-e_v^T C4 e_v only when C3 = I.
"""
from __future__ import annotations

import sympy as sp

from formation_verify import blocks
from formation_verify.symbolic.cascade import pair_f1, pair_f1_rows, pair_g_rows
from formation_verify.claims import Check, REFUTED, VERIFIED, claim, hurwitz, identical, positive_definite
from formation_verify.lyapunov import derivative_along, quadratic_constants, quadratic_diagonal
from formation_verify.paper import BLOCKS, PRINTED, printed, read, read_vector, texts
from formation_verify.proof import all_hold, rows_identical
from formation_verify.models import DYNAMIC
from formation_verify.symbolic import pair
from formation_verify.symbolic.stacked import robot
from formation_verify.symbolic.symbols import PAIR as P

from formation_verify.proofs import _shared as sh

RESULT = "Proposition 3.2: dynamic formation, (22)-(33)"
MODELS = (DYNAMIC,)

FREE = (P.e_x, P.e_y, P.e_th, P.e_v, P.e_w, P.vL, P.wL, P.vL_dot, P.wL_dot, P.u1, P.u2)
CORRECTED_25 = ("w_L*e_y - v_L + v_L*cos(e_th + dth) - e_v + e_w*e_y", "-w_L*e_x + v_L*sin(e_th + dth) - e_w*e_x",
                "-e_w", "u_1/m - vdot_L", "u_2/j - wdot_L")
CORRECTED_27 = ("(e_w + w_L)*e_y - e_v + v_L*(cos(e_th + dth) - 1)", "-(e_w + w_L)*e_x + v_L*sin(e_th + dth)",
                "-e_w", "c3*e_x - c4*e_v", "c5*e_th - c6*e_w")
SWAPPED_29 = (0, 2, 1)  # the corrected order: [(Cos e_th - I) v; 0; Sin e_th v]




def claims(ctx, earlier=None) -> list:
    spec, stack = ctx.spec, ctx.stack
    ed, cl = pair.open_loop(DYNAMIC), pair.closed_loop(DYNAMIC)
    offsets_ok = sh.heading_offsets_zero(spec.formation)
    here = sh.offsets_note(offsets_ok)
    fix27 = identical(read_vector(*CORRECTED_27), cl.vector())  # the corrected (27), used twice
    out = []

    p25 = sp.Matrix([printed(k) for k in ("(25a)", "(25b)", "(25c)", "(25d)", "(25e)")])
    c25 = identical(p25, ed.vector(), free=FREE)
    out.append(claim("P32.eq25", ["(22)", "(24)", "(25)"], texts("(25a)", "(25b)", "(25c)", "(25d)", "(25e)"), c25,
                     correction="(25a)-(25b) with cos(e_ith + dth), sin(e_ith + dth) for a heading offset dth",
                     correction_check=identical(read_vector(*CORRECTED_25), ed.vector()),
                     evidence=f"{c25.evidence}; {here}", expressions={"printed": p25, "derived": ed.vector()}))

    w_i = printed("(27)w")
    p27 = sp.Matrix([printed(k) for k in ("(27a)", "(27b)", "(27c)", "(27d)", "(27e)")]).subs(P.w, w_i)
    from_26 = ed.subs({P.u1: printed("(26a)"), P.u2: printed("(26b)")}).vector()
    c27 = identical(p27, from_26, free=FREE)
    out.append(claim("P32.eq27", ["(25)", "(26)", "(27)"],
                     texts("(26a)", "(26b)", "(27a)", "(27b)", "(27c)", "(27d)", "(27e)"), c27,
                     correction="(27a)-(27b) with cos(e_ith + dth) - 1, sin(e_ith + dth) for a heading offset dth",
                     correction_check=fix27,
                     evidence=f"{c27.evidence}; {here}", expressions={"printed": p27, "derived": cl.vector()}))
    out.append(claim("P32.heading-offsets", ["(13c)", "(27)"],
                     "the set-up's formation satisfies the condition under which (25), (27) hold (dth = 0)",
                     offsets_ok, correction="use (25)/(27) with cos(e_ith + dth), sin(e_ith + dth)",
                     correction_check=fix27))

    for kind, eq, text in (("w", "(27)", "w_i = e_iw + e_(i-1)w + ... + e_1w + w_0(t)"),
                           ("v", "(29)", "v_i = e_iv + e_(i-1)v + ... + e_1v + v_0(t)")):
        ind = sh.velocity_sum_induction(stack, kind)
        both = all_hold([ind, sh.printed_sum_is_path_sum(spec.formation)], label="path sums")
        out.append(claim(f"P32.sum-{kind}", [eq], text, both,
                         correction=f"{kind}_i = {kind}_0 + the sum of e_j{kind} over the path from R1 to Ri",
                         correction_check=ind))

    # Every rows_identical below compares PAIR expressions; robot i's rows are their renaming
    # (decided once per substitution class, see formation_verify.proof.rows_identical).
    cl_pair = stack.pair_closed_loop()
    derived_x1 = [cl_pair[s] for s in DYNAMIC.x1]
    own_w = {P.w: stack.pair_velocity_recursion()[P.w]}  # W(t, e_w): the robot's own w_i = e_iw + w_(i-1)
    free = tuple(DYNAMIC.error_state) + (P.vL, P.wL)
    c28 = rows_identical(stack, [r.xreplace(own_w) for r in blocks.printed_rows("(28)")],
                         derived_x1, label="(28)+(29) as printed", free=free)
    c28_fix = rows_identical(stack, [r.xreplace(own_w) for r in blocks.printed_rows("(28)", psi_order=SWAPPED_29)],
                             derived_x1, label="(28) with Psi2 = [(Cos e_th - I) v; 0; Sin e_th v]")
    out.append(claim("P32.eq28-29", ["(27)", "(28)", "(29)"], f"{BLOCKS['(28)']['text']}; {BLOCKS['(29)']['text']}",
                     c28, correction="Psi2 = [(Cos e_th - I) v; 0_(n x 1); Sin e_th v] in the state order "
                                     "[e_x; e_v; e_y] of (28)",
                     correction_check=c28_fix))
    psi0 = sh.psi_vanishes(stack, blocks.psi_rows("(29)"), name="Psi2", label="Psi2(t, e_v, 0)")
    out.append(claim("P32.psi2-vanishes", ["(29)"], "We also remark that Psi2(t, e_v, 0) == 0", psi0))

    x2_rows = [cl_pair[s] for s in DYNAMIC.x2]
    out.append(claim("P32.eq30", ["(30)"], BLOCKS["(30)"]["text"],
                     rows_identical(stack, blocks.printed_rows("(30)"), x2_rows, label="(30)")))
    out.append(claim("P32.eq31", ["(31)"], BLOCKS["(31)"]["text"] + ", UGES for c5i, c6i > 0",
                     all_hold([rows_identical(stack, blocks.printed_rows("(31)"), x2_rows, label="(31)"),
                               hurwitz(sp.Matrix([[0, -1], [P.c5, -P.c6]]), label="[[0, -1], [c5, -c6]]")],
                              label="f2")))
    out.append(claim("P32.eq32", ["(32)"], BLOCKS["(32)"]["text"],
                     rows_identical(stack, blocks.printed_rows("(32)"), pair_f1_rows(DYNAMIC),
                                    label="f1 (32) vs derived x1 rows at x2 = 0")))
    Bm = sp.Matrix([[P.w0], [0]])
    out.append(claim("P32.BtB", ["(32)"], "B(t, 0) = [I; 0] w_0(t), hence B(t, 0)^T B(t, 0) = w_0(t)^2 I",
                     identical(Bm.T * Bm, sp.Matrix([[P.w0**2]]), label="B^T B - w_0^2")))

    # g after (32): as printed the lower-left block is -B(t, e_w) + B(t, 0), of shape 2n x n; the
    # state [e_x; e_v; e_y] needs n x 2n there. Shapes with n = 1 and the corrected transpose:
    dB = sp.Matrix([[robot(1).w - P.w0], [0]])
    top = sp.zeros(2, 2).row_join(dB)
    printed_bottom = -dB
    shape_check = (Check(REFUTED, f"lower-left block -B(t, e_w) + B(t, 0) has shape {printed_bottom.shape}, "
                                  f"the state needs (1, 2) (n = 1); the block matrix is ill-formed")
                   if printed_bottom.shape != (1, 2) else Check(VERIFIED, "shapes consistent"))
    corrected_g = [r.xreplace(own_w) for r in _corrected_g_rows()]
    g_fix = rows_identical(stack, corrected_g, pair_g_rows(DYNAMIC),
                           label="g with -(B(t, e_w) - B(t, 0))^T, Psi2 corrected")
    out.append(claim("P32.g", ["(32)"], BLOCKS["(32)g"]["text"], shape_check,
                     correction="g(t, x) = [[0, B(t, e_w) - B(t, 0)], [-(B(t, e_w) - B(t, 0))^T, 0]] x1 + Psi2, "
                                "Psi2 in the corrected order",
                     correction_check=g_fix, expressions={"printed_block": printed_bottom, "top": top}))
    out.append(claim("P32.A2-vanish", ["(32)"], "x2 = 0 implies e_w = 0, e_th = 0 hence g(t, x)|_{x2=0} = "
                     "Psi2(t, e_v, 0) = 0", sh.g_vanishes(stack)))
    out.append(claim("P32.cascade", ["(30)", "(31)", "(4)"], "f2 of (31) does not depend on x1",
                     sh.cascade_check(stack)))

    # A1 with (33)
    V33 = (P.c3 * P.e_x**2 + P.e_y**2 + P.e_v**2) / 2
    f1 = pair_f1(DYNAMIC)
    x1, f1_pair = list(f1), list(f1.values())
    dV = derivative_along(V33, x1, f1_pair)
    Vfix = (P.c3 * P.e_x**2 + P.c3 * P.e_y**2 + P.e_v**2) / 2
    dVfix = derivative_along(Vfix, x1, f1_pair)
    out.append(claim("P32.eq33-pd", ["(33)"], "V(t, x1) = 1/2 [e_x^T C3 e_x + |e_y|^2 + |e_v|^2] is positive definite",
                     positive_definite(sp.hessian(V33, x1), label="Hessian of (33)")))
    out.append(claim("P32.eq33-dV", ["(32)", "(33)"],
                     "the total time derivative of V along x1' = f1(t, x1), f1 as in (32), is V' = -e_v^T C4 e_v <= 0",
                     identical(-P.c4 * P.e_v**2, dV, free=[P.e_x, P.e_v, P.e_y, P.w0], label="printed V' - derived V'"),
                     correction="V(t, x1) = 1/2 [e_x^T C3 e_x + e_y^T C3 e_y + |e_v|^2] has V' = -e_v^T C4 e_v along (32) "
                                "for every C3 > 0 (the printed V does only when C3 = I; the paper's C3 = diag{12, 17, ...})",
                     correction_check=identical(-P.c4 * P.e_v**2, dVfix, label="V' of the corrected V"),
                     expressions={"dV": dV, "dV_corrected": dVfix}))
    # the constants depend on the set of c3i only: one entry per distinct value (in robot order)
    c3s = list(dict.fromkeys(spec.gains.of("c3", i) for i in range(1, spec.robots + 1)))
    M = sp.Max(*c3s, 1)   # the printed constants: c2 = max{c3i, 1}, c1 = 2 c2 / min{c3i, 1}
    mm = sp.Min(*c3s, 1)

    def stacked_diagonal(V):  # V's Hessian diagonal for each distinct c3i of this set-up
        return [d.subs(P.c3, c3) for c3 in c3s for d in quadratic_diagonal(V, x1)]
    out.append(claim("P32.eq36-37", ["(33)", "(36)", "(37)"],
                     "(36), (37) hold with c2 = max{c3i, 1}, eta = 1, c1 = 2 c2 / min{c3i, 1}",
                     quadratic_constants(stacked_diagonal(V33), 2 * M / mm, M, 1, label="(33) with this set-up's C3")))
    out.append(claim("P32.eq36-37-corrected", ["(36)", "(37)"],
                     "the corrected V = 1/2 [e_x^T C3 e_x + e_y^T C3 e_y + |e_v|^2] satisfies (36), (37) with the same constants",
                     quadratic_constants(stacked_diagonal(Vfix), 2 * M / mm, M, 1, label="corrected V")))

    growth, th1, th2 = sh.growth_check(stack, ctx.gains_of)
    out.append(claim("P32.A2-growth", ["(38)"], "A2: Psi2 is linear in [e_x, e_v, e_y] and bounded in t, "
                     "so |g| <= theta1(|x2|) + theta2(|x2|)|x1|", growth,
                     expressions={"theta1": th1, "theta2": th2}))
    out.append(claim("P32.gains", ["Prop. 3.2"], "c3i, c4i, c5i, c6i > 0",
                     sh.gains_positive(spec, ("c3", "c4", "c5", "c6"))))
    b, _ = sh.reference_bounds(spec)
    out.append(claim("P32.eq19", ["(19)"], "v_0, w_0 satisfy (19)", b))
    out.append(claim("P32.necessity", ["(32)", "(11)", "Prop. 3.2"],
                     "only if: without persistency of excitation (w_0 = 0) the origin is not UGES",
                     sh.necessity_check(DYNAMIC)))
    out.append(claim("P32.eq11", ["(11)"], "(11) holds: w_0 is persistently exciting", sh.reference_pe(spec)))
    return out


def _corrected_g_rows() -> list[sp.Expr]:
    """The pair's rows of g of (32) with the transpose restored and Psi2 in the corrected order."""
    dW = P.w - P.w0  # B(t, e_w) - B(t, 0) = [W(t, e_w) - w_0 I; 0]
    psi = blocks.psi_rows("(29)", order=SWAPPED_29)
    return [dW * P.e_y + psi[0], psi[1], -dW * P.e_x + psi[2]]
