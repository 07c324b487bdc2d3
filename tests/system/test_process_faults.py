"""Process faults and hostile input: agents killed, paused and restarted, the world
killed, and a rogue process on the run's keys. Each case is a real distributed run."""

from __future__ import annotations

import json
import os
import signal
import time
from collections import Counter
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from helpers import (FakeSession, rogue_payloads, running_swarm, wait_until,
                     world_up_then_stop)
from swarm_runtime.core.errors import ProtocolError
from swarm_runtime.core import design as designs
from swarm_runtime.runtime import launcher
from swarm_runtime.core.wire import protocol
from swarm_runtime.core import sim
from swarm_runtime.core.faults import event_order, fault_events
from swarm_runtime.runtime.transport import lockstep_publisher, open_session
from swarm_runtime.core.verdict import Verdict
from swarm_runtime.tools.analysis.replay import analyze
from swarm_runtime.runtime.membership import REJOIN_AHEAD
from swarm_runtime.runtime.world import RECORDER_WINDOW
from swarm_runtime.tools.recording import read_recording

ROOT = Path(__file__).resolve().parents[2]
from helpers import PAPER16, as_run  # noqa: E402 - the shared path
PROCESS = ROOT / "scenarios" / "paper16-process.toml"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except (ProcessLookupError, FileNotFoundError):
        return False


def _all_pids(out: Path) -> list[int]:
    pids = json.loads((out / "pids.json").read_text())
    return [p for n, p in pids.items() if n != "restarted"] + pids.get("restarted", [])


@pytest.fixture(scope="module")
def process_run(tmp_path_factory):
    """paper16 with agent 7 killed at 1.5 s (restarted at 2.5 s) and 12 paused 2 s to 3 s."""
    s = as_run(PROCESS)  # at the tick the design runs
    out = tmp_path_factory.mktemp("process")
    launch = launcher.up(str(PROCESS), s.agent_ids, out=out, progress=False)
    return s, launch, out


def _decisions(launch, kind):
    return [d for d in launch.verdict.counters["decisions"] if d["decision"].startswith(kind)]


@pytest.mark.ci
def test_kill_and_pause_are_applied_at_their_ticks_and_healed(process_run):
    s, launch, out = process_run
    applied = [(a["agent"], a["action"], a["tick"]) for a in launch.process_faults]
    action = {("kill", "start"): "SIGKILL", ("kill", "heal"): "restart",
              ("pause", "start"): "SIGSTOP", ("pause", "heal"): "SIGCONT"}
    expected = sorted((e for f in s.faults for e in fault_events(f, s.tick)), key=event_order)
    assert applied == [(f.agent, action[f.kind, phase], tick) for tick, phase, f in expected]
    assert len(applied) == 4
    assert json.loads((out / "process_faults.json").read_text()) == launch.process_faults


@pytest.mark.ci
def test_a_killed_or_paused_agent_is_out_from_its_faults_tick(process_run):
    """The world takes the agent out at the tick its fault starts, whatever the signal's
    timing: a paused process keeps its links for the whole lease (so that a network
    outage does not end a session), and nothing it sends until the heal counts."""
    s, launch, out = process_run
    lost = {d["missing"][0]: d for d in _decisions(launch, "continue")}
    start = {f.agent: round(f.start / s.tick) for f in s.faults}
    assert {a: d["tick"] for a, d in lost.items()} == start
    assert lost[7]["why"] == "killed (SIGKILL) by the fault schedule"
    assert lost[12]["why"] == "paused (SIGSTOP) by the fault schedule"
    assert lost[7]["decision"] == lost[12]["decision"] == "continue, hold input"
    assert launch.verdict.counters["deadline_misses"] == 0


