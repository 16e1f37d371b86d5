"""Symbolic core: models, controllers and error dynamics derived with sympy.

The derived expressions are the toolkit's single source of truth; see
:mod:`formation_verify.symbolic.pair` (one leader-follower pair) and
:mod:`formation_verify.symbolic.stacked` (the tree of n robots).
"""
from formation_verify.symbolic.pair import (  # noqa: F401
    ErrorDynamics, dynamic_closed_loop, dynamic_controller, dynamic_error_dynamics,
    kinematic_closed_loop, kinematic_controller, kinematic_error_dynamics,
    leader_closed_loop, leader_error_dynamics,
)
from formation_verify.symbolic.stacked import Stack, robot  # noqa: F401
from formation_verify.symbolic.symbols import PAIR, PairSymbols, t  # noqa: F401

__all__ = [
    "PAIR", "PairSymbols", "t", "ErrorDynamics", "Stack", "robot",
    "kinematic_error_dynamics", "dynamic_error_dynamics", "kinematic_controller", "dynamic_controller",
    "kinematic_closed_loop", "dynamic_closed_loop", "leader_error_dynamics", "leader_closed_loop",
]
