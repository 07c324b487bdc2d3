"""One run across five hosts: network namespaces on a bridge, a Zenoh router on each of
four of them with four agents behind it, the world and the recorder on the fifth (the
hub). Every host's share is started with ``swarm host``, as on real machines.

The run equals the in-process reference bit for bit; so does a run during which one
host's cable is pulled at the switch for a second (the lockstep world waits: every
session, token and queued message survives the outage, within the lease); a router
killed mid-run ends in a truthful verdict with no process left on any host.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import netns
from helpers import PAPER16_PATH as PAPER16

ROOT = Path(__file__).resolve().parents[2]
RUN = "multihost"
HOSTS = 5          # the hub (0) and four hosts of four agents each
PORT = 7447

pytestmark = [pytest.mark.ci,
              pytest.mark.skipif(bool(netns.available()), reason=netns.available() or "")]


def _swarm(*args: str) -> list[str]:
    return [sys.executable, "-m", "swarm_runtime.cli", *args]


class Swarm:
    """The five hosts' shares of one run of the case study, started in their namespaces."""

    def __init__(self, hosts: netns.Hosts, out: Path, *hub_flags: str, env: dict | None = None):
        self.hosts, self.out = hosts, out
        hub = f"tcp/{hosts.address(0)}:{PORT}"
        env = dict(os.environ, PYTHONUNBUFFERED="1", **(env or {}))
        self.hub = hosts.start(0, "host-0", _swarm(
            "host", str(PAPER16), "--world", "--run", RUN, "--listen", hub,
            "--out", str(out / "hub"), "--json", *hub_flags), env, ROOT)
        self.routers, self.shares = {}, {}
        for h in range(1, HOSTS):
            here = f"tcp/{hosts.address(h)}:{PORT}"
            self.routers[h] = hosts.start(h, f"router-{h}", _swarm(
                "router", "--listen", here, "--connect", hub), env, ROOT)
            self.shares[h] = hosts.start(h, f"host-{h}", _swarm(
                "host", str(PAPER16), "--run", RUN, "--agents", f"{4 * h - 3}-{4 * h}",
                "--connect", here, "--out", str(out / f"host-{h}"), "--json"), env, ROOT)

    def world_log(self) -> str:
        path = self.out / "hub" / "world.log"
        return path.read_text() if path.exists() else ""

    def wait_for_tick(self, tick: int, seconds: float = 300) -> None:
        def reached() -> bool:
            for line in self.world_log().splitlines():
                if line.startswith("world: tick ") and \
                        int(line.split()[2].split("/")[0]) >= tick:
                    return True
            return False
        assert netns.wait_for(reached, seconds, every=0.05), \
            f"the run never reached tick {tick}:\n{self.world_log()[-2000:]}"

    def finish(self, seconds: float = 300) -> dict:
        """Wait for every host's share; the hub's verdict (JSON) with every exit status."""
        self.hub.wait(timeout=seconds)
        for share in self.shares.values():
            share.wait(timeout=60)
        verdict = json.loads((self.out / "hub" / "verdict.json").read_text())
        verdict["exit_status"] = {0: self.hub.returncode,
                                  **{h: p.returncode for h, p in self.shares.items()}}
        return verdict


@pytest.fixture
def hosts(tmp_path):
    with netns.Hosts(HOSTS, tmp_path) as h:
        yield h
    assert not h.leftover(), "a namespace was left behind"


def _bit_equal(out: Path, reference) -> None:
    arrays = np.load(out / "hub" / "result.npz")
    for name in ("times", "X", "X_hat", "xi", "U"):
        assert np.array_equal(arrays[name], getattr(reference, name)), name


def test_a_run_across_five_hosts_equals_the_reference_bit_for_bit(hosts, tmp_path, reference):
    swarm = Swarm(hosts, tmp_path)
    v = swarm.finish()
    assert v["stop_reason"] == "horizon"
    assert not v["counters"]["decisions"] and v["counters"]["deadline_misses"] == 0
    _bit_equal(tmp_path, reference)
    # The hub's status is the verdict's (4: the case study holds on a caveat), every
    # other host's is 0: its agents ended at the world's Stop.
    hub = {"certified": 0, "caveat": 4}[v["design_status"]]
    assert v["exit_status"] == {0: hub, 1: 0, 2: 0, 3: 0, 4: 0}
    ticks = v["counters"]["ticks"]
    print(f"\n5 hosts: {ticks} ticks in {v['counters']['run_seconds']:.2f} s, "
          f"{ticks / v['counters']['run_seconds']:.0f} ticks/s")


