"""The robot models as the numeric layer sees them: one declaration per model.

# MODEL-SPECIFIC: this module is the ONE place of the numeric layer, the simulation,
# the scenarios and the C export where the paper's two models are named.  Every other
# module looks a model up with :func:`get_model` and works generically over its
# declaration: the plant state (pose plus optional velocity states), the controller
# inputs, whether the controller needs the leader's acceleration, gains and parameters.
# When the registry ``formation_verify.models`` lands, :func:`get_model` becomes that
# registry's and the table below goes away (the presentation names stay or move there).

Facts of a declaration (names as the planned registry's :class:`RobotModel`):

* ``plant_state`` - names of the global plant state, the pose ``x, y, th`` first, then
  the velocity states (``velocity_states``, pair symbols; empty for (1));
* ``inputs`` - pair symbols of the controller outputs, which drive the plant;
* ``controller()`` - ``{input: expression in pair symbols}``, (15) or (26);
* ``velocity_recursion()`` - the velocity states in terms of the leader's velocities and
  the errors, (24) (empty without velocity states); the velocity errors used by the
  controller are this recursion solved for the error symbols;
* ``closed_loop()`` - the derived closed-loop pair error dynamics, (16) or (27);
* ``plant_rules(robot, inputs)`` - derivative rules of the plant, (1) or (22);
* ``uses_leader_acceleration``, ``gains``, ``parameters`` (name -> default),
  ``paper_gains(n)`` (the gains of the paper's Section 4 for n robots).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import sympy as sp

from formation_verify.errors import SpecError
from formation_verify.symbolic import pair as _pair
from formation_verify.symbolic.models import Unicycle
from formation_verify.symbolic.symbols import PAIR as P

__all__ = ["NumericModel", "MODEL_NAMES", "get_model", "POSE_NAMES", "DRIVE_CHANNELS"]

#: Names of the pose part of every plant state (global frame), the arguments of (13).
POSE_NAMES: tuple[str, str, str] = ("x", "y", "th")
#: Disturbance channels adding to the velocities that drive the kinematics (1).
DRIVE_CHANNELS: tuple[str, str] = ("v", "w")


@dataclass(frozen=True)
class NumericModel:
    """A robot model's facts used by the numeric layer (see the module docstring)."""

    name: str
    gains: tuple[str, ...]
    parameters: Mapping[str, int]
    error_state: tuple[sp.Symbol, ...]
    plant_state: tuple[str, ...]
    inputs: tuple[sp.Symbol, ...]
    velocity_states: tuple[sp.Symbol, ...]
    uses_leader_acceleration: bool
    controller: Callable[[], dict[sp.Symbol, sp.Expr]]
    velocity_recursion: Callable[[], dict[sp.Symbol, sp.Expr]]
    closed_loop: Callable[[], Any]
    plant_rules: Callable[[Unicycle, tuple[sp.Expr, ...]], dict[sp.Expr, sp.Expr]]
    paper_gains: Callable[[int], dict[str, Any]]
    equations: Mapping[str, str] = field(default_factory=dict)
    # presentation (names of Function arguments and of the C API, units)
    input_names: tuple[str, ...] = ()
    input_group: str = "u"
    parameter_group: str = "parameters"
    gain_units: str = ""
    parameter_units: str = ""
    input_units: str = ""


# MODEL-SPECIFIC: the two models of the paper ----------------------------------------------
_DECLARATIONS: dict[str, NumericModel] = {
    "kinematic": NumericModel(
        name="kinematic", gains=("c1", "c2"), parameters={}, error_state=(P.e_x, P.e_y, P.e_th),
        plant_state=POSE_NAMES, inputs=(P.v, P.w), velocity_states=(), uses_leader_acceleration=False,
        controller=_pair.kinematic_controller, velocity_recursion=dict,
        closed_loop=_pair.kinematic_closed_loop,
        plant_rules=lambda robot, inputs: robot.kinematics(),
        paper_gains=lambda n: {"c1": 2, "c2": 5},
        equations={"plant": "(1)", "controller": "(15)", "closed_loop": "(16)", "recursion": "(15)"},
        input_names=("v", "w"), input_group="vw", parameter_group="parameters",
        gain_units="c1 [1/s], c2 [1/s] (> 0)", input_units="(out) v [m/s], w [rad/s]"),
    "dynamic": NumericModel(
        name="dynamic", gains=("c3", "c4", "c5", "c6"), parameters={"m": 1, "j": 1},
        error_state=(P.e_x, P.e_y, P.e_th, P.e_v, P.e_w), plant_state=POSE_NAMES + ("v", "w"),
        inputs=(P.u1, P.u2), velocity_states=(P.v, P.w), uses_leader_acceleration=True,
        controller=_pair.dynamic_controller,
        velocity_recursion=lambda: {P.v: P.vL + P.e_v, P.w: P.wL + P.e_w},  # (24)
        closed_loop=_pair.dynamic_closed_loop,
        plant_rules=lambda robot, inputs: robot.force_controlled(*inputs, P.m, P.j),
        paper_gains=lambda n: {"c3": [12] + [17] * (n - 1), "c4": 5, "c5": 10, "c6": 10},
        equations={"plant": "(22)", "controller": "(26)", "closed_loop": "(27)", "recursion": "(24)"},
        input_names=("u1", "u2"), input_group="u", parameter_group="inertia",
        gain_units="c3 [1/s^2], c4 [1/s], c5 [1/s^2], c6 [1/s] (> 0)",
        parameter_units="mass m [kg], inertia j [kg m^2]", input_units="(out) force u1 [N], torque u2 [N m]"),
}
# ------------------------------------------------------------------------------------------

#: Names of the declared models, in declaration order.
MODEL_NAMES: tuple[str, ...] = tuple(_DECLARATIONS)


def get_model(name: str) -> NumericModel:
    """The declaration of model ``name``; SpecError (key ``model``) for an unknown name."""
    try:
        return _DECLARATIONS[name]
    except (KeyError, TypeError):
        raise SpecError("model", f"expected one of {', '.join(repr(m) for m in MODEL_NAMES)}, "
                                 f"got {name!r}") from None
