"""One exception root for fjmpc_lab, with subclasses that say what was wrong."""

from __future__ import annotations


class FjmpcLabError(Exception):
    """Root of every error fjmpc_lab raises on purpose."""


class ParameterError(FjmpcLabError, ValueError):
    """A parameter is unknown, of the wrong type or out of its valid range.

    The message is one line that names the parameter and what is allowed.
    """

    def __init__(self, name: str, allowed: str, got: object = None) -> None:
        self.name = name
        self.allowed = allowed
        self.got = got
        text = f"parameter '{name}' must be {allowed}"
        if got is not None:
            text += f", got {got!r}"
        super().__init__(text)


class SolverError(FjmpcLabError):
    """A QP backend is unknown or not installed."""
