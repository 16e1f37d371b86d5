"""formation-verify: machine-checked derivations and stability certificates for
leader-follower formation control of unicycles (Dasdemir & Loria, IJC 87(9), 2014)."""
from __future__ import annotations

__version__ = "0.1.0"
__all__ = ["__version__"]
