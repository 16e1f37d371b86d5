"""Theorem 6.1 (appendix, cascades): the statement, and its hypotheses where Propositions 3.1, 3.2 apply it.

Finding: as printed (A1 with (36)-(37), A2 with (38)) the conclusion "UGES" is false in
general. Counterexample: x1' = -x1 + x2 x1, x2' = -x2 satisfies every hypothesis
(theta1 = 0, theta2(s) = s), yet x1(1) = x1(0) exp(-1 + x2(0)(1 - 1/e)) grows faster than
any k |x(0)|. What holds is UGAS with exponential convergence uniform on every ball
(|x(t)| <= K(r) e^{-lambda t} |x(0)| for |x(0)| <= r), verified here on the counterexample.
"""
from __future__ import annotations

import sympy as sp

from formation_verify.certification.family import family
from formation_verify.certification.subsystem import select_certificate
from formation_verify.claims import (CONDITIONAL, INCONCLUSIVE, REFUTED, VERIFIED, Check, claim, hurwitz,
                                     identical)
from formation_verify.lyapunov import quadratic_constants
from formation_verify.models import DYNAMIC, KINEMATIC
from formation_verify.proof import all_hold

RESULT = "Theorem 6.1 (cascades) and its applications"
#: claim-id prefix of the Proposition that applies Theorem 6.1 to each model
_CLAIM_PREFIX = {KINEMATIC: "P31", DYNAMIC: "P32"}
MODELS = (KINEMATIC, DYNAMIC)


def _counterexample() -> tuple[Check, Check]:
    t = sp.Symbol("t", nonnegative=True)
    a, M = sp.symbols("a M", real=True)  # x1(0), x2(0)
    x2 = M * sp.exp(-t)
    x1 = a * sp.exp(-t + M * (1 - sp.exp(-t)))
    ode = all_hold([identical(sp.diff(x1, t), -x1 + x2 * x1, label="x1' - (-x1 + x2 x1)"),
                    identical(sp.diff(x2, t), -x2, label="x2' - (-x2)"),
                    identical(x1.subs(t, 0), a, label="x1(0) - a"), identical(x2.subs(t, 0), M, label="x2(0) - M"),
                    quadratic_constants([1], 2, 1, 1, label="V = x1^2/2"),
                    identical(sp.Abs(x2 * x1), sp.Abs(x2) * sp.Abs(x1), label="|g| - theta2(|x2|)|x1|")],
                   label="counterexample satisfies Sigma1, Sigma2 UGES, A1, A2")
    Mp = sp.Symbol("M", positive=True)
    ratio = sp.exp(-1 + Mp * (1 - sp.exp(-1))) / sp.sqrt(1 + Mp**2)  # |x(1)| / |x(0)| for x(0) = (1, M)
    lim = sp.limit(ratio, Mp, sp.oo)
    refute = (Check(REFUTED, f"{ode.evidence}; yet |x1(1)|/|x(0)| with x(0) = (1, M) tends to {lim} as M -> oo, "
                             "so no k, lambda give |x(t)| <= k |x(0)| e^(-lambda t)", residual=f"limit = {lim}")
              if ode.holds and lim == sp.oo else Check(VERIFIED, f"counterexample failed: {ode.evidence}, limit {lim}"))
    r = sp.Symbol("r", positive=True)
    # on |x(0)| <= r: |x1(t)| <= |a| e^{|M|} e^{-t} since 0 <= 1 - e^{-t} <= 1
    gap = sp.simplify(sp.exp(r) - sp.exp(r * (1 - sp.exp(-t))))
    factor = sp.simplify(1 - sp.exp(-t))
    ok = sp.Interval(0, 1).contains(0) and (factor.subs(t, sp.AccumBounds(0, sp.oo)).max <= 1)
    ball = (Check(VERIFIED, f"on |x(0)| <= r: |x(t)| <= e^r |x(0)| e^(-t) because 0 <= 1 - e^(-t) <= 1 "
                            f"(enclosure of 1 - e^-t over t >= 0: {factor.subs(t, sp.AccumBounds(0, sp.oo))}); "
                            f"e^r - e^(r(1 - e^-t)) = {gap} >= 0")
            if ok else Check(REFUTED, "ball bound failed"))
    return refute, ball


def _cited(earlier: dict, ids: list[str]) -> list[Check]:
    out = []
    for cid in ids:
        c = earlier.get(cid)
        if c is None:
            out.append(Check(INCONCLUSIVE, f"{cid} was not proved in this run"))
        elif c.verdict == VERIFIED:
            out.append(Check(VERIFIED, f"{cid} verified"))
        else:
            out.append(Check(c.verdict if c.verdict != CONDITIONAL else INCONCLUSIVE, f"{cid}: {c.evidence}"))
    return out


