"""The world's watch on itself: a heartbeat thread that tells a process that was frozen
(SIGSTOP, a suspended container or VM) from one that was only busy or waiting."""

from __future__ import annotations

import time


# A gap counts as a freeze only if the process used less CPU than this share of it: a
# stopped process (SIGSTOP, a frozen cgroup, a suspended VM) uses none, while a process
# that was running (a long compiled step, a thread held up) used most of it.
FROZEN_CPU_SHARE = 0.1


class Heartbeat:
    """A thread that beats every 50 ms; a long gap between two beats, over which the
    process used next to no CPU, means the whole process was frozen (SIGSTOP, a suspended
    container or VM), not just busy or waiting.

    A frozen world freezes the embedded router too: every agent's link times out after
    the lease, and the losses that follow are the world's, not the agents'.
    """

    BEAT = 0.05

    def __init__(self, lease: float):
        """``lease``: the links' lease [s]; a freeze at least this long is reported (the
        process was not running for as long as a link lives, so links through it may have
        timed out; a busy machine delays a thread by tens of milliseconds, not by a lease)."""
        import threading
        self.lease = lease
        self.last, self.last_cpu = time.monotonic(), time.process_time()
        self.longest = 0.0
        self.stopped = threading.Event()
        self.thread = threading.Thread(target=self._beat, name="heartbeat", daemon=True)
        self.thread.start()

    def stop(self) -> None:
        self.stopped.set()
        self.thread.join()

    def _beat(self) -> None:
        while not self.stopped.wait(self.BEAT):
            now, cpu = time.monotonic(), time.process_time()
            self.longest = max(self.longest, self._stopped(now - self.last, cpu - self.last_cpu))
            self.last, self.last_cpu = now, cpu

    @staticmethod
    def _stopped(gap: float, cpu: float) -> float:
        """The gap, if the process did not run through it; else 0."""
        return gap if cpu < FROZEN_CPU_SHARE * gap else 0.0

    def frozen_for(self) -> float:
        """The longest freeze so far, this one included (0 if none was as long as the lease)."""
        gap = max(self.longest, self._stopped(time.monotonic() - self.last,
                                              time.process_time() - self.last_cpu))
        return gap if gap >= self.lease else 0.0

