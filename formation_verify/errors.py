"""Exception types of formation-verify.

Every error caused by user input is a :class:`SpecError` (a ``ValueError``) whose
message is a single line naming the offending key and the problem; the CLI prints
it as ``formation-verify: error: <message>`` and exits with status 2.
"""
from __future__ import annotations

__all__ = ["FormationVerifyError", "SpecError", "ExpressionError"]


class FormationVerifyError(Exception):
    """Base class of the toolkit's own exceptions."""


class SpecError(FormationVerifyError, ValueError):
    """Invalid user input (TOML file, Python spec, CLI arguments).

    ``key`` names the offending entry (e.g. ``"gains.c1"``); the message already
    contains it, so ``str(err)`` is the one line shown to the user.
    """

    def __init__(self, key: str, problem: str):
        self.key = key
        self.problem = problem
        text = f"{key}: {problem}" if key else problem
        super().__init__(" ".join(text.split()))  # always one line


class ExpressionError(SpecError):
    """A user expression that does not parse or uses something outside the whitelist."""
