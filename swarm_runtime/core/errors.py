"""One family of exceptions for the whole library.

Each subclasses the builtin that fits, so that callers may catch ``ValueError``
without knowing this module, and each message names the field, the value and
what was expected.
"""

from __future__ import annotations


# Exit statuses of every command and process of the project.
EXIT_OK = 0          # certified, and a run on it held every task and bound (or the
                     # command did what it was asked)
EXIT_FAILED = 1      # a task, an observer bound or a design condition failed
EXIT_BAD_INPUT = 2   # a scenario file, flag, path or message that is not what it must be
EXIT_CUT_SHORT = 3   # the run was aborted, stopped early, or lost data (swarm status: the
                     # run is not, or no longer, there to report on)
EXIT_NOT_CERTIFIED = 4  # it ran or was designed, but nothing certifies it: a design on a
                     # caveat, a refused one run anyway, or a run that broke a premise of
                     # its certificate (the assumed speed) and held anyway
EXIT_INTERRUPTED = 130  # what a shell reports for a tool stopped by SIGINT
EXIT_BROKEN_PIPE = 141  # what a shell reports for a tool killed by SIGPIPE


class Interrupted(KeyboardInterrupt):
    """A first Ctrl-C or SIGTERM of ``swarm up``, with the signal that brought it: the
    supervisor passes that signal on to the world, whose verdict names it."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


class StopNow(BaseException):
    """A second Ctrl-C: stop every process at once (not caught where the first one is)."""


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


class StlError(SwarmError, ValueError):
    """An STL formula or a signal built in Python that is not one: an agent id, a bound, a
    window, a time grid (the parser reports text as ``StlSyntaxError``)."""


class FlagError(SwarmError, ValueError):
    """A command-line flag's value that is not what it must be: an endpoint, a URL, a mode,
    an identity, a path."""


class ProtocolError(SwarmError, ValueError):
    """Bytes that are not a message of the wire protocol (malformed, foreign, or truncated)."""


class MissingExtraError(SwarmError, ImportError):
    """A feature whose optional dependencies are not installed."""


def require(module: str, extra: str, feature: str):
    """Import ``module`` for ``feature``, or say which extra of the package brings it."""
    import importlib
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingExtraError(
            f"{feature} needs {module.split('.')[0]}, which is not installed: "
            f"pip install 'swarm-runtime[{extra}]'") from exc
