"""The paper's printed statements, transcribed literally (Dasdemir & Loria 2014).

These are *data*: the claims hold them against the derivation, they are never the
source of a number. Each entry keeps the statement as printed (``text``, the
notation of ``shared/paper/equations.md``) and its transcription into the symbols
of the generic pair (``expr``), read by the same whitelist parser as user input.

Notation of the transcriptions (pair of follower R_i and its leader):
``e_x, e_y, e_th, e_v, e_w`` are e_ix, e_iy, e_ith, e_iv, e_iw; ``v, w`` are v_i, w_i;
``v_L, w_L`` are v_(i-1), w_(i-1); ``vdot_L, wdot_L`` the leader's accelerations;
``v_0, w_0`` the reference; ``c1 ... c6`` are c1i ... c6i.
Block-matrix statements ((17), (28)-(32)) are transcribed as grids of diagonal
blocks (``BLOCKS``), which is how they are printed.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import sympy as sp

from formation_verify.expr import parse_expression
from formation_verify.symbolic.symbols import PAIR

__all__ = ["Printed", "printed", "texts", "read_vector", "PRINTED", "BLOCKS", "read"]


@dataclass(frozen=True)
class Printed:
    """One printed equation: its number, the text as printed and the transcription."""

    number: str
    text: str
    source: str

    @property
    def expr(self) -> sp.Expr:
        return read(self.source, key=self.number)


def read(source: str, *, key: str = "paper") -> sp.Expr:
    """Parse a transcription with the whitelist parser and map names onto the pair's symbols."""
    names = PAIR.by_name()
    expr = parse_expression(source, key=key, variables=tuple(names))
    return expr.xreplace({sp.Symbol(n, real=True): s for n, s in names.items()})


