"""Pieces of argument that Propositions 3.1 and 3.2 share (same shape, other model)."""
from __future__ import annotations

import sympy as sp

from formation_verify.bounds import superlinear_witness, theta_check, trig_lemmas
from formation_verify.symbolic.cascade import (deviation_rows, f2_rows, g_rows, growth_majorant, pair_f1,
                                               pair_f2_rows, pair_g_rows)
from formation_verify.claims import (INCONCLUSIVE, REFUTED, VERIFIED, Check, all_positive, identical, independent_of,
                                     one_line)
from formation_verify.certification.reference import persistently_exciting, sup_bound
from formation_verify.proof import all_hold, class_note, first_failing_class
from formation_verify.symbolic.stacked import robot
from formation_verify.symbolic.symbols import PAIR, t


def _induction_step(stack, i: int, kind: str) -> tuple[Check | None, sp.Expr]:
    """Robot i's step of the induction in its own symbols: (failure or None, its increment)."""
    sigma = sp.Symbol("Sigma_L", real=True)  # the leader's accumulated sum
    base_ref = PAIR.w0 if kind == "w" else PAIR.v0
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
        return Check(REFUTED, f"robot {i}: the increment of {own} involves {sorted(map(str, foreign))}"), increment
    if sp.expand(hyp - target) != 0:
        return Check(REFUTED, f"robot {i}: {own} = {step} is not the leader's sum plus {increment}"), increment
    return None, increment


def velocity_sum_induction(stack, kind: str) -> Check:
    """The sums printed after (16), (18), (27), (29): v_i, w_i = reference + sum over the path to R0.

    Induction down the tree on the pair's one-step recursion (``stack.pair_velocity_recursion``,
    (15)/(24)): base (leader R0) and step (leader already of the summed form), both exact.
    The step of robot i is the pair's step under robot i's renaming, so it is decided once per
    substitution class (:func:`formation_verify.proof.rows_identical` gives the argument): the
    increment tau(rec - v_L) is free of every pair symbol outside the pair's own state and
    gains iff robot i's increment is free of every symbol outside robot i's, because sigma_i
    is one-to-one and maps the pair's state and gains onto robot i's and nothing else there;
    and rec(v_L := v_0 + Sigma) - (v_0 + Sigma + increment) expands to 0 for the pair iff for
    robot i. A failing class is re-derived for its smallest robot, in that robot's symbols.
    """
    sigma = sp.Symbol("Sigma_L", real=True)
    base_ref = PAIR.w0 if kind == "w" else PAIR.v0
    pair_own, pair_lead = (PAIR.w, PAIR.wL) if kind == "w" else (PAIR.v, PAIR.vL)
    rec = stack.pair_velocity_recursion()[pair_own]
    allowed = set(stack.robot_model.error_state) | set(PAIR.gains.values())

    def holds(cls) -> bool:
        step, lead = cls.pair(rec), cls.pair(pair_lead)
        increment = sp.expand(step - lead)
        if increment.free_symbols - allowed:
            return False
        if cls.root_leader:
            hyp, target = step, base_ref + increment
        else:
            hyp, target = step.xreplace({pair_lead: base_ref + sigma}), base_ref + sigma + increment
        return sp.expand(hyp - target) == 0

    bad = first_failing_class(stack, holds)
    if bad is not None:
        failure, _ = _induction_step(stack, bad.representative, kind)
        return failure or Check(INCONCLUSIVE, f"robot {bad.representative}: the pair-level step of {kind} failed "
                                              "but robot's own step did not")
    _, first = _induction_step(stack, stack.robots[0], kind)
    return Check(VERIFIED, f"{kind}_i = {kind}_0 + sum over the path from R1 to R_i of each robot's own term "
                           f"(induction over {stack.n} robots; increment of robot 1: {sp.sstr(first)})"
                           f"{class_note(stack)}")


def printed_sum_is_path_sum(formation) -> Check:
    """The printed sums run over j = 1..i; they are path sums iff the tree is the chain.

    The path of robot i is (1, ..., i) iff every robot j <= i follows j - 1 (induction on i),
    so the first robot whose path is not 1..i is the first robot that does not follow its
    predecessor: one pass over the leaders, O(n).
    """
    bad = next((i for i in range(1, formation.n + 1) if formation.leaders[i - 1] != i - 1), None)
    if bad is None:
        return Check(VERIFIED, f"the path from R1 to R_i is (1, ..., i) for all {formation.n} robots (chain)")
    i = bad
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
    """f2 does not depend on x1 (of any robot), decided once per substitution class.

    Robot i's f2 rows are the pair's f2 rows (``stack.pair_closed_loop``) under its renaming;
    sigma_i maps the pair's x1 onto robot i's x1 and no other pair symbol onto any robot's
    x1, so robot i's rows are free of every robot's x1 iff tau(pair rows) are free of the
    pair's x1 (see :func:`formation_verify.proof.rows_identical`).
    """
    x1_pair = set(stack.robot_model.x1)
    f2 = pair_f2_rows(stack)
    bad = first_failing_class(stack, lambda cls: all(not (cls.pair(r).free_symbols & x1_pair) for r in f2))
    if bad is not None:
        i = bad.representative
        x1 = set().union(*(stack.x1(k) for k in stack.robots))
        for row in f2_rows(stack, i):
            deps = row.free_symbols & x1
            if deps:
                return independent_of(row, deps, label=f"f2 row of robot {i}")
    return Check(VERIFIED, f"f2 is free of x1 for all {stack.n} robots{class_note(stack)}")


