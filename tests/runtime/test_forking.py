"""swarm up forks its processes from a supervisor that has imported them (forking.py): each
child runs ``main(argv)`` with its own log, and reports its status as ``Popen`` would."""

from __future__ import annotations

import signal
import subprocess
import threading

import pytest

from swarm_runtime.runtime import forking, transport


def fork(tmp_path, *argv):
    log = open(tmp_path / "child.log", "wb")
    child = forking.Forked("fork_target", list(argv), log, "test")
    log.close()  # the child holds its own copy
    return child


def test_a_forked_child_runs_main_with_its_own_log_and_exit_status(tmp_path):
    child = fork(tmp_path, "7")
    assert child.wait(timeout=30) == 7 and child.poll() == 7
    assert (tmp_path / "child.log").read_text().splitlines() == ["child says 7",
                                                                 "on stderr too"]


def test_a_signalled_child_reports_the_signal_as_popen_does(tmp_path):
    child = fork(tmp_path, "sleep")
    assert child.poll() is None
    with pytest.raises(subprocess.TimeoutExpired):
        child.wait(timeout=0.2)
    child.kill()
    assert child.wait(timeout=30) == -signal.SIGKILL
    child.kill()  # a reaped child is never signalled again (its pid may be reused)


def test_a_child_gets_fresh_signal_handlers_not_the_supervisors(tmp_path):
    previous = signal.signal(signal.SIGINT, lambda *_: None)  # as swarm up's own handler
    try:
        child = fork(tmp_path, "handlers")
    finally:
        signal.signal(signal.SIGINT, previous)
    assert child.wait(timeout=30) == 0


def test_a_child_that_raises_exits_1_with_its_traceback_in_its_log(tmp_path):
    child = fork(tmp_path, "raise")
    assert child.wait(timeout=30) == 1
    assert "RuntimeError: a bug in the child" in (tmp_path / "child.log").read_text()


def test_only_our_entry_points_are_forked():
    agent = "swarm_runtime.runtime.agent"
    assert forking.entry_point(["py", "-m", agent, "--id", "3"]) == (agent, ["--id", "3"])
    assert forking.entry_point(["py", "-m", "agent", "--id", "3"]) == (agent, ["--id", "3"])
    assert forking.entry_point(["py", "-m", "tools.recorder"]) == (
        "swarm_runtime.tools.recorder", [])
    assert forking.entry_point(["py", "-m", "http.server"]) is None
    assert forking.entry_point(["swarm", "router"]) is None


def test_no_fork_once_zenoh_ran_here_or_another_thread_runs(monkeypatch):
    monkeypatch.setattr(transport, "_sessions_opened", False)
    assert forking.safe()
    monkeypatch.setattr(transport, "_sessions_opened", True)
    assert not forking.safe()  # Zenoh's threads would be missing in the child
    monkeypatch.setattr(transport, "_sessions_opened", False)
    stop = threading.Event()
    thread = threading.Thread(target=stop.wait)
    thread.start()
    try:
        assert not forking.safe()
    finally:
        stop.set()
        thread.join()
