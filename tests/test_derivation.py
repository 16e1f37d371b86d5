"""The derived error dynamics, asserted exactly: each residual simplifies to 0."""
from __future__ import annotations

import sympy as sp

from formation_verify.symbolic import pair
from formation_verify.symbolic.symbols import PAIR as P


def _zero(a, b) -> bool:
    return sp.simplify(sp.expand_trig(sp.expand(a - b))) == 0


def test_kinematic_error_dynamics_eq14_with_heading_offset():
    ed = pair.open_loop("kinematic")
    assert ed.residual_global == ()
    assert _zero(ed.rhs[P.e_x], P.w * P.e_y - P.v + P.vL * sp.cos(P.e_th + P.dth))
    assert _zero(ed.rhs[P.e_y], -P.w * P.e_x + P.vL * sp.sin(P.e_th + P.dth))
    assert _zero(ed.rhs[P.e_th], P.wL - P.w)


def test_kinematic_closed_loop_eq16():
    cl = pair.closed_loop("kinematic")
    assert _zero(cl.rhs[P.e_x], P.wL * P.e_y - P.c2 * P.e_x + P.c1 * P.e_th * P.e_y
                 + P.vL * (sp.cos(P.e_th + P.dth) - 1))
    assert _zero(cl.rhs[P.e_y], -P.wL * P.e_x - P.c1 * P.e_th * P.e_x + P.vL * sp.sin(P.e_th + P.dth))
    assert _zero(cl.rhs[P.e_th], -P.c1 * P.e_th)


def test_leader_closed_loop_eq6_has_no_offsets():
    cl = pair.leader_closed_loop()
    assert _zero(cl.rhs[P.e_x], P.w0 * P.e_y - P.c2 * P.e_x + P.c1 * P.e_th * P.e_y + P.v0 * (sp.cos(P.e_th) - 1))
    assert not (cl.rhs[P.e_x].free_symbols & {P.dx, P.dy, P.dth, P.vL, P.wL})


def test_dynamic_error_dynamics_eq25_and_closed_loop_eq27():
    ed = pair.open_loop("dynamic")
    assert ed.residual_global == ()
    assert _zero(ed.rhs[P.e_v], P.u1 / P.m - P.vL_dot)
    assert _zero(ed.rhs[P.e_w], P.u2 / P.j - P.wL_dot)
    cl = pair.closed_loop("dynamic")
    assert _zero(cl.rhs[P.e_x], (P.wL + P.e_w) * P.e_y - P.e_v + P.vL * (sp.cos(P.e_th + P.dth) - 1))
    assert _zero(cl.rhs[P.e_v], P.c3 * P.e_x - P.c4 * P.e_v)
    assert _zero(cl.rhs[P.e_w], P.c5 * P.e_th - P.c6 * P.e_w)
    assert _zero(cl.rhs[P.e_th], -P.e_w)


def test_a_wrong_expectation_is_not_zero():
    """The assertion helper itself can fail: a sign error leaves a residual."""
    cl = pair.closed_loop("kinematic")
    assert not _zero(cl.rhs[P.e_x], P.wL * P.e_y + P.c2 * P.e_x + P.c1 * P.e_th * P.e_y)
