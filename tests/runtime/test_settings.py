"""The connection settings every process shares: flags, else environment variables
(SWARM_MODE, SWARM_CONNECT, SWARM_RUN, SWARM_ZENOH_CONFIG), else the defaults; a user's
Zenoh configuration file underneath the run's own settings."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from swarm_runtime.core.errors import SwarmError
from swarm_runtime.runtime.transport import (close_quietly, config_from_file, connect_endpoints,
                                             free_port, open_session)

ROOT = Path(__file__).resolve().parents[2]
from helpers import PAPER16_PATH as PAPER16  # noqa: E402 - the shared path


def parsed(monkeypatch, env: dict, *argv):
    from swarm_runtime.runtime.agent import build_parser
    for name in ("SWARM_MODE", "SWARM_CONNECT", "SWARM_RUN", "SWARM_ZENOH_CONFIG"):
        monkeypatch.delenv(name, raising=False)
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    return build_parser().parse_args(["--scenario", PAPER16, "--id", "3", *argv])


def test_the_environment_stands_in_for_missing_flags(monkeypatch):
    args = parsed(monkeypatch, {"SWARM_RUN": "r7", "SWARM_MODE": "peer",
                                "SWARM_CONNECT": "tcp/router:7447, tcp/10.0.0.2:7447",
                                "SWARM_ZENOH_CONFIG": "z.json5"})
    assert (args.run, args.mode, args.zenoh_config) == ("r7", "peer", "z.json5")
    assert connect_endpoints(args) == ["tcp/router:7447", "tcp/10.0.0.2:7447"]


def test_a_flag_wins_over_the_environment(monkeypatch):
    args = parsed(monkeypatch, {"SWARM_RUN": "r7", "SWARM_CONNECT": "tcp/router:7447"},
                  "--run", "mine", "--connect", "tcp/127.0.0.1:9", "--mode", "client")
    assert (args.run, args.mode) == ("mine", "client")
    assert connect_endpoints(args) == ["tcp/127.0.0.1:9"]
    args = parsed(monkeypatch, {})
    assert (args.run, args.mode, args.zenoh_config) == ("default", "client", None)
    assert connect_endpoints(args) == []


@pytest.mark.parametrize("env,says", [
    ({"SWARM_MODE": "bridge"}, "$SWARM_MODE='bridge': expected one of peer, client, router"),
    ({"SWARM_ZENOH_CONFIG": "/nonexistent/z.json5"}, "cannot read it"),
    ({"SWARM_SCHEDULING": "fifo"}, "--scheduling (or $SWARM_SCHEDULING): expected batch or "
                                   "inherit, got 'fifo'"),
])
def test_a_bad_setting_from_the_environment_is_named(env, says, tmp_path):
    done = subprocess.run([sys.executable, "-m", "agent", "--scenario", PAPER16, "--id", "3"],
                          capture_output=True, text=True, cwd=ROOT, timeout=120,
                          env=dict(os.environ, **env))
    assert done.returncode == 2 and says in done.stderr and "Traceback" not in done.stderr


def test_a_file_that_is_not_a_zenoh_configuration_is_named(tmp_path):
    bad = tmp_path / "z.json5"
    bad.write_text("{ mode: ")
    with pytest.raises(SwarmError, match="not a Zenoh configuration"):
        config_from_file(str(bad))


def test_the_configuration_file_is_the_base_of_the_session(tmp_path):
    """A listen endpoint set only in the file is where the session listens."""
    port = free_port()
    conf = tmp_path / "z.json5"
    conf.write_text(f'{{ listen: {{ endpoints: ["tcp/127.0.0.1:{port}"] }} }}')
    session = open_session("router", [], [], patience=5.0, config_file=str(conf))
    try:
        for _ in range(50):
            with socket.socket() as probe:
                if probe.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.05)
        else:
            pytest.fail(f"nothing listens on {port}")
    finally:
        close_quietly(session)


def test_connection_settings_are_built_once_with_each_roles_default_endpoints(monkeypatch):
    from swarm_runtime.runtime.transport import Connection
    agent = Connection.from_args(parsed(monkeypatch, {}))
    assert agent == Connection("client", ("tcp/127.0.0.1:7447",), (), "default", None, None)
    mine = Connection.from_args(parsed(monkeypatch, {"SWARM_RUN": "r7"}, "--mode", "router",
                                       "--listen", "tcp/0.0.0.0:9000", "--secure", "certs"))
    assert mine == Connection("router", (), ("tcp/0.0.0.0:9000",), "r7", "certs", None)
    from swarm_runtime.runtime.world import build_parser
    world = Connection.from_args(build_parser().parse_args(["--scenario", PAPER16]), "world")
    assert (world.mode, world.connect, world.listen) == ("router", (), ("tcp/127.0.0.1:7447",))
    world = Connection.from_args(build_parser().parse_args(
        ["--scenario", PAPER16, "--mode", "client", "--connect", "tcp/r:7447"]), "world")
    assert (world.connect, world.listen) == (("tcp/r:7447",), ())


def test_a_mode_from_the_environment_is_checked_when_the_settings_are_built(monkeypatch):
    from swarm_runtime.runtime.transport import Connection
    with pytest.raises(SwarmError, match="SWARM_MODE='bridge'"):
        Connection.from_args(parsed(monkeypatch, {"SWARM_MODE": "bridge"}))


def test_the_recorder_connects_to_the_embedded_default_in_any_mode(monkeypatch):
    from swarm_runtime.runtime.transport import Connection
    from swarm_runtime.tools.recorder import build_parser
    for name in ("SWARM_MODE", "SWARM_CONNECT", "SWARM_RUN", "SWARM_ZENOH_CONFIG"):
        monkeypatch.delenv(name, raising=False)
    args = build_parser().parse_args(["--scenario", PAPER16, "--out", "x.mcap",
                                      "--mode", "router"])
    assert Connection.from_args(args, "recorder").connect == ("tcp/127.0.0.1:7447",)


BATCH_CHECK = """
import os, sys, threading
from swarm_runtime.runtime.transport import share_the_cores
os.sched_setscheduler(0, getattr(os, sys.argv[2]), os.sched_param(0))  # as started
started = threading.Event()
before = threading.Thread(target=started.wait, daemon=True)
before.start()
share_the_cores(sys.argv[1])
after = threading.Thread(target=lambda: print(os.sched_getscheduler(0)), daemon=True)
after.start(); after.join()
print(os.sched_getscheduler(before.native_id), os.sched_getscheduler(0))
"""


@pytest.mark.skipif(not hasattr(os, "SCHED_BATCH"), reason="Linux's SCHED_BATCH")
@pytest.mark.parametrize("policy,started,want", [
    ("batch", "SCHED_OTHER", "SCHED_BATCH"), ("inherit", "SCHED_OTHER", "SCHED_OTHER"),
    ("batch", "SCHED_IDLE", "SCHED_IDLE"), ("inherit", "SCHED_BATCH", "SCHED_BATCH")])
def test_a_process_of_the_run_shares_the_cores_as_told(policy, started, want):
    """--scheduling batch: a thread running before the call (as Zenoh's are) and one
    started after (as an inbox's watchdog is) both move from the default policy to
    SCHED_BATCH, and a policy given on purpose stays; inherit leaves them as started."""
    done = subprocess.run([sys.executable, "-c", BATCH_CHECK, policy, started],
                          capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert done.returncode == 0, done.stderr
    assert [int(x) for x in done.stdout.split()] == [getattr(os, want)] * 3


@pytest.mark.parametrize("command", ["up", "bench"])
def test_a_bad_scheduling_variable_is_named_before_anything_starts(command, monkeypatch,
                                                                  capsys):
    """swarm up and swarm bench start processes that each read $SWARM_SCHEDULING: a bad
    value is named at once, not after the world's log and a connect timeout. Asked of
    cli.main in this process: the conftest's guard fails the test if a process starts."""
    from swarm_runtime import cli
    monkeypatch.setenv("SWARM_SCHEDULING", "fast")
    assert cli.main([command, PAPER16]) == 2
    assert "$SWARM_SCHEDULING): expected batch or inherit, got 'fast'" in \
        capsys.readouterr().err