def test_a_cable_pulled_for_a_second_stalls_the_run_and_leaves_it_bit_for_bit(
        hosts, tmp_path, reference):
    swarm = Swarm(hosts, tmp_path, "--pace", "1")
    swarm.wait_for_tick(100)
    hosts.unplug(4)
    pulled = time.time()
    time.sleep(1.0)
    hosts.plug(4)
    v = swarm.finish()
    assert v["stop_reason"] == "horizon"
    assert not v["counters"]["decisions"] and v["counters"]["deadline_misses"] == 0
    _bit_equal(tmp_path, reference)
    # The world waited, said so, and lost nothing; the stall is about the outage.
    stalls = v["counters"]["stalls"]
    longest = max(stalls, key=lambda st: st["seconds"])
    assert 0.8 <= longest["seconds"] <= 5.0, stalls
    # The host cut off was waited for (its four agents, or those blocked by them first).
    assert set(longest["awaited"]) & {13, 14, 15, 16} or set(longest["awaited"]) & {11, 12}
    assert not longest["lost"] and pulled < longest["wall_time"] < pulled + 6.0
    assert "every input came, and the run goes on" in swarm.world_log()
    assert all(code == 0 for h, code in v["exit_status"].items() if h)


def test_a_killed_router_ends_in_a_truthful_verdict_and_no_process_left(hosts, tmp_path):
    swarm = Swarm(hosts, tmp_path, "--pace", "1")
    swarm.wait_for_tick(100)
    os.kill(swarm.routers[4].pid, signal.SIGKILL)
    v = swarm.finish()
    lost = {a for d in v["counters"]["decisions"] if d["decision"].startswith("continue")
            for a in d["missing"]}
    # Its four agents are cut off: the world carries on without them, and says so.
    assert lost == {13, 14, 15, 16}
    assert {d["why"] for d in v["counters"]["decisions"]} == {"liveliness lost"}
    assert v["stop_reason"] == "horizon" and not v["ok"]
    assert v["exit_status"][4] == 3 and all(v["exit_status"][h] == 0 for h in (1, 2, 3))
    # Nothing of the run is left on any host once the shares have ended (the routers of
    # hosts 1-3 are the hosts' own, and stay).
    routers = {p.pid for p in swarm.routers.values()}
    for h in range(HOSTS):
        assert netns.wait_for(lambda h=h: not set(hosts.pids(h)) - routers, 30), \
            f"host {h} still runs {set(hosts.pids(h)) - routers}"


def test_an_outage_past_the_lease_loses_the_host_once_and_it_rejoins_with_no_cascade(
        hosts, tmp_path):
    """Host 3's cable pulled for 4 s with a 2 s lease: the hub closes the link when the
    lease runs out, its four agents' tokens vanish and the world carries on without them
    (nobody else is held up: a closed link queues nothing). When the cable is back its
    router reconnects, the tokens come back, and each agent rejoins with fresh estimates
    from its neighbours in the loop, or says why it cannot; no other loss follows."""
    swarm = Swarm(hosts, tmp_path, "--pace", "1", env={"SWARM_LEASE": "2"})
    swarm.wait_for_tick(100)
    hosts.unplug(3)
    time.sleep(4.0)
    hosts.plug(3)
    v = swarm.finish()
    decisions = v["counters"]["decisions"]
    assert v["stop_reason"] == "horizon"
    losses = [d for d in decisions if d["decision"].startswith("continue")]
    lost = [a for d in losses for a in d["missing"]]
    assert sorted(lost) == [9, 10, 11, 12], decisions  # each once
    assert {d["why"] for d in losses} == {"liveliness lost"}
    assert v["counters"]["deadline_misses"] == 0
    rejoins = [d for d in decisions if d["decision"] == "rejoin"]
    assert sorted(d["agent"] for d in rejoins) == [9, 10, 11, 12], decisions  # each once
    back = {d["agent"]: d for d in rejoins}
    assert {d["why"] for d in back.values()} == {"liveliness back"}
    out = {d["agent"]: d for d in decisions if d["decision"] == "out"}
    for i in range(9, 13):
        log = (tmp_path / "host-3" / f"agent-{i}.log").read_text()
        if i in out:  # it said so, and nobody waited for it past its rejoin tick
            assert f"cannot rejoin soundly at tick {back[i]['at']}" in log, log
            assert out[i]["why"].startswith(f"cannot rejoin soundly at tick {back[i]['at']}")
        else:
            assert f"rejoined at tick {back[i]['at']}: Assumption 10 holds again" in log, log
        assert "Traceback" not in log
    print(f"\noutage past the lease: lost at ticks {sorted({d['tick'] for d in losses})}, "
          f"back at {sorted({d['at'] for d in back.values()})}")
