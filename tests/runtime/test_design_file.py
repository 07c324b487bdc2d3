"""One design per run: the design file that ``swarm up`` writes and every process loads."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from swarm_runtime.runtime import design_file
from swarm_runtime.core.scenarios import scenario
from swarm_runtime.runtime.design_file import DesignFileError

from helpers import ROOT

from helpers import PAPER16  # noqa: E402 - the shared path


@pytest.fixture(scope="module")
def saved(tmp_path_factory, paper):
    s, d = paper
    path = design_file.save(d, s, tmp_path_factory.mktemp("design") / design_file.NAME)
    return s, d, path


def test_a_loaded_design_is_the_saved_one(saved):
    s, d, path = saved
    back = design_file.load(path, s)
    assert back.scenario == d.scenario and back.ok == d.ok
    assert sorted(back.tasks) == sorted(d.tasks)
    for i, task in d.tasks.items():
        assert back.tasks[i].rho_max == task.rho_max
        assert [c.gamma for c in back.tasks[i].conjuncts] == [c.gamma for c in task.conjuncts]
    for pair, est in d.initial_estimates.items():
        assert np.array_equal(back.initial_estimates[pair], est)
    assert {p: b.rho for p, b in back.bounds.items()} == {p: b.rho for p, b in d.bounds.items()}


def test_a_design_for_another_scenario_is_refused(saved):
    s, _, path = saved
    other = scenario.load(PAPER16, horizon=4.0)  # the same file with another horizon
    with pytest.raises(DesignFileError, match="another scenario"):
        design_file.load(path, other)


@pytest.mark.parametrize("damage, message", [
    (lambda b: b"not a design\n" + b, "not a swarm-runtime design file"),
    (lambda b: b.replace(b'"version": 1', b'"version": 99', 1), "version 99"),
    (lambda b: b.replace(b'"code_sha256": "', b'"code_sha256": "0', 1), "other design code"),
    (lambda b: b[: len(b) // 2], "damaged design file"),
    (lambda b: b"", "not a swarm-runtime design file"),
])
def test_a_damaged_or_foreign_file_is_refused_by_name(saved, tmp_path, damage, message):
    s, _, path = saved
    bad = tmp_path / "bad.bin"
    bad.write_bytes(damage(path.read_bytes()))
    with pytest.raises(DesignFileError, match=message):
        design_file.load(bad, s)


def test_a_missing_file_is_an_error_that_names_it(tmp_path, paper):
    s, _ = paper
    with pytest.raises(DesignFileError, match="cannot read it"):
        design_file.load(tmp_path / "absent.bin", s)


@pytest.mark.parametrize("module", ["world", "agent"])
def test_a_process_given_another_scenarios_design_exits_2_with_the_reason(saved, module):
    _, _, path = saved
    cmd = [sys.executable, "-m", module, "--scenario", str(PAPER16), "--horizon", "4",
           "--design", str(path), "--run", "r", "--connect", "tcp/127.0.0.1:9"]
    cmd += ["--id", "1"] if module == "agent" else []
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    assert "another scenario" in done.stderr and "Traceback" not in done.stderr


def test_every_process_of_a_launch_gets_the_one_design(tmp_path, paper):
    from swarm_runtime.runtime import launcher
    s, _ = paper
    path = tmp_path / design_file.NAME
    commands = launcher.process_commands(str(PAPER16), s.agent_ids, "r", 7447, tmp_path, 10.0,
                                         design=path)
    assert len(commands) == len(s.agent_ids) + 2  # the world, the recorder, the agents
    for name, cmd in commands.items():
        assert cmd[cmd.index("--design") + 1] == str(path), name


def test_a_saved_cache_serves_a_process_that_is_given_no_design_file(tmp_path, monkeypatch, paper):
    from swarm_runtime import cli
    from swarm_runtime.core import design as designs
    s, d = paper
    cache = tmp_path / "cache"
    # saved whatever its outcome: 0 certified, 4 on a caveat (the case study's)
    assert cli.main(["design", str(PAPER16), "--save", str(cache)]) == (0 if d.certified else 4)
    assert [p.name for p in cache.iterdir()] == [design_file.cached_path(s, cache).name]

    def no_design(*_, **__):
        raise AssertionError("designed again, with the design in the cache")
    monkeypatch.setattr(designs, "design", no_design)
    monkeypatch.setenv(design_file.CACHE_ENV, str(cache))
    back = design_file.design_for(s, None)
    assert {i: t.rho_max for i, t in back.tasks.items()} == \
           {i: t.rho_max for i, t in d.tasks.items()}
    # The cache is keyed by the scenario as given: another horizon is another scenario.
    other = scenario.load(PAPER16, horizon=6.0)
    with pytest.raises(AssertionError, match="designed again"):
        design_file.design_for(other, None)


@pytest.mark.parametrize("module", ["world", "agent"])
def test_a_process_that_cannot_design_names_what_is_missing(tmp_path, module):
    # An installation without scipy (the container image's): a stand-in package that is
    # not there, ahead of the real one on the path.
    fake = tmp_path / "no-scipy" / "scipy"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text(
        "raise ModuleNotFoundError(\"No module named 'scipy'\", name='scipy')\n")
    env = dict(os.environ, PYTHONPATH=str(fake.parent), SWARM_DESIGNS=str(tmp_path / "empty"))
    cmd = [sys.executable, "-m", module, "--scenario", str(PAPER16), "--run", "r",
           "--connect", "tcp/127.0.0.1:9"] + (["--id", "1"] if module == "agent" else [])
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env, cwd=ROOT)
    assert done.returncode == 2, done.stderr
    assert "designing needs scipy" in done.stderr and "SWARM_DESIGNS" in done.stderr
    assert "Traceback" not in done.stderr


def test_a_stale_cache_entry_is_designed_again(tmp_path, monkeypatch, paper):
    """An entry made by other design code (its digest differs) is not this code's design:
    the process designs the scenario again instead of refusing to start."""
    s, d = paper
    entry = design_file.save(d, s, design_file.cached_path(s, tmp_path))
    header, rest = entry.read_bytes().split(b"\n", 1)
    entry.write_bytes(header.replace(b'"code_sha256": "', b'"code_sha256": "0') + b"\n" + rest)
    with pytest.raises(DesignFileError, match="other design code"):
        design_file.load(entry, s)
    monkeypatch.setenv(design_file.CACHE_ENV, str(tmp_path))
    again = design_file.design_for(s, None, verify=False)
    assert again.tasks.keys() == d.tasks.keys() and again.ok == d.ok


ONE_ROBOT = ROOT / "tests" / "data" / "one_robot.toml"


def test_a_design_made_once_is_kept_in_the_cache_and_not_made_again(tmp_path, monkeypatch):
    """The swarm commands design through the cache: the first call designs and writes the
    entry, the next loads it; a design without Step C (verify=False) is never kept."""
    from swarm_runtime.core import design as designs
    s = scenario.load(ONE_ROBOT)
    cache = tmp_path / "cache"
    monkeypatch.setenv(design_file.CACHE_ENV, str(cache))
    quick = design_file.design_for(s, None, verify=False)
    assert not cache.exists() or not any(cache.iterdir())
    first = design_file.design_for(s, None)
    assert design_file.cached_path(s, cache).is_file()

    def no_design(*_, **__):
        raise AssertionError("designed again, with the design in the cache")
    monkeypatch.setattr(designs, "design", no_design)
    again = design_file.design_for(s, None)
    assert again.checks == first.checks and again.tasks.keys() == quick.tasks.keys()


def test_the_cache_is_the_users_unless_named_or_turned_off(tmp_path, monkeypatch):
    monkeypatch.delenv(design_file.CACHE_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert design_file.cache_dir() == tmp_path / "swarm-runtime" / "designs"
    monkeypatch.setenv(design_file.CACHE_ENV, "")
    assert design_file.cache_dir() is None
    s = scenario.load(ONE_ROBOT)
    design_file.design_for(s, None)
    assert not (tmp_path / "swarm-runtime").exists()


def test_a_cache_that_cannot_be_written_costs_time_not_the_design(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    monkeypatch.setenv(design_file.CACHE_ENV, str(blocker / "designs"))
    d = design_file.design_for(scenario.load(ONE_ROBOT), None)
    assert d.ok


def test_the_code_digest_sees_a_change_in_any_core_module(tmp_path, monkeypatch):
    """The fault schedule (which the tick rule reads), the agent's node and a module of the
    stl package decide designs too: an edit in any of them makes the cached designs stale;
    compiled files beside them do not."""
    import shutil
    core = tmp_path / "core"
    shutil.copytree(design_file._DESIGN_CODE, core,
                    ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(design_file, "_DESIGN_CODE", core)
    seen = {design_file.code_digest()}
    for name in ("faults.py", "node.py", "stl/__init__.py", "kernels/plant.py"):
        with open(core / name, "a") as f:
            f.write("\n# edited\n")
        seen.add(design_file.code_digest())
    assert len(seen) == 5
    (core / "__pycache__").mkdir(exist_ok=True)
    (core / "__pycache__" / "faults.cpython-311.pyc").write_bytes(b"compiled")
    assert design_file.code_digest() in seen
