"""Section 2: the swarm leader R1 tracks the virtual reference R0, eqs. (2)-(8).

The proof: differentiate the frame errors (2) along the model (1) to get (3);
substitute (5) to get the cascade (6); split (6a)-(6b) into the nominal part (8)
and the interconnection g, which vanishes with e_1th.
"""
from __future__ import annotations

import sympy as sp

from formation_verify.claims import Check, REFUTED, VERIFIED, claim, identical, independent_of, vanishes
from formation_verify.paper import BLOCKS, PRINTED, block_entry, printed, texts
from formation_verify.models import KINEMATIC
from formation_verify.symbolic import pair
from formation_verify.symbolic.symbols import PAIR as P

RESULT = "Section 2: leader tracking, (2)-(8)"
MODELS = (KINEMATIC,)

STATE_AND_SIGNALS = (P.e_x, P.e_y, P.e_th, P.v, P.w, P.v0, P.w0)



def claims(ctx, earlier=None) -> list:
    ed = pair.leader_error_dynamics()
    cl = pair.leader_closed_loop()
    out = []

    autonomous = (Check(VERIFIED, "eliminating R0's pose leaves no global coordinate (x_1, y_1, th_1)")
                  if not ed.residual_global else
                  Check(REFUTED, f"global coordinates survive: {ed.residual_global}"))
    out.append(claim("S2.errors-autonomous", ["(2)", "(3)"],
                     "The frame errors (2) have dynamics in the error coordinates alone", autonomous,
                     expressions={"derived": ed.vector()}))

    printed3 = sp.Matrix([printed("(3a)"), printed("(3b)"), printed("(3c)")])
    out.append(claim("S2.eq3", ["(1)", "(2)", "(3)"], texts("(3a)", "(3b)", "(3c)"),
                     identical(printed3, ed.vector(), free=STATE_AND_SIGNALS),
                     expressions={"printed": printed3, "derived": ed.vector()}))

    printed5 = {P.v: printed("(5a)"), P.w: printed("(5b)")}
    from_5 = ed.subs(printed5).vector()
    printed6 = sp.Matrix([printed("(6a)"), printed("(6b)"), printed("(6c)")])
    out.append(claim("S2.eq6", ["(3)", "(5)", "(6)"], texts("(5a)", "(5b)", "(6a)", "(6b)", "(6c)"),
                     identical(printed6, from_5, free=STATE_AND_SIGNALS),
                     expressions={"printed": printed6, "derived": cl.vector()}))

    out.append(claim("S2.cascade", ["(6c)", "(4)"],
                     "the third equation is decoupled so the closed-loop system (6) conserves a cascaded structure",
                     independent_of(cl.rhs[P.e_th], [P.e_x, P.e_y], label="e_1th' in (6)")))

    f1 = sp.Matrix([[block_entry(e) for e in row] for row in BLOCKS["(8)"]["grid"]]) * sp.Matrix([P.e_x, P.e_y])
    g = sp.Matrix([block_entry(b) for b in BLOCKS["(8)g"]["blocks"]])
    out.append(claim("S2.eq7-8", ["(6)", "(7)", "(8)"],
                     f"e_1xy' = f1(t, e_1xy) + g(t, e_1xy, e_th) with f1 as in {BLOCKS['(8)']['text']} and "
                     f"{BLOCKS['(8)g']['text']}",
                     identical(f1 + g, sp.Matrix([cl.rhs[P.e_x], cl.rhs[P.e_y]]), free=STATE_AND_SIGNALS,
                               label="f1 + g - (6a, 6b)"),
                     expressions={"f1": f1, "g": g}))
    out.append(claim("S2.g-vanishes", ["(8)"], "note that g(t, e_1x, 0) = 0",
                     vanishes(g, {P.e_th: 0}, label="g")))
    return out
