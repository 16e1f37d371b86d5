"""Evaluate the paper's printed block-matrix statements row by row, robot by robot.

The compact forms (17), (20), (28)-(32) are printed as grids of n x n diagonal
blocks; robot i's row of block row r is ``sum_c entry_rc(i) * state_c(i) + psi_r(i)``.
Evaluating per robot keeps the cost linear in n (no 3n x 3n sympy matrices).
"""
from __future__ import annotations

from typing import Sequence

import sympy as sp

from formation_verify.paper import BLOCKS, block_entry
from formation_verify.symbolic.stacked import Stack
from formation_verify.symbolic.symbols import PAIR

__all__ = ["printed_rows", "psi_rows"]


def _entry(text: str, key: str, stack: Stack, i: int) -> sp.Expr:
    if text.strip() in ("W", "-W"):
        w = BLOCKS[key]["W"]
        text = text.replace("W", f"({w})")
    return stack.instantiate(block_entry(text), i)


def psi_rows(key: str, stack: Stack, i: int, order: Sequence[int] | None = None) -> list[sp.Expr]:
    """Robot i's entries of a printed stacked perturbation (18) or (29), in printed order."""
    blocks = BLOCKS[key]["blocks"]
    if order is not None:
        blocks = [blocks[k] for k in order]
    return [stack.instantiate(block_entry(b), i) for b in blocks]


def printed_rows(key: str, stack: Stack, i: int, *, psi_order: Sequence[int] | None = None,
                 with_psi: bool = True) -> list[sp.Expr]:
    """Robot i's rows of the printed statement ``key``, one per block row."""
    spec = BLOCKS[key]
    r = stack.renaming(i)
    state = [r[getattr(PAIR, name)] for name in spec["state"]]
    rows = [sum((_entry(e, key, stack, i) * x for e, x in zip(row, state)), sp.Integer(0))
            for row in spec["grid"]]
    if with_psi and "psi" in spec:
        rows = [a + b for a, b in zip(rows, psi_rows(spec["psi"], stack, i, psi_order))]
    return rows