_P = Printed
PRINTED: dict[str, Printed] = {p.number: p for p in [
    # Section 2: R1 tracking R0
    _P("(3a)", "e_1x' = w_1 e_1y - v_1 + v_0 cos e_1th", "w*e_y - v + v_0*cos(e_th)"),
    _P("(3b)", "e_1y' = -w_1 e_1x + v_0 sin e_1th", "-w*e_x + v_0*sin(e_th)"),
    _P("(3c)", "e_1th' = w_0 - w_1", "w_0 - w"),
    _P("(5a)", "v_1 = v_0(t) + c2 e_1x", "v_0 + c2*e_x"),
    _P("(5b)", "w_1 = w_0(t) + c1 e_1th", "w_0 + c1*e_th"),
    _P("(6a)", "e_1x' = [w_0 e_1y - c2 e_1x] + [c1 e_1th e_1y + v_0 (cos e_1th - 1)]",
       "(w_0*e_y - c2*e_x) + (c1*e_th*e_y + v_0*(cos(e_th) - 1))"),
    _P("(6b)", "e_1y' = [-w_0 e_1x] + [-c1 e_1th e_1x + v_0 sin e_1th]",
       "(-w_0*e_x) + (-c1*e_th*e_x + v_0*sin(e_th))"),
    _P("(6c)", "e_1th' = -c1 e_1th", "-c1*e_th"),
    _P("(8)", "[e_1x'; e_1y'] = [[-c2, w_0(t)], [-w_0(t), 0]] [e_1x; e_1y]", "unused: see BLOCKS['(8)']"),
    _P("(8)g", "g(t, e_1xy, e_th) := [c1 e_1th e_1y + v_0(t)(cos e_1th - 1); -c1 e_1th e_1x + v_0(t) sin e_1th]",
       "unused: see BLOCKS['(8)g']"),
    # Section 3.1: kinematic formation
    _P("(14a)", "e_ix' = w_i e_iy - v_i + v_(i-1) cos e_ith", "w*e_y - v + v_L*cos(e_th)"),
    _P("(14b)", "e_iy' = -w_i e_ix + v_(i-1) sin e_ith", "-w*e_x + v_L*sin(e_th)"),
    _P("(14c)", "e_ith' = w_(i-1) - w_i", "w_L - w"),
    _P("(15a)", "w_i = w_(i-1) + c1i e_ith", "w_L + c1*e_th"),
    _P("(15b)", "v_i = v_(i-1) + c2i e_ix", "v_L + c2*e_x"),
    _P("(16a)", "e_ix' = w_(i-1) e_iy - c2i e_ix + [c1i e_ith e_iy + v_(i-1)(cos e_ith - 1)]",
       "w_L*e_y - c2*e_x + (c1*e_th*e_y + v_L*(cos(e_th) - 1))"),
    _P("(16b)", "e_iy' = -w_(i-1) e_ix + [-c1i e_ith e_ix + v_(i-1) sin e_ith]",
       "-w_L*e_x + (-c1*e_th*e_x + v_L*sin(e_th))"),
    _P("(16c)", "e_ith' = -c1i e_ith", "-c1*e_th"),
    # Section 3.2: dynamic formation
    _P("(25a)", "e_ix' = w_(i-1) e_iy - v_(i-1) + v_(i-1) cos e_ith - e_iv + e_iw e_iy",
       "w_L*e_y - v_L + v_L*cos(e_th) - e_v + e_w*e_y"),
    _P("(25b)", "e_iy' = -w_(i-1) e_ix + v_(i-1) sin e_ith - e_iw e_ix", "-w_L*e_x + v_L*sin(e_th) - e_w*e_x"),
    _P("(25c)", "e_ith' = w_(i-1) - (e_iw + w_(i-1))", "w_L - (e_w + w_L)"),
    _P("(25d)", "e_iv' = u_1i / m_i - v_(i-1)'", "u_1/m - vdot_L"),
    _P("(25e)", "e_iw' = u_2i / j_i - w_(i-1)'", "u_2/j - wdot_L"),
    _P("(26a)", "u_1i = m_i (v_(i-1)' + c3i e_ix - c4i e_iv)", "m*(vdot_L + c3*e_x - c4*e_v)"),
    _P("(26b)", "u_2i = j_i (w_(i-1)' + c5i e_ith - c6i e_iw)", "j*(wdot_L + c5*e_th - c6*e_w)"),
    # (27a) uses w_i(t, e_w) = e_iw + w_(i-1), printed after (27); the transcription keeps w_i as `w`.
    _P("(27a)", "e_ix' = w_i(t, e_w) e_iy - e_iv + v_(i-1)[cos e_ith - 1]", "w*e_y - e_v + v_L*(cos(e_th) - 1)"),
    _P("(27b)", "e_iy' = -w_i(t, e_w) e_ix + v_(i-1) sin e_ith", "-w*e_x + v_L*sin(e_th)"),
    _P("(27c)", "e_ith' = -e_iw", "-e_w"),
    _P("(27d)", "e_iv' = c3i e_ix - c4i e_iv", "c3*e_x - c4*e_v"),
    _P("(27e)", "e_iw' = c5i e_ith - c6i e_iw", "c5*e_th - c6*e_w"),
    _P("(27)w", "w_i = e_iw + e_(i-1)w + ... + e_1w + w_0(t)", "e_w + w_L"),
]}


def printed(number: str) -> sp.Expr:
    """The transcription of a printed scalar equation as a sympy expression."""
    return PRINTED[number].expr


def texts(*numbers: str) -> str:
    """The printed statements of several equations, as printed, for a claim's statement."""
    return "; ".join(f"{n} {PRINTED[n].text}" for n in numbers)


def read_vector(*sources: str) -> sp.Matrix:
    """A column of transcriptions (used for corrected statements written in the same notation)."""
    return sp.Matrix([read(s) for s in sources])


