"""formation-verify: machine-checked derivations and stability certificates for
leader-follower formation control of unicycles (Dasdemir & Loria, IJC 87(9), 2014).

The package attributes below load lazily, so the command line starts fast:

>>> import formation_verify as fv
>>> traj = fv.simulate(fv.scenarios.paper("kinematic"))      # doctest: +SKIP
>>> claims = fv.prove(fv.paper_spec("dynamic"))              # doctest: +SKIP
>>> cert = fv.certify(fv.paper_spec("kinematic"))            # doctest: +SKIP
"""
from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

# attribute -> (module, name in it); name None means the module itself
_LAZY = {
    "simulate": ("formation_verify.simulation", "simulate"),
    "monte_carlo": ("formation_verify.simulation", "monte_carlo"),
    "scenarios": ("formation_verify.scenarios", None),
    "prove": ("formation_verify.proof", "prove"),
    "certify": ("formation_verify.certify", "certify"),
    "paper_spec": ("formation_verify.spec", "paper_spec"),
    "chain_spec": ("formation_verify.spec", "chain_spec"),
    "load_spec": ("formation_verify.spec", "load_spec"),
    "spec_from_dict": ("formation_verify.spec", "spec_from_dict"),
}

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str) -> Any:
    if name not in _LAZY:
        raise AttributeError(f"module 'formation_verify' has no attribute {name!r}")
    module, attr = _LAZY[name]
    mod = importlib.import_module(module)
    value = mod if attr is None else getattr(mod, attr)
    globals()[name] = value
    return value
