"""Pieces of argument that Propositions 3.1 and 3.2 share (same shape, other model)."""
from __future__ import annotations

import sympy as sp

from formation_verify.bounds import growth_bound, superlinear_witness, trig_lemmas
from formation_verify.symbolic.cascade import bound_table, deviation_rows, f2_rows, g_rows, pair_f1
from formation_verify.claims import INCONCLUSIVE, REFUTED, VERIFIED, Check, all_positive, identical, independent_of
from formation_verify.certification.reference import persistently_exciting, sup_bound
from formation_verify.proof import all_hold
from formation_verify.symbolic.stacked import robot
from formation_verify.symbolic.symbols import PAIR, t


def velocity_sum_induction(stack, kind: str) -> Check:
    """The sums printed after (16), (18), (27), (29): v_i, w_i = reference + sum over the path to R0.

    Induction down the tree on the one-step recursion of ``stack.velocity_definition``:
    base (leader R0) and step (leader already of the summed form), both exact.
    """
    sigma = sp.Symbol("Sigma_L", real=True)  # the leader's accumulated sum
    base_ref = PAIR.w0 if kind == "w" else PAIR.v0
    checks = []
    for i in stack.robots:
        lead = stack.leader(i)
        r = robot(i)
        own = r.w if kind == "w" else r.v
        step = stack.velocity_definition(i)[own]
        lead_sym = robot(lead).w if kind == "w" else robot(lead).v
        increment = sp.expand(step - lead_sym)
        if lead == 0:
            hyp = step
            target = base_ref + increment
        else:
            hyp = step.xreplace({lead_sym: base_ref + sigma})
            target = base_ref + sigma + increment
        # the increment must be robot i's own term only (no other robot's state)
        foreign = increment.free_symbols - set(stack.state(i)) - set(robot(i).gains.values())
        if foreign:
            return Check(REFUTED, f"robot {i}: the increment of {own} involves {sorted(map(str, foreign))}")
        if sp.expand(hyp - target) != 0:
            return Check(REFUTED, f"robot {i}: {own} = {step} is not the leader's sum plus {increment}")
        checks.append(increment)
    return Check(VERIFIED, f"{kind}_i = {kind}_0 + sum over the path from R1 to R_i of each robot's own term "
                           f"(induction over {stack.n} robots; increment of robot 1: {sp.sstr(checks[0])})")


def printed_sum_is_path_sum(formation) -> Check:
    """The printed sums run over j = 1..i; they are path sums iff the tree is the chain."""
    bad = [i for i in range(1, formation.n + 1) if formation.path_to_root(i) != tuple(range(1, i + 1))]
    if not bad:
        return Check(VERIFIED, f"the path from R1 to R_i is (1, ..., i) for all {formation.n} robots (chain)")
    i = bad[0]
    return Check(REFUTED, f"robot {i}: path to R0 is {formation.path_to_root(i)}, not 1..{i}",
                 residual=str(formation.path_to_root(i)))


def heading_offsets_zero(formation) -> Check:
    bad = [(i, formation.offset(i)[2]) for i in range(1, formation.n + 1) if formation.offset(i)[2] != 0]
    if not bad:
        return Check(VERIFIED, "every heading offset dth of (13c) is 0 in this set-up")
    return Check(REFUTED, f"heading offsets {bad[:3]}{'...' if len(bad) > 3 else ''} are not 0",
                 residual=str(bad[:3]))


def offsets_note(offsets_ok: Check) -> str:
    """Evidence suffix: does this set-up meet the dth = 0 condition of (14)/(16)/(25)/(27)?"""
    return ("this set-up satisfies it (every dth = 0)" if offsets_ok.holds
            else f"this set-up does NOT: {offsets_ok.evidence}")


def cascade_check(stack) -> Check:
    """f2 does not depend on x1 (of any robot), robot by robot."""
    x1 = set().union(*(stack.x1(k) for k in stack.robots))
    for i in stack.robots:
        for row in f2_rows(stack, i):
            deps = row.free_symbols & x1
            if deps:
                return independent_of(row, deps, label=f"f2 row of robot {i}")
    return Check(VERIFIED, f"f2 is free of x1 for all {stack.n} robots")


def g_vanishes(stack) -> Check:
    for i in stack.robots:
        zero = stack.x2_zero(i)
        for row in g_rows(stack, i):
            if sp.expand(row.xreplace(zero)) != 0:
                return identical(row.xreplace(zero), 0, label=f"g row of robot {i} at x2 = 0")
    return Check(VERIFIED, f"g(t, x1, 0) = 0 for all {stack.n} robots")


def growth_check(stack, gains) -> tuple[Check, sp.Expr | None, sp.Expr | None]:
    """(38) with explicit theta1, theta2 for this tree and these gains, plus the lemmas used."""
    lemmas = [c for _, c in trig_lemmas()]
    lem = all_hold(lemmas, label="lemmas |sin x| <= |x|, |cos x - 1| <= |x|")
    if lem.verdict != VERIFIED:
        return lem, None, None
    table = bound_table(stack, gains)
    rows = [sp.expand(d.xreplace(gains)) for i in stack.robots for d in deviation_rows(stack, i)]
    out, th1, th2 = growth_bound(rows, table)
    if out.verdict == INCONCLUSIVE and "degree" in out.evidence:
        x1 = [s for i in stack.robots for s in stack.x1(i)]
        x2 = [s for i in stack.robots for s in stack.x2(i)]
        raw = [g.xreplace(gains) for i in stack.robots for g in g_rows(stack, i)]
        return superlinear_witness(raw, x1, x2), None, None
    return out, th1, th2


def gains_positive(spec, names) -> Check:
    vals = {f"{n}_{i}": spec.gains.of(n, i) for n in names for i in range(1, spec.robots + 1)}
    return all_positive(vals, label=", ".join(f"{n}i" for n in names))


def reference_bounds(spec) -> tuple[Check, sp.Expr | None]:
    """(19): sup|v0|, sup|w0|, sup|w0'| finite; b_mu is their maximum."""
    ref = spec.reference
    parts = [sup_bound(ref.v0_expr, t, label="v0"), sup_bound(ref.w0_expr, t, label="w0"),
             sup_bound(sp.diff(ref.w0_expr, t), t, label="w0'")]
    for c, _ in parts:
        if c.verdict != VERIFIED:
            return c, None
    b = sp.Max(*(b for _, b in parts))
    return Check(VERIFIED, f"b_mu = max(sup|v0|, sup|w0|, sup|w0'|) <= {b}"), b


def necessity_check(model) -> Check:
    """The "only if": with w_0 = 0 (not PE) the derived f1 has the eigenvalue 0, so (20)/(32) is not UGES."""
    f1 = pair_f1(model)
    x1 = list(f1)
    A = sp.Matrix([[sp.diff(row, x) for x in x1] for row in f1.values()]).subs(PAIR.w0, 0)
    s = sp.Symbol("s")
    cp = A.charpoly(s)
    if cp.eval(0) == 0:
        return Check(VERIFIED, f"with w_0 = 0 the derived f1 has char. poly {sp.sstr(cp.as_expr())}: eigenvalue 0, "
                               "the states along its kernel never decay")
    return Check(REFUTED, f"with w_0 = 0 the derived f1 has no eigenvalue 0: char. poly {sp.sstr(cp.as_expr())}")


def reference_pe(spec) -> Check:
    return persistently_exciting(spec.reference.w0_expr, t)[0]
