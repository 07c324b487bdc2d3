"""One family of exceptions for the whole library.

Each subclasses the builtin that fits, so that callers may catch ``ValueError``
without knowing this module, and each message names the field, the value and
what was expected.
"""

from __future__ import annotations


class SwarmError(Exception):
    """Base of every error raised on purpose by swarm_runtime."""


class ScenarioError(SwarmError, ValueError):
    """A scenario file, or a value in it, is malformed or breaks an assumption.

    Parameters
    ----------
    message : str
        What is wrong, naming the value and what was expected.
    field : str, optional
        Dotted path of the offending field, e.g. ``"agents[3].R"``.
    """

    def __init__(self, message: str, field: str | None = None):
        self.field = field
        super().__init__(f"{field}: {message}" if field else message)


class StlSyntaxError(ScenarioError):
    """STL text that does not parse. ``column`` is 1-based."""

    def __init__(self, message: str, text: str, column: int, field: str | None = None):
        self.text = text
        self.column = column
        pointer = " " * (column - 1) + "^"
        super().__init__(f"{message} at column {column}\n  {text}\n  {pointer}", field)


class DesignError(SwarmError, ValueError):
    """A funnel or observer design that breaks a condition of the paper."""
