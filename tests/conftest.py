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

ROOT = Path(__file__).resolve().parents[1]
# The case study's scenario, for every test module: as a Path, and as a str for argv lists.
PAPER16 = ROOT / "scenarios" / "paper16.toml"
PAPER16_PATH = str(PAPER16)
# The small swarm of the reader tests (windows [1.5, 2] s): for what the case study's
# 16 robots would only make slower.
RING4_PATH = str(ROOT / "tests" / "data" / "ring4.toml")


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


def as_run(path, **overrides):
    """The scenario of ``path`` (with ``overrides``, as a command's flags give them) at the
    timing its design runs (the design lowers a tick it does not certify, onto a grid that
    holds the horizon); designed once per session, in the session's design cache."""
    from swarm_runtime.runtime import design_file
    return design_file.design_for(scenario.load(str(path), **overrides), None).scenario


@pytest.fixture(scope="session")
def paper():
    s = scenario.load(PAPER16_PATH)
    from swarm_runtime.runtime import design_file
    return s, design_file.design_for(s, None)  # the session's design cache: designed once


@pytest.fixture(scope="session")
def distributed(tmp_path_factory, paper):
    """`swarm up` of the case study, with the recorder: (launch, result arrays)."""
    s, _ = paper
    out = tmp_path_factory.mktemp("up")
    launch = launcher.up(PAPER16_PATH, s.agent_ids, out=out, progress=False)
    assert launch.verdict is not None, launch.message
    return launch, np.load(out / "result.npz")


@pytest.fixture(scope="session")
def reference(paper):
    return sim.run_lockstep(paper[1])
