"""Fixtures shared by the runtime and recording tests (one real run of the case study), and
the one hypothesis profile of every property test."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

from swarm_runtime.runtime import launcher
from swarm_runtime.core.scenarios import scenario
from swarm_runtime.core import sim

# One profile for every property test: no deadline (a compile or a loaded machine is not a
# failure) and no too-slow health check; each test sets only its number of examples.
settings.register_profile("swarm", deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("swarm")

# The shared paths and as_run live in helpers.py, which the test modules import.
from helpers import GOLDEN, PAPER16, PAPER16_PATH, RING4_PATH, ROOT, as_run  # noqa: E402,F401


def pytest_sessionstart(session):
    """Compile the kernels once (a fresh clone has no cache), before any test starts
    processes that would otherwise all compile them at once. The designs the commands
    make go to a design cache of this session's own, not the user's."""
    import os
    import tempfile

    from swarm_runtime.runtime import design_file
    from swarm_runtime.core import kernels
    kernels.warm()
    if design_file.CACHE_ENV not in os.environ:
        session.config._design_cache = tempfile.mkdtemp(prefix="swarm-test-designs-")
        os.environ[design_file.CACHE_ENV] = session.config._design_cache


def pytest_sessionfinish(session, exitstatus):
    import shutil
    cache = getattr(session.config, "_design_cache", None)
    if cache:
        shutil.rmtree(cache, ignore_errors=True)


@pytest.fixture(scope="session")
def paper():
    s = scenario.load(PAPER16_PATH)
    from swarm_runtime.runtime import design_file
    return s, design_file.design_for(s, None)  # the session's design cache: designed once


@pytest.fixture(scope="session")
def distributed(tmp_path_factory, paper):
    """`swarm up` of the case study, with the recorder: (launch, result arrays). A live
    run: for the system tests and the ci tier only (the guard below); the others read
    ``golden``."""
    s, _ = paper
    out = tmp_path_factory.mktemp("up")
    launch = launcher.up(PAPER16_PATH, s.agent_ids, out=out, progress=False)
    assert launch.verdict is not None, launch.message
    return launch, np.load(out / "result.npz")


@pytest.fixture(scope="session")
def golden():
    """The committed golden run (tests/data/golden/): ``out`` (its directory), ``path``
    (its recording), ``recording`` (read), ``verdict`` (verdict.json, read), ``run`` (its
    id), ``scenario`` (the run's, from the recording: its overrides applied) and ``design``
    (that scenario's design, made in the session's design cache)."""
    import json
    from types import SimpleNamespace

    from swarm_runtime.core.verdict import Verdict
    from swarm_runtime.runtime import design_file
    from swarm_runtime.tools.analysis.replay import load_scenario
    from swarm_runtime.tools.recording import read_recording
    path = GOLDEN / "recording.mcap"
    rec = read_recording(path)
    s = load_scenario(rec)
    verdict = Verdict.from_json(json.loads((GOLDEN / "verdict.json").read_text()))
    return SimpleNamespace(out=GOLDEN, path=path, recording=rec, verdict=verdict,
                           run=rec.metadata["scenario"]["run"], scenario=s,
                           design=design_file.design_for(s, None))


@pytest.fixture(scope="session")
def reference(paper):
    return sim.run_lockstep(paper[1])


# --- no swarm outside the system tests ---------------------------------------------------
# A run of processes (a world, its agents, its recorder) belongs to the system tests: the
# modules below (and tests/system/), or a test marked ci or slow. Every other test reads
# what a run wrote earlier (tests/data/golden/). The guard makes that rule a failure: a
# test outside them that starts a swarm, in this process (a process of launcher.up) or as
# a command (`swarm up`, `swarm bench`, a world process), fails with the reason.
SYSTEM_MODULES = {"test_runtime", "test_process_faults", "test_chaos", "test_security",
                  "test_forking", "test_multihost", "test_containers", "test_compose",
                  "test_foxglove", "test_package", "test_status"}
SPAWNING_COMMANDS = {"up", "bench"}
_current: list = [None]  # the test item whose setup, call or teardown runs now


def may_start_a_swarm(item) -> bool:
    path = Path(str(item.fspath))
    return (path.stem in SYSTEM_MODULES or "system" in path.parent.parts[-1:]
            or item.get_closest_marker("ci") is not None
            or item.get_closest_marker("slow") is not None)


def starts_a_swarm(argv) -> bool:
    """Whether a command line is a swarm's: the world process of a run (a world told its
    run; one started alone to see it refuse a flag is none), or `swarm up`/`swarm bench`
    (whose refusals of a flag the tests ask of cli.main, in this process)."""
    from swarm_runtime.runtime import forking
    if isinstance(argv, (str, bytes)):
        return False
    words = [str(a) for a in argv]
    if forking.MAINS["world"] in words and "--run" in words:
        return True
    cli = any(w == "swarm_runtime.cli" or Path(w).name == "swarm" for w in words[:3])
    return cli and any(w in SPAWNING_COMMANDS for w in words[1:4])


def _forbid(what: str) -> None:
    import os
    item = _current[0]
    if item is None or may_start_a_swarm(item):
        return
    report = os.environ.get("SWARM_TEST_SPAWN_REPORT")
    if report:  # the list of the tests that still start one, without failing them
        with open(report, "a") as f:
            f.write(f"{item.nodeid}\t{what}\n")
        return
    pytest.fail(f"{item.nodeid} starts a swarm ({what}): a system test's work (the system "
                f"modules, or mark it ci); read tests/data/golden/ instead", pytrace=False)


def pytest_configure(config):
    import subprocess
    real_popen_init = subprocess.Popen.__init__
    real_start = launcher._start

    def popen_init(self, args, *rest, **kwargs):
        if starts_a_swarm(args):
            _forbid("the command " + " ".join(map(str, args))[:120])
        real_popen_init(self, args, *rest, **kwargs)

    def start(cmd, *args, **kwargs):  # each process launcher.up starts, forked or not
        _forbid("launcher.up, which starts " + " ".join(map(str, cmd[:3])))
        return real_start(cmd, *args, **kwargs)
    subprocess.Popen.__init__ = popen_init
    launcher._start = start


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _current[0] = item
    try:
        yield
    finally:
        _current[0] = None