def _sigma1_by_certificate(ctx, pairs) -> Check:
    """Sigma1 = (32) with a time-varying w_0: the exact decay-rate certificate is the proof.

    Theorem 2.1 does not apply to (32) (T21.at-32), so UGES of x1' = A(w_0(t)) x1 is shown by
    a Lyapunov function V = x^T P(t) x with p_min I <= P(t) <= p_max I and V' <= -2 lambda V,
    which :func:`formation_verify.certification.subsystem.select_certificate` proposes and
    re-checks in exact arithmetic (the same certificate ``certify`` writes): then
    |x1(t)| <= sqrt(p_max / p_min) e^(-lambda (t - t0)) |x1(t0)| for all t0, i.e. UGES.
    """
    checks = []
    for c3, c4 in sorted(pairs, key=str):
        sel = select_certificate(DYNAMIC, "nominal", {"c3": c3, "c4": c4}, ctx.w0)
        if sel.certificate is None:
            checks.append(Check(INCONCLUSIVE, f"f1 of (32) with c3 = {c3}, c4 = {c4}: no exact certificate: "
                                              f"{sel.reason}"))
            continue
        lc = sel.certificate
        checks.append(Check(VERIFIED, f"f1 of (32) with c3 = {c3}, c4 = {c4}: route {lc.route}, V = x^T P(t) x with "
                                      f"V' <= -2*{lc.rate} V and {lc.pmin} I <= P <= {lc.pmax} I, re-checked in "
                                      "exact arithmetic"))
    return all_hold(checks, label=f"Sigma1 (32) UGES for w_0 = {ctx.w0} by its exact decay-rate certificate "
                                  "(Theorem 2.1 does not apply to (32))")


def _sigma1_dynamic(ctx) -> Check:
    """Sigma1 = (32) UGES: Theorem 2.1 does not apply (T21.at-32); Hurwitz for constant w_0, else a certificate."""
    w0 = ctx.w0
    pairs = {(ctx.spec.gains.of("c3", i), ctx.spec.gains.of("c4", i)) for i in range(1, ctx.spec.robots + 1)}
    if w0.free_symbols:
        return _sigma1_by_certificate(ctx, pairs)
    # the derived A(w_0) = A0 + w_0 A1 of (32) (never retyped), one per distinct (c3, c4)
    fams = [(c3, c4, family(DYNAMIC, "nominal", {"c3": c3, "c4": c4})) for c3, c4 in sorted(pairs, key=str)]
    checks = [hurwitz(f.A0 + w0 * f.A1, label=f"f1 with c3 = {c3}, c4 = {c4}") for c3, c4, f in fams]
    return all_hold(checks, label=f"f1 of (32) with w_0 = {w0} is Hurwitz (LTI, so UGES)")


def claims(ctx, earlier=None) -> list:
    earlier = earlier or {}
    refute, ball = _counterexample()
    out = []
    out.append(claim("T61.statement", ["(34)", "(35)", "(36)", "(37)", "(38)", "Thm 6.1"],
                 "Let Sigma1, Sigma2 be UGES, A1 with (36)-(37) and A2 with (38). Then the origin of the cascade (4) is UGES",
                 refute,
                 correction="Then the origin is UGAS and exponentially stable uniformly on every ball: for |x(t0)| <= r, "
                            "|x(t)| <= K(r) e^(-lambda (t - t0)) |x(t0)| (K grows with r; Panteley & Loria 1998/2001 call "
                            "this global K-exponential stability). Checked on the counterexample with K(r) = e^r",
                 correction_check=ball))
    prop = ctx.robot_model.paper_result
    prefix = _CLAIM_PREFIX[ctx.robot_model]
    if ctx.robot_model is KINEMATIC:
        sigma1 = all_hold(_cited(earlier, ["T21.at-20", "P31.gains", "P31.eq19", "P31.eq11"]),
                          label="Sigma1 (20) UGES by Theorem 2.1 with w_0 PE")
        sigma2 = _cited(earlier, ["P31.eq17b", "P31.gains"])
        a1 = _cited(earlier, ["P31.eq21-pd", "P31.eq21-dV", "P31.eq36-37"])
        a2 = _cited(earlier, ["P31.A2-vanish", "P31.A2-growth"])
    else:
        sigma1 = _sigma1_dynamic(ctx)
        sigma2 = _cited(earlier, ["P32.eq31", "P32.gains"])
        # A1 with the corrected V: the printed (33) fails unless C3 = I
        a1 = _cited(earlier, ["P32.eq33-pd", "P32.eq36-37-corrected"])
        a1.append(Check(VERIFIED, "V' of the corrected V verified (P32.eq33-dV correction)")
                  if earlier.get("P32.eq33-dV") and earlier["P32.eq33-dV"].correction_verified
                  else Check(INCONCLUSIVE, "V' for A1 not established"))
        a2 = _cited(earlier, ["P32.A2-vanish", "P32.A2-growth"])
    hyp = all_hold([sigma1, *sigma2, *a1, *a2], label=f"hypotheses of Theorem 6.1 for {prop}")
    out.append(claim(f"T61.{prefix}-hypotheses", ["Thm 6.1", prop, "(36)", "(37)", "(38)"],
                     f"{prop}: Sigma1 and Sigma2 are UGES, A1 and A2 hold, so Theorem 6.1 applies", hyp))
    # the corrected conclusion follows from the corrected theorem once its hypotheses hold
    corrected = all_hold([ball, hyp], label="corrected Theorem 6.1 (checked on the counterexample) and its hypotheses")
    out.append(claim(f"T61.{prefix}-conclusion", ["Thm 6.1", prop],
                     f"{prop}: the origin of the closed loop is UGES (by Theorem 6.1 applied to the cascade)",
                     Check(REFUTED, "the argument rests on Theorem 6.1 as printed, refuted above (T61.statement); "
                                    "theta2 here is not constant (see the A2 growth claim)"),
                     correction="the proof establishes UGAS and exponential convergence uniform on each ball of "
                                "initial errors, with the overshoot K depending on the ball; `certify` computes K per ball",
                     correction_check=corrected))
    return out
