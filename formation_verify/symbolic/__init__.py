"""Symbolic core: error dynamics derived with sympy from the robot models' declarations.

The derived expressions are the toolkit's single source of truth; see
:mod:`formation_verify.symbolic.symbols` (the pair's symbols, a leaf),
:mod:`formation_verify.symbolic.pair` (one leader-follower pair, any registered model),
:mod:`formation_verify.symbolic.stacked` (the tree of n robots) and
:mod:`formation_verify.symbolic.cascade` (the cascade split (4) of the stack).

The names below load on first use, so that importing the leaf ``symbols`` (as the model
declarations do) does not pull in the derivation, which itself reads the declarations.
"""
from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "PAIR": "symbols", "PairSymbols": "symbols", "t": "symbols",
    "ErrorDynamics": "pair", "pose_errors": "pair", "open_loop": "pair", "controller": "pair",
    "closed_loop": "pair", "leader_error_dynamics": "pair", "leader_closed_loop": "pair",
    "Stack": "stacked", "robot": "stacked",
}

__all__ = list(_LAZY)


def __getattr__(name: str) -> Any:
    if name not in _LAZY:
        raise AttributeError(f"module 'formation_verify.symbolic' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