# Block-matrix statements as printed: a grid of n x n diagonal blocks acting on the
# stacked state, plus the stacked perturbation; entries are transcriptions of the
# *diagonal entry for robot i* (``W`` is read per statement, see ``W``).
# State order is the printed order of the stacked vector.
BLOCKS: dict[str, dict] = {
    "(17)": {
        "text": "[e_x'; e_y'] = [[-C2, W(t, e_th)], [-W(t, e_th), 0]] [e_x; e_y] + Psi(t, e_x, e_y, e_th)",
        "state": ("e_x", "e_y"),
        "grid": (("-c2", "W"), ("-W", "0")),
        # W(t, e_th) := diag{w_i(t, e_th)}, i in [0, n-1]: robot i's entry is its leader's w.
        "W": "w_L",
        "psi": "(18)",
    },
    "(18)": {
        "text": "Psi = [c1i e_ith e_iy + v_(i-1)(cos e_ith - 1); ... ; -c1i e_ith e_ix + v_(i-1) sin e_ith; ...]",
        "blocks": ("c1*e_th*e_y + v_L*(cos(e_th) - 1)", "-c1*e_th*e_x + v_L*sin(e_th)"),
    },
    "(17b)": {
        "text": "e_th' = -C1 e_th",
        "state": ("e_th",),
        "grid": (("-c1",),),
    },
    "(20)": {
        "text": "f1(t, x) := [[-C2, W(t, 0)], [-W(t, 0), 0]] [e_x; e_y],  W(t, 0) = w_0(t) I",
        "state": ("e_x", "e_y"),
        "grid": (("-c2", "w_0"), ("-w_0", "0")),
    },
    "(20)g": {
        "text": "g(t, x) = Psi(t, e_x, e_y, e_th) + [[0, W(t, e_th) - W(t, 0)], [-W(t, e_th) + W(t, 0), 0]] [e_x; e_y]",
        "state": ("e_x", "e_y"),
        "grid": (("0", "w_L - w_0"), ("-w_L + w_0", "0")),
        "psi": "(18)",
    },
    "(8)": {
        "text": "[e_1x'; e_1y'] = [[-c2, w_0(t)], [-w_0(t), 0]] [e_1x; e_1y]",
        "state": ("e_x", "e_y"),
        "grid": (("-c2", "w_0"), ("-w_0", "0")),
    },
    "(8)g": {
        "text": "g(t, e_1xy, e_th) := [c1 e_1th e_1y + v_0(t)(cos e_1th - 1); -c1 e_1th e_1x + v_0(t) sin e_1th]",
        "blocks": ("c1*e_th*e_y + v_0*(cos(e_th) - 1)", "-c1*e_th*e_x + v_0*sin(e_th)"),
    },
    "(28)": {
        "text": "[e_x'; e_v'; e_y'] = [[0, -I, W(t, e_w)], [C3, -C4, 0], [-W(t, e_w), 0, 0]] [e_x; e_v; e_y] + Psi2(t, e_v, e_th)",
        "state": ("e_x", "e_v", "e_y"),
        "grid": (("0", "-1", "W"), ("c3", "-c4", "0"), ("-W", "0", "0")),
        # W(t, e_w) = diag{w_i(t, e_w)}: robot i's own w_i = e_iw + w_(i-1).
        "W": "w",
        "psi": "(29)",
    },
    "(29)": {
        "text": "Psi2 = [(Cos e_th - I) v; Sin e_th v; 0_(n x 1)],  v := [v_0 ... v_(n-1)]^T",
        "blocks": ("(cos(e_th) - 1)*v_L", "sin(e_th)*v_L", "0"),
    },
    "(30)": {
        "text": "[e_th'; e_w'] = [[0, -I], [C5, -C6]] [e_th; e_w]",
        "state": ("e_th", "e_w"),
        "grid": (("0", "-1"), ("c5", "-c6")),
    },
    "(32)": {
        "text": "f1(t, x1) := [[A, B(t, 0)], [-B(t, 0)^T, 0]] [e_x; e_v; e_y], A := [[0, -I], [C3, -C4]], B(t, 0) = [I; 0] w_0(t)",
        "state": ("e_x", "e_v", "e_y"),
        "grid": (("0", "-1", "w_0"), ("c3", "-c4", "0"), ("-w_0", "0", "0")),
    },
    "(32)g": {
        "text": "g(t, x) = [[0, B(t, e_w) - B(t, 0)], [-B(t, e_w) + B(t, 0), 0]] [e_x; e_v; e_y] + Psi2(t, e_v, e_th)",
        # As printed the lower-left block is -B(t, e_w) + B(t, 0), a 2n x n block placed where the
        # state needs an n x 2n one: the grid below is the printed block shapes, checked in proofs.
        "block_shapes": {"top": (2, 2), "top_right": (2, 1), "bottom_left": (2, 1), "bottom_right": (1, 1)},
        "psi": "(29)",
    },
    "(31)": {
        "text": "f2(t, x2) := [[0, -I], [C5, -C6]] [e_th; e_w]",
        "state": ("e_th", "e_w"),
        "grid": (("0", "-1"), ("c5", "-c6")),
    },
}


@lru_cache(maxsize=None)
def block_entry(text: str) -> sp.Expr:
    """The diagonal entry of a printed block for the generic robot (transcription read once)."""
    return read(text, key="paper block")
