"""TRANSITION (issue 7): the cascade split moved to :mod:`formation_verify.symbolic.cascade`."""
from formation_verify.symbolic.cascade import *  # noqa: F401,F403
from formation_verify.symbolic.cascade import _split  # noqa: F401
