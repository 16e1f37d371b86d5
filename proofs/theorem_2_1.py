"""Theorem 2.1 (cited): the hypotheses at each place the paper applies it, (8)/(20) and (32).

For (9) e' = A e + B(t) th, th' = -C(t)^T e: A Hurwitz, P = P^T > 0 with
A^T P + P A = -Q negative definite and P B = C^T.
"""
from __future__ import annotations

import sympy as sp

from formation_verify.claims import (CONDITIONAL, REFUTED, VERIFIED, Check, claim, hurwitz, identical,
                                     negative_definite, negative_semidefinite, one_line, positive_definite)
from formation_verify.models import DYNAMIC, KINEMATIC
from formation_verify.proof import all_hold
from formation_verify.symbolic.symbols import PAIR as P

RESULT = "Theorem 2.1 where applied: (8), (20), (32)"
MODELS = (KINEMATIC, DYNAMIC)


def _dimensions() -> Check:
    p, q = sp.symbols("p q", positive=True, integer=True)
    B = sp.MatrixSymbol("B", p, q)
    Ct = sp.MatrixSymbol("Ct", q, p)  # -C(t)^T is the lower-left block, q x p
    PB_shape, Ct_shape = (p, q), Ct.shape
    if PB_shape == Ct_shape:
        return Check(VERIFIED, "P B and C^T have the same shape")
    return Check(CONDITIONAL, f"P B is {PB_shape[0]} x {PB_shape[1]} but C^T is {Ct_shape[0]} x {Ct_shape[1]}: "
                              "consistent iff dim e = dim th", condition="p = q (square B)")


def _kinematic(c2) -> list[Check]:
    A, B, C, Pm = sp.Matrix([[-c2]]), sp.Matrix([[P.w0]]), sp.Matrix([[P.w0]]), sp.Matrix([[1]])
    return [hurwitz(A, label="A = -c2"), positive_definite(Pm, label="P = 1"),
            identical(Pm * B, C.T, label="P B - C^T"),
            negative_definite(A.T * Pm + Pm * A, label="A^T P + P A = -2 c2")]


def _dynamic_printed() -> Check:
    """Any symmetric P with P B = C for B = C = [I; 0] w_0 has a zero (1,1) block in A^T P + P A."""
    p11, p12, p22 = sp.symbols("p11 p12 p22", real=True)
    Pm = sp.Matrix([[p11, p12], [p12, p22]])
    A = sp.Matrix([[0, -1], [P.c3, -P.c4]])
    B = sp.Matrix([[P.w0], [0]])
    sol = sp.solve(list(Pm * B - B), [p11, p12], dict=True)
    if len(sol) != 1:
        return Check(REFUTED, f"P B = C has solutions {sol}")
    Ps = Pm.subs(sol[0])
    M = sp.simplify(A.T * Ps + Ps * A)
    if M[0, 0] == 0:
        return Check(REFUTED, f"P B = C forces P = {one_line(Ps)} (w_0 != 0), and then A^T P + P A = {one_line(M)} "
                              "has (1,1) entry 0: never negative definite", residual=M)
    return negative_definite(M, label="A^T P + P A")


def _dynamic_corrected() -> Check:
    """In coordinates (e_x, e_v, sqrt(c3) e_y), P = diag(c3, 1): P B~ = C~, Q = diag(0, 2 c4) >= 0 only."""
    A = sp.Matrix([[0, -1], [P.c3, -P.c4]])
    Pm = sp.diag(P.c3, 1)
    Bt = sp.Matrix([[P.w0 / sp.sqrt(P.c3)], [0]])        # e_x' = ... + w_0 c3^(-1/2) y~
    Ct = sp.Matrix([[P.w0 * sp.sqrt(P.c3)], [0]])        # y~' = -w_0 c3^(1/2) e_x = -C~^T [e_x; e_v]
    M = A.T * Pm + Pm * A
    return all_hold([hurwitz(A, label="A"), positive_definite(Pm, label="P = diag(c3, 1)"),
                     identical(Pm * Bt, Ct, label="P B~ - C~"),
                     identical(M, sp.diag(0, -2 * P.c4), label="A^T P + P A + diag(0, 2 c4)"),
                     negative_semidefinite(M, label="A^T P + P A")],
                    label="corrected coordinates")


def claims(ctx, earlier=None) -> list:
    out = [claim("T21.dimensions", ["(9)"], "P B = C^T, for (9) with lower-left block -C(t)^T", _dimensions(),
                 correction="P B = C (C is dim e x dim th, like B)",
                 correction_check=Check(VERIFIED, "P B and C are both dim e x dim th"))]
    if ctx.robot_model is KINEMATIC:
        out.append(claim("T21.at-8", ["(8)", "(9)"],
                         "(8) is of the form (9) with A = -c2, B = C = w_0, and satisfies the hypotheses with P = 1",
                         all_hold(_kinematic(P.c2), label="hypotheses at (8)")))
        out.append(claim("T21.at-20", ["(20)", "(9)"],
                         "(20) satisfies Theorem 2.1 with A = -C2, B = C = w_0 I, P = I (per robot, c2i > 0)",
                         all_hold(_kinematic(P.c2), label="per-robot block of (20)")))
        out.append(claim("T21.PE-8", ["(10)", "(11)"], "B^T B = |w_0|^2, so (10) is (11)",
                         identical(sp.Matrix([[P.w0]]).T * sp.Matrix([[P.w0]]), sp.Matrix([[P.w0**2]]))))
    else:
        A = sp.Matrix([[0, -1, P.w0], [P.c3, -P.c4, 0], [-P.w0, 0, 0]])
        out.append(claim("T21.at-32", ["(32)", "(9)"],
                         "(32) is of the form (9) with A = [[0, -I], [C3, -C4]], B = C = [I; 0] w_0, and Theorem 2.1 "
                         "applies: P = P^T > 0, A^T P + P A = -Q negative definite, P B = C^T",
                         _dynamic_printed(),
                         correction="no P satisfies the printed hypotheses. In coordinates (e_x, e_v, C3^(1/2) e_y) "
                                    "P = diag(C3, I) gives P B~ = C~ but A^T P + P A = -diag(0, 2 C4) is only negative "
                                    "SEMIdefinite: Theorem 2.1 as printed does not apply to (32); UGES of (32) needs "
                                    "another argument (the decay-rate certificate of `formation-verify certify`)",
                         correction_check=_dynamic_corrected()))
        out.append(claim("T21.32-constant", ["(32)"],
                         "for constant w_0, f1 of (32) is Hurwitz (the necessity of PE: not for w_0 = 0)",
                         hurwitz(A, label="f1 of (32), constant w_0"),
                         correction="f1 of (32) with constant w_0 is Hurwitz iff w_0 != 0 (c3, c4 > 0)",
                         correction_check=hurwitz(A.subs(P.w0, sp.Symbol("w", positive=True)),
                                                  label="f1 with w_0 = w > 0")))
    return out