@pytest.mark.ci
def test_the_lost_agents_rejoin_with_assumption_10_restored(process_run):
    s, launch, out = process_run
    back = {d["agent"]: d for d in _decisions(launch, "rejoin")}
    lost = {d["missing"][0]: d["tick"] for d in _decisions(launch, "continue")}
    assert set(back) == {7, 12}
    heal = {f.agent: round(f.heal / s.tick) for f in s.faults}
    assert back[12]["why"] == "continued (SIGCONT) by the fault schedule"
    assert back[12]["at"] == heal[12] + REJOIN_AHEAD
    assert back[7]["why"] == "liveliness back" and back[7]["at"] > heal[7]
    K = round(s.horizon / s.tick)
    rec = read_recording(out / "recording.mcap")
    for agent, d in back.items():
        ticks = sorted(m["tick"] for topic, _, m in rec.messages
                       if topic == f"/agent/{agent}/ctrl" and m["type"] == "ControlMessage")
        # It spoke until it was lost, then not, then from its rejoin tick to the end.
        assert ticks[-1] == K and d["at"] in ticks
        gap = set(range(ticks[0], K + 1)) - set(ticks)
        assert gap == set(range(lost[agent], d["at"])), (agent, sorted(gap)[:3], lost[agent])
        # At the rejoin tick its own disagreement is zero: Assumption 10 holds again.
        ratios = [m["max_xi_over_rho"] for topic, _, m in rec.messages
                  if topic.startswith(f"/derived/estimate/{agent}/") and m["tick"] == d["at"]]
        assert ratios and max(ratios) < 1e-9
    for agent in (7, 12):
        log = (out / f"agent-{agent}.log").read_text()
        assert f"rejoined at tick {back[agent]['at']}: Assumption 10 holds again" in log


@pytest.mark.ci
def test_the_process_faulted_run_ends_at_the_horizon_recorded_and_with_no_process_left(
        process_run, tmp_path):
    s, launch, out = process_run
    assert launch.verdict.stop_reason == "horizon"
    assert not any(_alive(p) for p in _all_pids(out)), "a process was left behind"
    K = round(s.horizon / s.tick)
    report = analyze(out / "recording.mcap", out=tmp_path)
    assert report.complete and report.ticks_recorded == K + 1
    rec = read_recording(out / "recording.mcap")
    # Derived channels for every tick, those while an agent was lost or coming back included.
    for agent in (7, 12):
        ticks = [m["tick"] for topic, _, m in rec.messages if topic == f"/derived/task/{agent}"]
        assert sorted(ticks) == list(range(K + 1)), sorted(set(range(K + 1)) - set(ticks))[:5]
    kinds = Counter(m["type"] for _, _, m in rec.messages if isinstance(m, dict) and "type" in m)
    assert kinds["Membership"] >= 4 and kinds["FaultEvent"] == 2 * len(s.faults)
    # What the faults broke, measured: stale relays of a lost agent break estimate bounds.
    assert launch.verdict.counters["estimate_bound_violations"] > 0
    assert all(t.satisfied for t in launch.verdict.tasks)


@pytest.mark.ci
def test_a_lost_agent_gets_zero_input_when_asked(tmp_path):
    """--missing-input zero: the robot of a killed agent gets u = 0 until the run ends."""
    s = as_run(PROCESS)  # at the tick the design runs
    out = tmp_path / "run"
    launch = launcher.up(str(PROCESS), s.agent_ids, out=out, progress=False,
                         overrides={"horizon": 2.0},
                         world_flags=["--missing-input", "zero"])
    U = np.load(out / "result.npz")["U"]
    row = s.agent_ids.index(7)
    (lost,) = [d for d in launch.verdict.counters["decisions"] if d["missing"] == [7]]
    assert lost["decision"] == "continue, zero input"
    assert np.all(U[lost["tick"]:, row] == 0) and np.any(U[: lost["tick"], row] != 0)


@pytest.mark.ci
def test_a_killed_world_leaves_a_readable_recording_and_no_process(tmp_path):
    out = tmp_path / "run"
    with running_swarm(PAPER16, out, until_tick=60) as proc:
        pids = json.loads((out / "pids.json").read_text())
        os.kill(pids["world"], signal.SIGKILL)
        killed = time.monotonic()
        proc.communicate(timeout=60)
        took = time.monotonic() - killed
    assert proc.returncode != 0
    assert took < 20, f"took {took:.1f} s to wind down"
    assert not any(_alive(p) for p in pids.values()), "a process was left behind"
    rec = read_recording(out / "recording.mcap")
    ticks = {m["tick"] for topic, _, m in rec.messages if topic.startswith("/derived/task/")}
    assert len(ticks) >= 60 - RECORDER_WINDOW and ticks == set(range(len(ticks)))
    # A whole file, but of a run that never ended: not complete, and it says why.
    report = analyze(out / "recording.mcap")
    assert not report.complete and "Stop is not in the recording" in report.end_note
    # ... from the recorder's own account of how it ended, not a guess:
    assert "the world's liveliness token ended after tick" in report.end_note


def _policies(pid: int) -> set[str]:
    """The scheduling policies of a process's threads (those still running)."""
    names = {os.SCHED_OTHER: "normal", os.SCHED_BATCH: "batch"}
    found = set()
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            policy = os.sched_getscheduler(int(tid))
        except ProcessLookupError:
            continue  # the thread ended meanwhile
        found.add(names.get(policy, str(policy)))
    return found


