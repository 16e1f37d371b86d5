"""TRANSITION (issue 7): the unicycle body moved to :mod:`formation_verify.models.base`."""
from formation_verify.models.base import Unicycle, unicycle  # noqa: F401
