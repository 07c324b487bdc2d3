"""The world's heartbeat tells a frozen process (it did not run) from a busy one (it ran,
but its heartbeat thread was held up): only the first can have let the links time out."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

from swarm_runtime.core import kernels
from swarm_runtime.runtime.heartbeat import Heartbeat

LEASE = 1.0  # [s] the lease of these heartbeats


def _hold_the_gil(seconds: float) -> float:
    """Run one C loop that never releases the GIL for at least ``seconds`` (a longer
    loop while a noisy machine makes a shorter one fall short); its length."""
    n, held = 10 ** 7, 0.0
    while held < seconds:
        n = int(n * 1.5 * seconds / max(held, 1e-3)) if held else n
        t0 = time.monotonic()
        sum(range(n))
        held = time.monotonic() - t0
    return held


def test_a_heartbeat_held_up_by_a_running_process_is_not_a_freeze():
    beat = Heartbeat(LEASE)
    try:
        time.sleep(2 * Heartbeat.BEAT)
        _hold_the_gil(1.2 * LEASE)
        assert beat.frozen_for() == 0.0
        time.sleep(2 * Heartbeat.BEAT)  # the thread's own beat after the gap
        assert beat.frozen_for() == 0.0 and beat.longest < LEASE
    finally:
        beat.stop()  # no thread left behind (the launcher forks only a single thread)


def test_a_stopped_process_reports_the_length_of_its_freeze():
    child = subprocess.Popen(
        [sys.executable, "-c",
         "import sys, time\n"
         "from swarm_runtime.runtime.heartbeat import Heartbeat\n"
         f"beat = Heartbeat({LEASE})\n"
         "print('ready', flush=True)\n"
         "sys.stdin.readline()\n"
         "time.sleep(0.2)\n"
         "print(f'{beat.frozen_for():.3f}', flush=True)\n"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert child.stdout.readline().strip() == "ready"
    time.sleep(0.2)
    child.send_signal(signal.SIGSTOP)
    time.sleep(1.5 * LEASE)
    child.send_signal(signal.SIGCONT)
    out, _ = child.communicate("go\n", timeout=30)
    assert 1.4 * LEASE <= float(out) < 3 * LEASE


def test_every_kernel_releases_the_gil():
    compiled = kernels.dispatchers()
    assert len(compiled) > 20
    assert not [name for name, k in compiled.items() if not k.targetoptions.get("nogil")]