def test_a_world_stopped_by_sigterm_ends_its_tick_and_writes_an_honest_verdict(tmp_path):
    out = tmp_path / "run"
    with running_swarm(PAPER16, out, "--json", until_tick=60) as proc:
        pids = json.loads((out / "pids.json").read_text())
        # Every process of the run (and each of its threads) shares the cores under
        # SCHED_BATCH, the default of --scheduling (transport.share_the_cores).
        policies = {name: _policies(pid) for name, pid in pids.items()}
        os.kill(pids["world"], signal.SIGTERM)
        stdout, _ = proc.communicate(timeout=60)
    verdict = Verdict.from_json(json.loads((out / "verdict.json").read_text()))
    full = round(as_run(PAPER16).horizon / as_run(PAPER16).tick)
    assert verdict.stop_reason == "stopped early by SIGTERM"
    assert 60 <= verdict.ticks < full and not verdict.ok
    assert proc.returncode != 0 and json.loads(stdout)["stop_reason"] == verdict.stop_reason
    assert not any(_alive(p) for p in pids.values()), "a process was left behind"
    assert policies == {name: {"batch"} for name in pids}
    # The recorder saw the Stop, recorded to the last tick and closed the file.
    report = analyze(out / "recording.mcap")
    assert report.ticks_recorded >= verdict.ticks - 1
    assert "stopped early by SIGTERM" in report.stop_reason and not report.ok


@pytest.mark.ci
def test_a_rogue_process_on_the_run_keys_is_counted_and_dropped(tmp_path, paper):
    s, d = paper
    out = tmp_path / "run"
    with running_swarm(str(PAPER16), out, "--horizon", "1.5", "--json", until_tick=20) as proc:
        where = json.loads((out / "run.json").read_text())
        rogue = rogue_payloads(where["run"])
        session = open_session("client", [where["endpoint"]], [], patience=10)
        try:
            publishers = {}
            for key, payload in rogue:
                if key not in publishers:
                    publishers[key] = lockstep_publisher(session, key)
                publishers[key].put(payload)
            time.sleep(0.5)
        finally:
            session.close()
        stdout, _ = proc.communicate(timeout=120)
    v = json.loads(stdout)
    assert v["stop_reason"] == "horizon" and v["counters"]["deadline_misses"] == 0
    per_key = Counter(key for key, _ in rogue)
    keys = protocol.Keys(where["run"])
    # Agent 5's neighbours hear agent/5/nbr, agent 2 hears world/obs/2, the world agent/4/ctrl.
    for i in s.comm_graph().neighbors(5):
        assert v["agents_rejected"][str(i)] == per_key[keys.neighbour(5)], i
    assert v["agents_rejected"]["2"] == per_key[keys.observation(2)]
    assert v["counters"]["rejected"] == per_key[keys.control(4)]
    untouched = set(s.agent_ids) - set(s.comm_graph().neighbors(5)) - {2}
    assert all(v["agents_rejected"][str(i)] == 0 for i in untouched)
    # And nothing else changed: the run is still the reference, bit for bit (the reference
    # of the scenario as run: its 1.5 s horizon is a time of record, on a tick).
    reference = sim.run_lockstep(designs.design(s.replace(horizon=1.5), verify=False))
    arrays = np.load(out / "result.npz")
    assert np.array_equal(arrays["X"], reference.X)
    assert np.array_equal(arrays["X_hat"], reference.X_hat)


@pytest.fixture(scope="module")
def offline_agent(paper):
    from swarm_runtime.runtime.agent import AgentProcess
    s, d = paper
    return AgentProcess(d, 5, protocol.Keys("rogue"), FakeSession(), silence=1.0)


