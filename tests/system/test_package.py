"""The project as a package: its version written once, the scenarios it carries, the
processes it runs itself (``swarm world|agent|record``), and the wheel it builds.

``.ci/wheel`` goes further: it installs the wheel away from the repository and runs the
case study from there."""

from __future__ import annotations

import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

import swarm_runtime
from swarm_runtime.cli import bundled, main
from swarm_runtime.core.scenarios import scenario
from swarm_runtime.core.errors import ScenarioError
from swarm_runtime.runtime import agent, forking, launcher, world
from swarm_runtime.tools import recorder

ROOT = Path(__file__).resolve().parents[2]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_the_version_is_written_once_in_pyproject():
    project = PYPROJECT["project"]
    assert "version" not in project.get("dynamic", [])
    assert swarm_runtime.__version__ == project["version"]
    assert project["version"] not in (ROOT / "swarm_runtime" / "__init__.py").read_text()


def test_the_changelog_s_latest_release_is_the_version():
    text = (ROOT / "CHANGELOG.md").read_text()
    releases = [line for line in text.splitlines() if line.startswith("## [")]
    assert releases[0] == "## [Unreleased]", releases[:2]
    assert releases[1].startswith(f"## [{swarm_runtime.__version__}] - 20"), releases[:2]


def test_the_repository_s_scenarios_are_the_package_s():
    folder = ROOT / "swarm_runtime" / "scenarios"
    assert (ROOT / "scenarios").resolve() == folder
    assert bundled.names() == tuple(sorted(p.stem for p in folder.glob("*.toml")))
    assert {"paper16", "paper16-worst", "grid64"} <= set(bundled.names())
    assert bundled.path("paper16") == folder / "paper16.toml"
    data = PYPROJECT["tool"]["setuptools"]["package-data"]["swarm_runtime"]
    assert "scenarios/*.toml" in data and "py.typed" in data
    assert (ROOT / "swarm_runtime" / "py.typed").is_file()
    for name in bundled.names():  # each one loads, under the loader's rules
        assert scenario.load(bundled.path(name)).agent_ids, name


def test_an_unknown_bundled_name_is_refused_naming_the_known_ones():
    with pytest.raises(ScenarioError) as caught:
        bundled.path("paper17")
    assert "'paper17'" in str(caught.value)
    assert all(name in str(caught.value) for name in bundled.names())