def g_vanishes(stack) -> Check:
    """g(t, x1, 0) = 0 for every robot, decided once per substitution class.

    x2 = 0 sets the robot's x2 to 0 and its own and its leader's w to w_0 (``stack.x2_zero``);
    for the pair that is {x2: 0, w: w_0, w_L: w_0}, which robot i's renaming carries to robot
    i's substitution, so the check on tau(pair g) is robot i's check (argument in
    :func:`formation_verify.proof.rows_identical`).
    """
    zero = {**{s: 0 for s in stack.robot_model.x2}, PAIR.w: PAIR.w0, PAIR.wL: PAIR.w0}
    g = pair_g_rows(stack.robot_model)
    bad = first_failing_class(stack, lambda cls: all(sp.expand(cls.pair(r).xreplace(zero)) == 0 for r in g))
    if bad is not None:
        i = bad.representative
        zi = stack.x2_zero(i)
        for row in g_rows(stack, i):
            if sp.expand(row.xreplace(zi)) != 0:
                return identical(row.xreplace(zi), 0, label=f"g row of robot {i} at x2 = 0")
    return Check(VERIFIED, f"g(t, x1, 0) = 0 for all {stack.n} robots{class_note(stack)}")


def psi_vanishes(stack, psi: list, *, name: str, label: str) -> Check:
    """The printed stacked perturbation ``psi`` (pair rows) vanishes at e_th = 0 for every robot.

    Decided once per substitution class (argument in :func:`formation_verify.proof.rows_identical`);
    the first failing class's smallest robot gets the exact residual in its own symbols.
    """
    zero = {PAIR.e_th: 0}
    rows = sp.Matrix(psi)

    def holds(cls) -> bool:
        at = rows.applyfunc(lambda e: cls.pair(e).xreplace(zero))
        return all(sp.expand(e) == 0 for e in at) or identical(at, sp.zeros(*at.shape)).verdict == VERIFIED

    bad = first_failing_class(stack, holds)
    if bad is not None:
        i = bad.representative
        at = sp.Matrix([stack.instantiate(e, i) for e in psi]).xreplace({robot(i).e_th: 0})
        check = identical(at, sp.zeros(*at.shape), label=f"{name} rows of robot {i} at e_th = 0")
        return all_hold([check], label=label)
    return Check(VERIFIED, f"{label}: all {stack.n} checks verified{class_note(stack)}")


def growth_check(stack, gains_of) -> tuple[Check, sp.Expr | None, sp.Expr | None]:
    """(38) with explicit theta1, theta2 for this tree and these gains, plus the lemmas used.

    ``gains_of(i)``: robot i's gain values by name (:meth:`formation_verify.proof.ProofContext.gains_of`).

    The majorant of |g|_1 is accumulated along the tree in one pass
    (:func:`~formation_verify.symbolic.cascade.growth_majorant`, one majorization per
    substitution class and gain values).
    """
    lemmas = [c for _, c in trig_lemmas()]
    lem = all_hold(lemmas, label="lemmas |sin x| <= |x|, |cos x - 1| <= |x|")
    if lem.verdict != VERIFIED:
        return lem, None, None
    gm = growth_majorant(stack, gains_of)

    def gains(robots):
        return {robot(i).gain(name): v for i in robots for name, v in gains_of(i).items()}
    if gm.failed is not None:
        i, j = gm.failed
        row = sp.expand(deviation_rows(stack, i)[j].xreplace(gains([i])))
        k = (i - 1) * len(stack.x1(i)) + j  # the row's index among all robots' rows, robot by robot
        out, th1, th2 = (Check(INCONCLUSIVE, f"row {k} of g has a factor outside the bound table: {one_line(row)}"),
                         None, None)
    else:
        out, th1, th2 = theta_check(gm.total)
    if out.verdict == INCONCLUSIVE and "degree" in out.evidence:
        x1 = [s for i in stack.robots for s in stack.x1(i)]
        x2 = [s for i in stack.robots for s in stack.x2(i)]
        values = gains(stack.robots)
        raw = [g.xreplace(values) for i in stack.robots for g in g_rows(stack, i)]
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
