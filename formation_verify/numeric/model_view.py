"""A registered robot model as the numeric layer sees it: :func:`numeric_model`.

The model is a declaration of :mod:`formation_verify.models` (a
:class:`~formation_verify.models.RobotModel`); nothing here names a model.  The view
collects what the numeric layer, the simulation, the scenarios and the C export read:

* ``plant_state`` - names of the global plant state, the pose ``x, y, th`` first, then
  the velocity states; ``velocity_states`` - their pair symbols (empty when the
  controller commands the velocities, as (15) does);
* ``inputs`` - pair symbols of the controller outputs, which drive the plant;
* ``uses_leader_acceleration``, ``gains``, ``parameters`` (name -> default);
* ``velocity_error_definitions()`` - the velocity errors (24) in global quantities: the
  model's velocity recursion solved for the error symbols (empty without velocity states);
* presentation names of Function arguments and units for the C API, looked up per gain,
  parameter and input *symbol name* (so a model that reuses them is documented alike and a
  new name is shown bare).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Mapping

import sympy as sp

from formation_verify.models import RobotModel, Unicycle, get_model, model_names
from formation_verify.symbolic import pair as _pair
from formation_verify.symbolic.symbols import PAIR as P

__all__ = ["NumericModel", "numeric_model", "model_names", "POSE_NAMES", "DRIVE_CHANNELS", "BODY_VELOCITIES"]

#: Names of the pose part of every plant state (global frame), the arguments of (13).
POSE_NAMES: tuple[str, str, str] = ("x", "y", "th")
#: Disturbance channels adding to the velocities that drive the kinematics (1).
DRIVE_CHANNELS: tuple[str, str] = ("v", "w")
#: Pair symbols of the unicycle body's velocities v_i, w_i (states of a plant that has them).
BODY_VELOCITIES: tuple[sp.Symbol, sp.Symbol] = (P.v, P.w)

# Documentation of the C API, by symbol name (not by model).
_GAIN_UNITS = {"c1": "c1 [1/s]", "c2": "c2 [1/s]", "c3": "c3 [1/s^2]", "c4": "c4 [1/s]", "c5": "c5 [1/s^2]",
               "c6": "c6 [1/s]"}
_PARAMETER_UNITS = {"m": "mass m [kg]", "j": "inertia j [kg m^2]"}
_INPUT_UNITS = {"v": "v [m/s]", "w": "w [rad/s]", "u1": "force u1 [N]", "u2": "torque u2 [N m]"}
#: Name of the parameter argument of the generated Functions, by the parameters' names.
_PARAMETER_GROUPS = {("m", "j"): "inertia"}


@dataclass(frozen=True, eq=False)
class NumericModel:
    """The numeric facts of one registered model (see the module docstring); built by :func:`numeric_model`."""

    model: RobotModel
    name: str
    gains: tuple[str, ...]
    parameters: Mapping[str, int]
    error_state: tuple[sp.Symbol, ...]
    plant_state: tuple[str, ...]
    inputs: tuple[sp.Symbol, ...]
    velocity_states: tuple[sp.Symbol, ...]
    uses_leader_acceleration: bool
    equations: Mapping[str, str]
    input_names: tuple[str, ...]
    input_group: str
    parameter_group: str
    gain_units: str
    parameter_units: str
    input_units: str

    def controller(self) -> dict[sp.Symbol, sp.Expr]:
        """The control law in pair symbols, (15) or (26)."""
        return self.model.controller()

    def velocity_recursion(self) -> dict[sp.Symbol, sp.Expr]:
        """The velocity states in terms of the leader's velocities and the errors, (24); empty without them."""
        return self.model.velocity_recursion() if self.velocity_states else {}

    def closed_loop(self) -> Any:
        """The derived closed-loop pair error dynamics, (16) or (27)."""
        return _pair.closed_loop(self.model)

    def plant_rules(self, body: Unicycle) -> dict[sp.Expr, sp.Expr]:
        """Derivative rules of the body's plant states, (1) or (22)."""
        return self.model.plant_rules(body)

    def paper_gains(self, n: int) -> dict[str, Any] | None:
        """The paper's gains for n robots, or None for a model the paper does not treat."""
        return self.model.paper_gains(n)


def _symbol_name(s: sp.Symbol) -> str:
    return str(s).replace("_", "")


@lru_cache(maxsize=None)
def _view(model: RobotModel) -> NumericModel:
    inputs = tuple(model.inputs)
    names = tuple(_symbol_name(s) for s in inputs)
    parameters = dict(model.parameters)
    return NumericModel(
        model=model, name=model.name, gains=tuple(model.gains), parameters=parameters,
        error_state=tuple(model.error_state), plant_state=tuple(model.plant_state), inputs=inputs,
        velocity_states=BODY_VELOCITIES if model.velocity_states else (),
        uses_leader_acceleration=bool(model.uses_leader_acceleration), equations=dict(model.equations),
        input_names=names, input_group="vw" if inputs == BODY_VELOCITIES else "u",
        parameter_group=_PARAMETER_GROUPS.get(tuple(parameters), "parameters"),
        gain_units=", ".join(_GAIN_UNITS.get(g, g) for g in model.gains) + " (> 0)",
        parameter_units=", ".join(_PARAMETER_UNITS.get(p, p) for p in parameters),
        input_units="(out) " + ", ".join(_INPUT_UNITS.get(n, n) for n in names))


def numeric_model(model: str | RobotModel | NumericModel) -> NumericModel:
    """The numeric view of a registered model (by name or declaration); SpecError (``model``) if unknown.

    Cached per declaration, so a name registered again with another declaration gets a new view.
    """
    if isinstance(model, NumericModel):
        return model
    return _view(get_model(model))