@settings(max_examples=300, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_an_agent_counts_and_drops_whatever_a_rogue_sends(offline_agent, data):
    agent = offline_agent
    keys = agent.keys
    key = data.draw(st.sampled_from([keys.observation(5), keys.world_control,
                                     keys.neighbour(3), keys.neighbour(6), keys.neighbour(9)]))
    good = data.draw(st.sampled_from([
        protocol.NeighbourMessage(3, 1, {1: np.zeros(3)}, {}, {}).encode(),
        protocol.Stop(1, "x", True).encode()]))
    payload = data.draw(st.one_of(st.binary(max_size=300),
                                  st.integers(0, len(good) - 1).map(lambda n: good[:n]),
                                  st.binary(min_size=1, max_size=8).map(lambda b: good + b)))
    before, stop = agent.rejected, agent.stop
    agent.handle(key, payload)  # must not raise
    try:
        protocol.decode(payload)
    except ProtocolError:
        assert agent.rejected == before + 1
    assert agent.stop is stop  # garbage never ends the run


def _freeze_the_world(out: Path, seconds: float, *flags: str):
    """``swarm up`` of the case study with its world SIGSTOPped for ``seconds`` at tick
    100: the process, its pids and its JSON verdict."""
    with running_swarm(PAPER16, out, "--json", *flags, until_tick=100) as proc:
        pids = json.loads((out / "pids.json").read_text())
        os.kill(pids["world"], signal.SIGSTOP)
        time.sleep(seconds)
        os.kill(pids["world"], signal.SIGCONT)
        stdout, _ = proc.communicate(timeout=180)
    return proc, pids, json.loads(stdout)


@pytest.mark.ci
def test_a_world_frozen_for_less_than_the_lease_rides_through_bit_for_bit(tmp_path, reference):
    """SIGSTOP of the world (and its embedded router) for 3 s, within the 10 s lease: every
    link, token and queued message survives, and the run ends as it would have."""
    out = tmp_path / "run"
    proc, pids, v = _freeze_the_world(out, 3.0)
    assert v["stop_reason"] == "horizon", v["stop_reason"]
    assert not v["counters"]["decisions"] and v["counters"]["deadline_misses"] == 0
    arrays = np.load(out / "result.npz")
    for name in ("X", "X_hat", "xi", "U"):
        assert np.array_equal(arrays[name], getattr(reference, name)), name


@pytest.mark.ci
def test_a_world_frozen_past_the_lease_ends_the_run_with_the_reason_and_no_traceback(tmp_path):
    """SIGSTOP of the world for 3 s with a 1 s lease: every link times out. Before, every
    agent was 'lost' on the deadline, rejoined without Assumption 10 and crashed; now the
    world names its own freeze and ends the run."""
    out = tmp_path / "run"
    proc, pids, v = _freeze_the_world(out, 3.0, "--lease", "1")
    assert proc.returncode == 3 and not v["ok"]
    assert "the world itself was frozen for 3." in v["stop_reason"]
    assert v["supervisor"]["exit_status"] == 3
    assert not [d for d in v["counters"]["decisions"] if d["decision"].startswith("continue")]
    logs = {f.name: f.read_text() for f in out.glob("*.log")}
    assert not [name for name, text in logs.items() if "Traceback" in text]
    assert not any(_alive(p) for p in pids.values()), "a process was left behind"


@pytest.mark.ci
def test_a_rogue_token_cannot_hide_a_killed_agent(tmp_path):
    """A second session's liveliness token for agent 7 is seen as such (tokens have keys
    of their sessions'), and agent 7's death is seen when its own token ends, not at the
    input deadline: before, the two tokens looked like one, the world waited out the
    deadline and lost 7 and the neighbours that waited for it. Whoever goes back in does
    so soundly (once, 6 and 8 came back without Assumption 10 and the swarm diverged to
    1e6 m)."""
    out = tmp_path / "run"
    with running_swarm(str(PAPER16), out, "--json", "--deadline", "2", until_tick=40) as proc:
        where = json.loads((out / "run.json").read_text())
        pids = json.loads((out / "pids.json").read_text())
        session = open_session("client", [where["endpoint"]], [], patience=10)
        try:
            token = session.liveliness().declare_token(
                protocol.Keys(where["run"]).agent_token(7, str(session.zid())))
            # Killed once the world has seen the second token (it says so), not after a
            # guess at how long the token takes to reach it.
            assert wait_until(lambda: "agent 7 is declared by 2 sessions"
                              in (out / "world.log").read_text(), 30.0)
            os.kill(pids["agent-7"], signal.SIGKILL)
            stdout, _ = proc.communicate(timeout=180)
            token.undeclare()
        finally:
            session.close()
    v = json.loads(stdout)
    logs = {f.stem: f.read_text() for f in out.glob("agent-*.log")}
    assert not [a for a, text in logs.items() if "does NOT hold" in text or "Traceback" in text]
    lost = {a for d in v["counters"]["decisions"] if d["decision"].startswith("continue")
            for a in d["missing"]}
    assert lost == {7} and v["counters"]["deadline_misses"] == 0
    assert v["counters"]["extra_tokens"] == 1
    world_log = (out / "world.log").read_text()
    assert "agent 7 is declared by 2 sessions" in world_log
    assert "a liveliness token of agent 7 ended while 1 other remains" in world_log
    for name, text in logs.items():
        for line in text.splitlines():
            if "rejoined at tick" in line:  # whoever went back in did so soundly
                assert "Assumption 10 holds again" in line, (name, line)
    # The robots stay where the funnels put them: no divergence to 1e6 m.
    assert np.max(np.abs(np.load(out / "result.npz")["X"][:, :, :2])) < 100


def test_an_agent_waits_for_a_live_world_that_is_still_gathering_the_others(paper):
    """Before tick 0, a world whose token is up is not 'silent': its start barrier waits
    while the others start (in compose, 17 containers each design first). The agent waits
    past its own silence limit, and ends with the world's Stop when it comes."""

    from swarm_runtime.runtime.agent import AgentProcess
    _, d = paper
    keys = protocol.Keys("gather")
    agent = AgentProcess(d, 5, keys, FakeSession(), silence=0.2)
    late, stop = world_up_then_stop(agent.inbox, keys, 1.0)
    began = time.monotonic()
    try:
        assert agent.wait(lambda: agent.observations.get(0)) is None
    finally:
        late.cancel()
    assert time.monotonic() - began >= 0.9  # five times its silence limit, still waiting
    assert agent.stop == stop
    # After tick 0, silence is silence: the agent gives up after its limit.
    agent.stop, agent.tick = None, 3
    began = time.monotonic()
    assert agent.wait(lambda: agent.observations.get(3)) is None
    assert agent.stop.reason == "world silent" and time.monotonic() - began < 0.9


def test_two_neighbours_rejoining_at_one_tick_do_not_wait_for_each_other(paper):
    """Agents 9 and 10 (neighbours) come back at the same tick r. Each takes its fresh
    estimates from the neighbours in the loop (agent 9: 5, 6 and 12) and not from the
    other, which waits for its own: before, each waited for the other's tick-r message,
    neither sent, and the deadline lost them again, and their neighbours with them (a
    run across hosts cascaded so after a 4 s outage)."""
    from swarm_runtime.runtime.agent import AgentProcess
    _, d = paper
    keys = protocol.Keys("rejoin")
    agent = AgentProcess(d, 9, keys, FakeSession(), silence=1.0)
    r = 128
    agent.on_membership(protocol.Membership(r - 5, {}, {9: r, 10: r}, "back"))
    assert agent.lost and agent.resume_at == r
    awaited = set()
    while (key := agent._missing(r, rejoining=True)) is not None:
        awaited.add(agent.keys.agent_of_key(key))
        j = agent.keys.agent_of_key(key)
        agent.messages[r][j] = protocol.NeighbourMessage(j, r, {}, {}, {})
    assert awaited == {5, 6, 12}
    assert agent._complete(r, rejoining=True) is not None
    # Once it has sent, the tick's update waits for agent 10 like everyone else.
    assert agent.keys.agent_of_key(agent._missing(r)) == 10


def test_an_agent_blocked_by_a_neighbour_says_so_once_and_keeps_waiting(paper):
    """Agent 9 has its tick messages from 5, 6 and 10 but not from 12: after
    WAITING_REPORT it tells the world whom it waits for (protocol.Waiting), once, and
    goes on waiting until 12's message comes; it does not take the report's time for
    the world's silence."""
    import threading

    from swarm_runtime.runtime.agent import WAITING_REPORT, AgentProcess
    _, d = paper
    keys = protocol.Keys("blocked")
    agent = AgentProcess(d, 9, keys, FakeSession(), silence=10 * WAITING_REPORT)
    sent = []
    agent.pub_control = SimpleNamespace(put=sent.append)
    tick = 3

    def message(j):
        return ("data", keys.neighbour(j), protocol.NeighbourMessage(j, tick, {}, {}, {}).encode())
    for j in (5, 6, 10):
        agent.inbox.queue.put(message(j))
    late = threading.Timer(4 * WAITING_REPORT, agent.inbox.queue.put, [message(12)])
    late.start()
    began = time.monotonic()
    try:
        complete = agent.wait(lambda: agent._complete(tick),
                              blocked=lambda: agent.say_waiting(tick))
    finally:
        late.cancel()
    assert complete is not None and set(complete) == {5, 6, 10, 12}
    assert agent.stop is None and time.monotonic() - began >= 3.5 * WAITING_REPORT
    assert [protocol.decode(p) for p in sent] == [
        protocol.Waiting(9, tick, {12: round(WAITING_REPORT * 1000)})]
