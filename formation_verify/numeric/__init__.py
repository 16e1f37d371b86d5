"""Numeric layer: the sympy derivation translated into CasADi, composed, integrated and compiled.

Every CasADi Function is *translated* from the sympy derivation in
:mod:`formation_verify.symbolic`; no equation is typed in a second time.

* :mod:`~formation_verify.numeric.model_view` - a registered model
  (:mod:`formation_verify.models`) as the numeric layer sees it: :func:`numeric_model`;
* :mod:`~formation_verify.numeric.translate` - sympy -> CasADi (:func:`to_casadi`);
* :mod:`~formation_verify.numeric.functions` - per-robot Functions: controllers (15)/(26),
  plants (1)/(22), the pair error (13)/(2), closed-loop error dynamics (16)/(27);
* :mod:`~formation_verify.numeric.compose` - the n-robot closed loop along the tree;
* :mod:`~formation_verify.numeric.runge_kutta` - Butcher tableaux, fixed-step and embedded steps;
* :mod:`~formation_verify.numeric.build` - the one gcc + ctypes build helper and its cache;
* :mod:`~formation_verify.numeric.adaptive` - the adaptive DOP853 C driver (``c/adaptive_driver.c``).
"""
from __future__ import annotations

from formation_verify.numeric.build import CompiledFunction, compile_function
from formation_verify.numeric.compose import (ModelLike, disturbance_channels, formation_observation, formation_outputs,
                                              formation_rhs, link_function, parameter_names, state_names)
from formation_verify.numeric.model_view import NumericModel, model_names, numeric_model
from formation_verify.numeric.functions import (controller_function, error_function, pair_error_function,
                                                plant_function, reference_plant_function)
from formation_verify.numeric.runge_kutta import (ADAPTIVE_METHODS, RK_METHODS, butcher_tableau,
                                                  dop853_dense_coefficients, dop853_error_weights,
                                                  embedded_runge_kutta_step, explicit_stages, runge_kutta_step)
from formation_verify.numeric.translate import SUPPORTED_FUNCTIONS, TranslationError, to_casadi

__all__ = [
    "TranslationError", "SUPPORTED_FUNCTIONS", "to_casadi",
    "NumericModel", "numeric_model", "model_names",
    "pair_error_function", "controller_function", "plant_function", "reference_plant_function", "error_function",
    "ModelLike", "state_names", "parameter_names", "disturbance_channels", "link_function",
    "formation_rhs", "formation_observation", "formation_outputs",
    "RK_METHODS", "ADAPTIVE_METHODS", "butcher_tableau", "explicit_stages", "runge_kutta_step",
    "dop853_error_weights", "dop853_dense_coefficients", "embedded_runge_kutta_step",
    "CompiledFunction", "compile_function",
]
