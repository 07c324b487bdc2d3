"""Hosts for multi-host tests: Linux network namespaces on one bridge, made and removed
by the test (as root), so that every packet stays inside namespaces the test made.

Each host is a namespace with a loopback and one ``eth0`` on the subnet; its veth
peer is a port of a bridge that lives in a namespace of its own (the switch), so that
taking a port down there is a cable pulled at the switch. Nothing is added to the
namespace the tests run in besides the veth pairs on their way to their namespaces.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

SUBNET = "10.77.0"  # a /24 that only exists inside the test's namespaces


def available() -> str:
    """Why namespaces cannot be made here ("" when they can)."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "no ip command (iproute2)"
    probe = f"swprobe{os.getpid()}"
    made = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if made.returncode != 0:
        return f"ip netns add failed: {made.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return ""


def _ip(*args: str) -> None:
    done = subprocess.run(["ip", *args], capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {done.stderr.strip()}")


class Hosts:
    """``count`` hosts, host i at ``address(i)``; a context manager that removes them and
    every process started in them, also when the test fails."""

    def __init__(self, count: int, logs: Path):
        self.count, self.logs = count, logs
        tag = f"sw{os.getpid() % 100000}"
        self.switch = f"{tag}sw"
        self.names = [f"{tag}h{i}" for i in range(count)]
        self.procs: list[subprocess.Popen] = []
        self._files: list = []
        self._loose: str | None = None  # a veth end made but not moved to its namespace yet

    def address(self, i: int) -> str:
        return f"{SUBNET}.{i + 1}"

    def __enter__(self) -> Hosts:
        try:
            _ip("netns", "add", self.switch)
            _ip("-n", self.switch, "link", "add", "br0", "type", "bridge")
            _ip("-n", self.switch, "link", "set", "br0", "up")
            _ip("-n", self.switch, "link", "set", "lo", "up")
            for i, name in enumerate(self.names):
                _ip("netns", "add", name)
                _ip("-n", name, "link", "set", "lo", "up")
                a, b = f"{name}a", f"{name}b"
                self._loose = a
                _ip("link", "add", a, "type", "veth", "peer", "name", b)
                _ip("link", "set", a, "netns", self.switch)
                self._loose = b
                _ip("link", "set", b, "netns", name)
                self._loose = None
                _ip("-n", self.switch, "link", "set", a, "name", f"port{i}")
                _ip("-n", self.switch, "link", "set", f"port{i}", "master", "br0")
                _ip("-n", self.switch, "link", "set", f"port{i}", "up")
                _ip("-n", name, "link", "set", b, "name", "eth0")
                _ip("-n", name, "addr", "add", f"{self.address(i)}/24", "dev", "eth0")
                _ip("-n", name, "link", "set", "eth0", "up")
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def start(self, i: int, name: str, argv: list[str], env: dict | None = None,
              cwd: Path | None = None) -> subprocess.Popen:
        """``argv`` run in host i, its output in LOGS/NAME.log."""
        log = open(self.logs / f"{name}.log", "wb")
        self._files.append(log)
        proc = subprocess.Popen(["ip", "netns", "exec", self.names[i], *argv], stdout=log,
                                stderr=subprocess.STDOUT, env=env, cwd=cwd,
                                start_new_session=True)
        self.procs.append(proc)
        return proc

    def unplug(self, i: int) -> None:
        """Host i's cable pulled at the switch."""
        _ip("-n", self.switch, "link", "set", f"port{i}", "down")

    def plug(self, i: int) -> None:
        _ip("-n", self.switch, "link", "set", f"port{i}", "up")

    def pids(self, i: int) -> list[int]:
        """Every process that runs in host i."""
        return self.pids_of(self.names[i])

    def __exit__(self, *exc) -> None:
        if self._loose:
            subprocess.run(["ip", "link", "del", self._loose], capture_output=True)
        for proc in self.procs:
            if proc.poll() is None:
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
        for name in [self.switch, *self.names]:
            for pid in self.pids_of(name):
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
        for proc in self.procs:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass
        for name in [*self.names, self.switch]:
            subprocess.run(["ip", "netns", "del", name], capture_output=True)
        for f in self._files:
            f.close()

    @staticmethod
    def pids_of(namespace: str) -> list[int]:
        done = subprocess.run(["ip", "netns", "pids", namespace], capture_output=True, text=True)
        return [int(p) for p in done.stdout.split()] if done.returncode == 0 else []

    def leftover(self) -> list[str]:
        """The namespaces of these hosts that still exist (for the cleanup check)."""
        done = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True)
        ours = {self.switch, *self.names}
        return [line.split()[0] for line in done.stdout.splitlines()
                if line.split() and line.split()[0] in ours]


def wait_for(predicate, seconds: float, every: float = 0.1) -> bool:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(every)
    return predicate()
