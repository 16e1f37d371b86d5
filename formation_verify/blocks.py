"""The paper's printed block-matrix statements, row by row, for the generic pair.

The compact forms (17), (20), (28)-(32) are printed as grids of n x n diagonal
blocks; robot i's row of block row r is ``sum_c entry_rc(i) * state_c(i) + psi_r(i)``,
where every entry is a transcription of the *diagonal entry for robot i* in pair
symbols. So robot i's rows are the pair rows returned here under robot i's renaming
(:meth:`~formation_verify.symbolic.stacked.Stack.instantiate`): the proofs compare
them with the derived pair rows once per substitution class
(:func:`formation_verify.proof.rows_identical`), and the cost does not grow with n.
"""
from __future__ import annotations

from typing import Sequence

import sympy as sp

from formation_verify.paper import BLOCKS, block_entry
from formation_verify.symbolic.symbols import PAIR

__all__ = ["printed_rows", "psi_rows"]


def _entry(text: str, key: str) -> sp.Expr:
    if text.strip() in ("W", "-W"):
        w = BLOCKS[key]["W"]
        text = text.replace("W", f"({w})")
    return block_entry(text)


def psi_rows(key: str, order: Sequence[int] | None = None) -> list[sp.Expr]:
    """The pair's entries of a printed stacked perturbation (18) or (29), in printed order (or ``order``)."""
    blocks = BLOCKS[key]["blocks"]
    if order is not None:
        blocks = [blocks[k] for k in order]
    return [block_entry(b) for b in blocks]


def printed_rows(key: str, *, psi_order: Sequence[int] | None = None, with_psi: bool = True) -> list[sp.Expr]:
    """The pair's rows of the printed statement ``key``, one per block row (pair symbols)."""
    spec = BLOCKS[key]
    state = [getattr(PAIR, name) for name in spec["state"]]
    rows = [sum((_entry(e, key) * x for e, x in zip(row, state)), sp.Integer(0)) for row in spec["grid"]]
    if with_psi and "psi" in spec:
        rows = [a + b for a, b in zip(rows, psi_rows(spec["psi"], psi_order))]
    return rows