def test_swarm_scenario_writes_a_bundled_file_as_it_is(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no scenarios/ here
    text = (ROOT / "scenarios" / "paper16.toml").read_text()
    assert main(["scenario", "paper16"]) == 0
    assert capsys.readouterr().out == text
    assert main(["scenario", "paper16-worst", "--out", "x.toml"]) == 0
    assert (tmp_path / "x.toml").read_text() == (ROOT / "scenarios/paper16-worst.toml").read_text()
    assert main(["scenario", "paper16", "--out", "x.toml"]) == 2  # no overwrite unasked
    assert "exists" in capsys.readouterr().err
    assert main(["scenario", "paper16", "--out", "x.toml", "--force"]) == 0
    assert (tmp_path / "x.toml").read_text() == text
    # the generators under the same command are as they were
    assert main(["scenario", "ring", "--agents", "4"]) == 0
    assert "[scenario]" in capsys.readouterr().out


def test_swarm_scenario_with_an_unknown_name_lists_the_known_ones(tmp_path):
    done = subprocess.run([sys.executable, "-m", "swarm_runtime.cli", "scenario", "paper17"],
                          cwd=tmp_path, capture_output=True, text=True)
    assert done.returncode == 2 and done.stdout == ""
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("swarm scenario: error: ") and "'paper17'" in last, done.stderr
    assert all(repr(name) in last for name in ("random", "grid", *bundled.names())), last
    assert "Traceback" not in done.stderr
    helped = subprocess.run([sys.executable, "-m", "swarm_runtime.cli", "scenario", "--help"],
                            cwd=tmp_path, capture_output=True, text=True)
    assert all(name in helped.stdout for name in bundled.names())


def test_swarm_certs_defaults_to_the_bundled_case_study(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # outside the repository: no scenarios/paper16.toml
    assert main(["certs", "certs"]) == 0, capsys.readouterr().err
    made = {p.name for p in (tmp_path / "certs").iterdir() if p.is_dir()}
    case_study = scenario.load(bundled.path("paper16"))
    assert {f"agent-{i}" for i in case_study.agent_ids} <= made
    assert {"world", "recorder"} <= made


@pytest.mark.parametrize("command, module, needs", [
    ("world", world, []), ("agent", agent, ["--id", "1"]),
    ("record", recorder, ["--out", "x.mcap"])])
def test_swarm_world_agent_record_are_the_processes_with_their_own_flags(command, module, needs,
                                                                         capsys, tmp_path,
                                                                         monkeypatch):
    with pytest.raises(SystemExit) as exited:
        main([command, "--help"])
    assert exited.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: swarm {command} ")
    own = module.build_parser()
    assert own.prog == f"swarm {command}"
    assert all(opt in out for a in own._actions for opt in a.option_strings)
    # Bad input: the process's own one-line error and exit status 2, never a traceback.
    monkeypatch.chdir(tmp_path)
    assert main([command, "--scenario", "no-such.toml", *needs]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no-such.toml" in err, err


def test_swarm_lists_the_processes_among_its_commands(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert all(f"    {name} " in out for name in ("world", "agent", "record", "warm"))


def test_the_launcher_starts_the_package_s_modules_and_forks_them(tmp_path):
    commands = launcher.process_commands("s.toml", [1, 2], "r", 7447, tmp_path, 10.0)
    assert set(commands) == {"world", "recorder", "agent-1", "agent-2"}
    for name, command in commands.items():
        assert command[:2] == [sys.executable, "-m"], name
        assert command[2] in forking.MAINS.values(), name  # the package, not a shell
        assert forking.entry_point(command) == (command[2], command[3:]), name


def test_the_image_needs_no_repository_shell():
    dockerfile = (ROOT / "Dockerfile").read_text()
    copied = [line.split()[1] for line in dockerfile.splitlines() if line.startswith("COPY ")
              and "--from" not in line]
    assert not {"agent", "world", "tools"} & set(copied), copied
    assert "swarm_runtime" in copied and "swarm warm" in dockerfile


@pytest.mark.ci
def test_the_wheel_carries_the_scenarios_and_the_types_and_no_shell(tmp_path):
    """Built as pip builds it (an isolated environment with pyproject's setuptools), from a
    copy of the tree: a build in place leaves build/lib behind, whose stale modules a later
    wheel would carry."""
    source = tmp_path / "source"
    shutil.copytree(ROOT, source, symlinks=True, ignore=shutil.ignore_patterns(
        ".git", ".venv", "runs", "build", "*.egg-info", "__pycache__", ".*_cache",
        ".hypothesis", ".containers"))
    done = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet",
                           "--wheel-dir", str(tmp_path), str(source)],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    (wheel,) = tmp_path.glob("*.whl")
    version = PYPROJECT["project"]["version"]
    assert wheel.name == f"swarm_runtime-{version}-py3-none-any.whl"
    names = set(zipfile.ZipFile(wheel).namelist())
    assert {f"swarm_runtime/scenarios/{n}.toml" for n in bundled.names()} <= names
    assert "swarm_runtime/py.typed" in names
    assert {n.split("/")[0] for n in names} == {"swarm_runtime",
                                                f"swarm_runtime-{version}.dist-info"}
    info = zipfile.ZipFile(wheel).read(f"swarm_runtime-{version}.dist-info/METADATA").decode()
    assert f"Version: {version}\n" in info and "License-Expression: MIT\n" in info
    entry = zipfile.ZipFile(wheel).read(
        f"swarm_runtime-{version}.dist-info/entry_points.txt").decode()
    assert "swarm = swarm_runtime.cli:main" in entry
