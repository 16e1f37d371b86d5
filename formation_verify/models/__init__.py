"""Robot models as declarations, and their registry.

>>> from formation_verify.models import get_model
>>> get_model("kinematic").equations["closed_loop"]
'(16)'

A user's model subclasses :class:`RobotModel` (``plant_rules`` and ``controller``) and is
registered with :func:`register_model` (from Python), or shipped by an installed package as an
entry point of the group ``formation_verify.models`` (then every command accepts its name).
"""
from formation_verify.models.base import RobotModel, Unicycle, unicycle
from formation_verify.models.registry import (ENTRY_POINT_GROUP, get_model, load_plugins, model_names,
                                              register_model, registered_models, unregister_model)
from formation_verify.models.paper import DYNAMIC, KINEMATIC, ForceControlledUnicycle, KinematicUnicycle

register_model(KINEMATIC)
register_model(DYNAMIC)

__all__ = ["RobotModel", "Unicycle", "unicycle", "get_model", "model_names", "register_model", "load_plugins",
           "ENTRY_POINT_GROUP",
           "registered_models", "unregister_model", "KINEMATIC", "DYNAMIC", "KinematicUnicycle",
           "ForceControlledUnicycle"]
