"""formation-verify: machine-checked derivations and stability certificates for
leader-follower formation control of unicycles (Dasdemir & Loria, IJC 87(9), 2014).

The package attributes below load lazily, so the command line starts fast (``dir()``
lists them, for tab completion):

>>> import formation_verify as fv
>>> spec = fv.load("formation.toml")                          # doctest: +SKIP
>>> traj = fv.simulate(fv.scenarios.paper("kinematic"))      # doctest: +SKIP
>>> claims = fv.prove(fv.paper_spec("dynamic"))              # doctest: +SKIP
>>> cert = fv.certify("formation.toml")                      # doctest: +SKIP
>>> fig = fv.plots.plot_paths(traj)                          # doctest: +SKIP

``simulate``, ``certify`` and ``prove`` take a config path, a Spec or a Scenario
(:mod:`formation_verify.api`).
"""
from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
from pathlib import Path
from typing import Any

__version__ = "0.1.0"

# attribute -> (module, name in it); name None means the module itself
_LAZY = {
    "load": ("formation_verify.api", "load"),
    "simulate": ("formation_verify.api", "simulate"),
    "certify": ("formation_verify.api", "certify"),
    "prove": ("formation_verify.api", "prove"),
    "monte_carlo": ("formation_verify.simulation", "monte_carlo"),
    "scenarios": ("formation_verify.scenarios", None),
    "plots": ("formation_verify.report.plots", None),
    "paper_spec": ("formation_verify.spec", "paper_spec"),
    "chain_spec": ("formation_verify.spec", "chain_spec"),
    "load_spec": ("formation_verify.spec", "load_spec"),
    "spec_from_dict": ("formation_verify.spec", "spec_from_dict"),
    "init_printing": ("formation_verify.symbolic.latex", "init_printing"),
}

__all__ = ["__version__", *_LAZY]


class _SourceTreeProofs(importlib.abc.MetaPathFinder):
    """Resolve ``formation_verify.proofs`` to the ``proofs/`` folder beside *this* package.

    In a source tree (a checkout, an editable install) ``proofs/`` lives at the top of the
    repository and is mapped to ``formation_verify.proofs`` by setuptools' ``package-dir``.
    An editable install resolves that mapping through a finder of its own, which points at
    the tree that was installed: running a *second* checkout would then take
    ``formation_verify`` from one tree and ``formation_verify.proofs`` from the other. This
    finder, placed first, binds the proofs to the tree this very file comes from. A wheel
    install ships ``formation_verify/proofs/`` inside the package and needs no finder.
    """

    def __init__(self, folder: Path) -> None:
        self.folder = folder

    def find_spec(self, fullname: str, path: Any = None, target: Any = None) -> Any:
        if fullname != __name__ + ".proofs":
            return None
        return importlib.util.spec_from_file_location(
            fullname, self.folder / "__init__.py", submodule_search_locations=[str(self.folder)])


def _bind_proofs() -> None:
    here = Path(__file__).resolve().parent
    source_proofs = here.parent / "proofs"
    if (here / "proofs" / "__init__.py").is_file() or not (source_proofs / "__init__.py").is_file():
        return
    if not any(isinstance(f, _SourceTreeProofs) for f in sys.meta_path):
        sys.meta_path.insert(0, _SourceTreeProofs(source_proofs))


_bind_proofs()


def __getattr__(name: str) -> Any:
    if name not in _LAZY:
        raise AttributeError(f"module 'formation_verify' has no attribute {name!r}")
    module, attr = _LAZY[name]
    mod = importlib.import_module(module)
    value = mod if attr is None else getattr(mod, attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    """The public API (lazy names included, for tab completion) and the module's dunders."""
    return sorted(set(__all__) | {n for n in globals() if n.startswith("__")})
