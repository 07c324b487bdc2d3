"""Start a run's processes by forking one that has already imported them.

Every process of a run imports numpy, numba, zenoh and the laws, and loads the compiled
kernels: about 1 s of CPU each. Seventeen of them (or 65) starting at once on two cores
spent most of the start-up doing that, each for itself. ``swarm up`` does it once, in
the supervisor (``preload``), and forks every child from there (``Forked``): each child
is still its own OS process, with its own pid, log, session and exit status, running
the same ``main(argv)`` as ``python -m swarm_runtime.runtime.agent`` (or ``.world``,
``swarm_runtime.tools.recorder``).

Fork is safe only while the forking process has opened no Zenoh session and runs no
thread but its main one (``safe``): ``swarm up`` forks before it opens its own session.
Otherwise (a test process that used Zenoh before, or an agent restarted after a kill
fault) the launcher starts the child with exec, as ``python -m ...``.
"""

from __future__ import annotations

import ctypes
import importlib
import os
import signal
import subprocess
import sys
import threading
import time
import traceback

# The modules that ``python -m NAME`` runs (the package's, and the repository's shells
# ``agent``, ``world`` and ``tools.recorder`` over them), and where their ``main(argv)`` lives.
MAINS = {"world": "swarm_runtime.runtime.world", "agent": "swarm_runtime.runtime.agent",
         "recorder": "swarm_runtime.tools.recorder"}
ENTRY_POINTS = {"world": MAINS["world"], "agent": MAINS["agent"],
                "tools.recorder": MAINS["recorder"]} | {m: m for m in MAINS.values()}
PR_SET_PDEATHSIG = 1  # prctl: the signal a child gets when its parent dies
PR_SET_NAME = 15  # prctl: the thread's name, which ps and top show (15 bytes)


def die_with_parent(name: str | None = None) -> None:
    """In a child: SIGTERM when the supervisor dies (and, given, the name ps shows)."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
        if name:
            libc.prctl(PR_SET_NAME, name.encode()[:15])
    except OSError:
        pass


def entry_point(command: list[str]) -> tuple[str, list[str]] | None:
    """(module, argv) of a ``[python, "-m", NAME, *argv]`` command we can fork; else None."""
    if len(command) >= 3 and command[1] == "-m" and command[2] in ENTRY_POINTS:
        return ENTRY_POINTS[command[2]], list(command[3:])
    return None


def safe() -> bool:
    """Whether this process may fork the run's processes: no thread but this one, and no
    Zenoh session opened yet (a test that opened one falls back to exec)."""
    from .transport import sessions_opened
    return threading.active_count() == 1 and not sessions_opened()


def preload(modules) -> None:
    """Import these entry modules here, once, so that forked children find them loaded."""
    for module in modules:
        importlib.import_module(module)


class Forked:
    """A child forked from this process, running ``module.main(argv)``; the part of the
    ``subprocess.Popen`` interface the launcher uses (pid, poll, wait, signals)."""

    def __init__(self, module: str, argv: list[str], log, name: str):
        main = importlib.import_module(module).main
        sys.stdout.flush()
        sys.stderr.flush()
        self.returncode: int | None = None
        self.pid = os.fork()
        if self.pid == 0:
            _run_child(main, argv, log.fileno(), name)  # never returns

    def poll(self) -> int | None:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:  # reaped elsewhere: no status to give
                self.returncode = -signal.SIGKILL
                return self.returncode
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        start = time.monotonic()
        while (code := self.poll()) is None:
            if timeout is not None and time.monotonic() >= start + timeout:
                raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout)
            time.sleep(0.01)
        return code

    def send_signal(self, signum: int) -> None:
        if self.poll() is None:  # never signal a pid that may since belong to another
            os.kill(self.pid, signum)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


def _run_child(main, argv: list[str], log_fd: int, name: str) -> None:
    """In the child: the set-up ``Popen(start_new_session=True)`` and a fresh interpreter
    would give, then ``main(argv)``; exits with its status and never returns."""
    code = 1
    try:
        os.setsid()
        die_with_parent(f"swarm-{name}")
        os.dup2(log_fd, 1)
        os.dup2(log_fd, 2)
        devnull = os.open(os.devnull, os.O_RDONLY)
        os.dup2(devnull, 0)
        # Fresh streams on the log, as a new interpreter would have (the supervisor's may
        # be replaced, e.g. by a test's capture, or closed).
        sys.stdout = open(1, "w", buffering=1, encoding="utf-8", closefd=False)
        sys.stderr = open(2, "w", buffering=1, encoding="utf-8", errors="backslashreplace",
                          closefd=False)
        # The supervisor's own handlers (Ctrl-C stops the run) are not the child's.
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        sys.argv = [name, *argv]
        code = main(argv)
    except SystemExit as exc:  # argparse and friends
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    except KeyboardInterrupt:
        code = 130
    except BaseException:  # noqa: BLE001 - whatever it is, the log shows it and we exit
        traceback.print_exc()
        code = 1
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code if isinstance(code, int) else 1)
