"""A module with a ``main(argv)``, forked by tests/runtime/test_forking.py as the launcher forks
``swarm_runtime.runtime.agent`` (tests/ is on sys.path)."""

import signal
import sys
import time


def main(argv: list[str]) -> int:
    if argv[0] == "sleep":
        time.sleep(60)
    if argv[0] == "handlers":  # 0 when the child has a fresh interpreter's handlers
        fresh = (signal.getsignal(signal.SIGINT) is signal.default_int_handler
                 and signal.getsignal(signal.SIGTERM) == signal.SIG_DFL)
        return 0 if fresh else 1
    if argv[0] == "raise":
        raise RuntimeError("a bug in the child")
    print(f"child says {argv[0]}")
    print("on stderr too", file=sys.stderr)
    return int(argv[0])
