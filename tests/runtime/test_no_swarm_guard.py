"""The conftest's guard: outside the system modules (and the ci and slow tiers) a test that
starts a swarm fails, so that the default tier reads committed runs and starts none."""

from __future__ import annotations

import sys

import pytest

from conftest import starts_a_swarm
from swarm_runtime.runtime import launcher


@pytest.mark.parametrize("argv, swarm", [
    ([sys.executable, "-m", "swarm_runtime.cli", "up", "s.toml"], True),
    ([sys.executable, "-m", "swarm_runtime.cli", "bench", "--agents", "4"], True),
    (["/somewhere/.venv/bin/swarm", "up", "s.toml", "--out", "o"], True),
    ([sys.executable, "-m", "swarm_runtime.runtime.world", "--scenario", "s.toml", "--run",
      "r"], True),
    # A world started alone to see it refuse a flag is no run; nor are the readers.
    ([sys.executable, "-m", "swarm_runtime.runtime.world", "--scenario", "s.toml",
      "--pace", "-1"], False),
    ([sys.executable, "-m", "swarm_runtime.cli", "analyze", "up.mcap"], False),
    (["/somewhere/.venv/bin/swarm", "replay", "r.mcap", "--save", "up.rrd"], False),
    (["rerun", "rrd", "verify", "x.rrd"], False),
    ("swarm up s.toml", False),  # a shell string: never what the tests run
])
def test_the_command_lines_of_a_swarm_are_told_from_the_others(argv, swarm):
    assert starts_a_swarm(argv) is swarm


def test_a_process_of_a_run_started_here_fails_the_test_before_it_starts():
    with pytest.raises(pytest.fail.Exception, match="starts a swarm"):
        launcher._start(["true"], None, {}, "world", fork=False)
