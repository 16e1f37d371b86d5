"""The one registry of robot models: name -> :class:`~formation_verify.models.base.RobotModel`.

Order is registration order (the paper's two models first); CLI choices, config
validation and ``prove --model all`` list the models from here.

Installed plug-ins: a package that declares an entry point in the group
:data:`ENTRY_POINT_GROUP` (``[project.entry-points."formation_verify.models"]``,
``mycar = "mypkg.models:MYCAR"``) pointing at a :class:`RobotModel` instance has it
registered the first time a name is looked up that is not registered yet, so that
``model = "mycar"`` works in a config file given to any command.
"""
from __future__ import annotations

from importlib import metadata

from formation_verify.errors import SpecError
from formation_verify.models.base import RobotModel
from formation_verify.symbolic.symbols import declare_gain_names

__all__ = ["ENTRY_POINT_GROUP", "register_model", "unregister_model", "get_model", "model_names",
           "registered_models", "load_plugins"]

#: Entry-point group through which installed packages contribute robot models.
ENTRY_POINT_GROUP = "formation_verify.models"

_MODELS: dict[str, RobotModel] = {}
_PLUGINS_LOADED = False


def register_model(model: RobotModel, *, replace: bool = False) -> RobotModel:
    """Add ``model`` to the registry (``replace=True`` to redefine a name); returns it."""
    if not isinstance(model, RobotModel):
        raise TypeError(f"expected a RobotModel, got {type(model).__name__}")
    if model.name in _MODELS and not replace and _MODELS[model.name] is not model:
        raise ValueError(f"a model named {model.name!r} is already registered")
    _MODELS[model.name] = model
    declare_gain_names(model.all_gains)
    return model


def unregister_model(name: str) -> None:
    """Remove a model (tests register toy models and remove them again)."""
    _MODELS.pop(name, None)


def model_names() -> tuple[str, ...]:
    """Names of the registered models, in registration order."""
    return tuple(_MODELS)


def registered_models() -> tuple[RobotModel, ...]:
    return tuple(_MODELS.values())


def load_plugins() -> tuple[str, ...]:
    """Register the models of installed plug-ins (once); returns the names it registered.

    A plug-in that fails to load, or whose entry point is not a RobotModel, raises
    :class:`SpecError` naming the entry point: a model the user asked for must not vanish silently.
    """
    global _PLUGINS_LOADED
    if _PLUGINS_LOADED:
        return ()
    _PLUGINS_LOADED = True
    added = []
    for entry in metadata.entry_points(group=ENTRY_POINT_GROUP):
        try:
            model = entry.load()
        except Exception as err:  # a plug-in's own import error, reported with its name
            raise SpecError(f"plug-in {entry.name}", f"cannot load {entry.value}: {err}") from None
        if not isinstance(model, RobotModel):
            raise SpecError(f"plug-in {entry.name}", f"{entry.value} is not a RobotModel")
        if model.name not in _MODELS:
            register_model(model)
            added.append(model.name)
    return tuple(added)


def get_model(model: str | RobotModel, key: str = "model") -> RobotModel:
    """The declaration named ``model`` (a declaration is returned as it is).

    Raises :class:`~formation_verify.errors.SpecError` naming ``key`` for an unknown name.
    """
    if isinstance(model, RobotModel):
        return model
    if isinstance(model, str) and model in _MODELS:
        return _MODELS[model]
    if isinstance(model, str) and load_plugins() and model in _MODELS:
        return _MODELS[model]
    got = repr(model) if isinstance(model, (str, int, float, bool)) else f"a {type(model).__name__}"
    names = [repr(n) for n in _MODELS]
    choices = " or ".join(names) if len(names) <= 2 else ", ".join(names[:-1]) + " or " + names[-1]
    raise SpecError(key, f"expected {choices}, got {got}")
