"""The ``swarm`` command: one entry point, a subcommand per job, ``--help`` on each.

Exit status: 0 when everything held, 1 when a task, bound or design condition
failed, 2 for bad input (a scenario file, a flag); ``core/errors.py`` names them all.

``parser.py`` defines the flags, ``commands.py`` computes and dispatches, and what a
command prints as text (a design, a verdict, the bench figures, a graph or analysis
report) is in ``report.py``. Here: ``main``, which turns every error into a message and
an exit status, never a traceback.
"""

from __future__ import annotations

from .started import STARTED_UNIX  # isort: skip - first: the start-up counts what follows

import sys

from ..core.errors import (EXIT_BAD_INPUT, EXIT_BROKEN_PIPE, EXIT_CUT_SHORT, EXIT_INTERRUPTED,
                           StopNow, SwarmError)
from .commands import COMMANDS, PROCESSES, run_process
from .parser import build_parser, parse_args, reclaim_scenario

__all__ = ["STARTED_UNIX", "build_parser", "main"]


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in PROCESSES:  # swarm agent ...: the process's own flags and errors
        return run_process(argv[0], argv[1:])
    args = parse_args(argv)
    try:
        reclaim_scenario(args)
        return COMMANDS[args.command](args)
    except SwarmError as exc:
        print(f"swarm {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BrokenPipeError:
        # The reader of our output went away (`swarm design FILE | head`). Exit as a Unix
        # tool killed by SIGPIPE would (128 + 13), with no traceback; stdout goes to
        # /dev/null so that the interpreter's flush at exit is quiet too.
        import os
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_BROKEN_PIPE
    except (FileExistsError, IsADirectoryError, NotADirectoryError, PermissionError,
            FileNotFoundError) as exc:  # a path given on the command line
        print(f"swarm {args.command}: error: {exc.filename}: {exc.strerror}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:  # the disk refused an output (full, read-only, failing)
        print(f"swarm {args.command}: error: {_refused(exc, args)}", file=sys.stderr)
        return EXIT_CUT_SHORT
    except ModuleNotFoundError as exc:  # e.g. scipy in the container's runtime image
        print(f"swarm {args.command}: error: this needs {exc.name}, which this installation "
              "leaves out (in a container, use the image target 'full')", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (KeyboardInterrupt, StopNow):  # a second Ctrl-C (swarm up), or one anywhere else
        print(f"\nswarm {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


OUTPUT_FLAGS = ("out", "ros2", "save")  # the flags that name what a command writes


def _refused(exc: OSError, args) -> str:
    """An OSError of a command's own output as a user reads it: the error, the file (the
    error's, else the output flags'), and that what was written is incomplete."""
    from ..runtime.files import oserror_text
    given = [str(v) for name in OUTPUT_FLAGS if isinstance(v := getattr(args, name, None), str)]
    where = "" if exc.filename else f" while writing {', '.join(given)}" if given else ""
    return f"{oserror_text(exc)}{where}; what was written is incomplete"
