"""Tests of core.wire.protocol's key layout of a run: prefixes, wildcards, run ids."""

from __future__ import annotations

import threading

import pytest
from hypothesis import given
from hypothesis import strategies as st

from helpers import ids, key_matches
from swarm_runtime.core.wire.protocol import Keys


# --- 4. keys ---------------------------------------------------------------------------

run_ids = st.text(
    alphabet=st.characters(blacklist_characters="/*$#?", blacklist_categories=["Cs"]),
    min_size=1, max_size=12,
).filter(lambda s: s == s.strip() and s != "agent")  # "agent": see the test below


def all_keys(keys: Keys, agents) -> list[str]:
    out = [keys.all_controls, keys.world_control, keys.world_alive, keys.all_agents_alive]
    for i in agents:
        out += [keys.observation(i), keys.neighbour(i), keys.control(i),
                keys.agent_token(i, "0a1b")]
    return out


@given(run=run_ids, agents=st.lists(ids, min_size=1, max_size=5))
def test_every_key_of_a_run_is_under_its_prefix(run, agents):
    keys = Keys(run)
    for key in all_keys(keys, agents):
        assert key.startswith(f"swarm/{run}/"), key
        assert "" not in key.split("/"), key


@given(a=run_ids, b=run_ids, agents=st.lists(ids, min_size=1, max_size=5))
def test_two_runs_share_no_key(a, b, agents):
    if a == b:
        return
    ka, kb = all_keys(Keys(a), agents), all_keys(Keys(b), agents)
    assert not set(ka) & set(kb)
    for pattern in ka:
        assert not any(key_matches(pattern, key) for key in kb), pattern


@given(run=run_ids, i=st.integers(1, 2**31 - 1))  # agent ids are positive (scenario.py)
def test_agent_of_key_inverts_the_agent_keys(run, i):
    keys = Keys(run)
    for key in (keys.neighbour(i), keys.control(i), keys.agent_token(i, "0a1b")):
        assert keys.agent_of_key(key) == i, key
    # world/obs/<i> is the world's key, spoken by the world (WORLD), not by agent i:
    # agent_of_key documents ".../agent/<i>/..." and ".../alive/agent/<i>/<session>" only;
    # a token on the bare ".../alive/agent/<i>" (no session) names no agent.
    for key in (keys.observation(i), keys.world_control, keys.world_alive,
                keys.all_controls, keys.all_agents_alive, f"{keys.prefix}/alive/agent/{i}"):
        assert keys.agent_of_key(key) is None, key


def test_wildcards_match_the_keys_they_name():
    keys = Keys("r1")
    assert key_matches(keys.all_controls, keys.control(5))
    assert not key_matches(keys.all_controls, keys.neighbour(5))
    assert key_matches(keys.all_agents_alive, keys.agent_token(-3, "0a1b"))
    assert key_matches(keys.agent_alive(3), keys.agent_token(3, "0a1b"))
    assert not key_matches(keys.agent_alive(3), keys.agent_token(4, "0a1b"))
    assert not key_matches(keys.all_agents_alive, keys.world_alive)


@pytest.mark.parametrize("run", ["agent"])
def test_agent_of_key_works_for_a_run_named_like_a_key_chunk(run):
    # Keys accepts this run id, but agent_of_key finds the first "agent" chunk (the run
    # id) and returns None for every agent key: the world would ignore every input and
    # liveliness token, and an agent would drop every message of its neighbours.
    keys = Keys(run)
    for key in (keys.neighbour(4), keys.control(4), keys.agent_token(4, "0a1b")):
        assert keys.agent_of_key(key) == 4, key


@pytest.mark.parametrize("run", ["", "a/b", "a*", " x", "x ", "a$b", "a#", "a?", "/"])
def test_invalid_run_id_raises_naming_it(run):
    with pytest.raises(ValueError) as info:
        Keys(run)
    assert repr(run) in str(info.value)


@pytest.mark.parametrize("run", ["r1", "run-2024-01-01_12.00", "ünïcode", "a b"])
def test_valid_run_ids_are_accepted(run):
    keys = Keys(run)  # and its keys name their agent back
    assert keys.agent_of_key(keys.control(3)) == 3 and keys.agent_of_key(keys.neighbour(12)) == 12


def _run_s_sessions(golden, tmp_path):
    """Every process of the golden run built on a FakeSession (no network): name ->
    the session, which holds the keys the process declared."""
    from helpers import FakeSession
    from swarm_runtime.runtime.agent import AgentProcess
    from swarm_runtime.runtime.world import WorldProcess, build_parser
    from swarm_runtime.tools.recorder import Recorder
    d, keys = golden.design, Keys("r")
    toml = golden.recording.metadata["scenario"]["toml"]
    scenario_file = tmp_path / "s.toml"
    scenario_file.write_text(toml)
    sessions, processes = {}, []
    for i in d.scenario.agent_ids:
        sessions[f"agent-{i}"] = FakeSession()
        processes.append(AgentProcess(d, i, keys, sessions[f"agent-{i}"], silence=1.0))
    sessions["world"] = FakeSession()
    world = WorldProcess(d, keys, sessions["world"], build_parser().parse_args(
        ["--scenario", str(scenario_file), "--recorder"]))
    sessions["recorder"] = FakeSession()
    processes += [world, Recorder(d, toml, keys, sessions["recorder"], tmp_path / "r.mcap",
                                  1.0)]
    # Their threads end here (a process's end with its process): the inboxes' watchdogs,
    # the world's heartbeat; a thread left running would make later tests see two.
    world.heartbeat.stop()
    for process in processes:
        process.inbox.closed = True
        if process.inbox.watchdog is not None:
            process.inbox.watchdog.join()
    return sessions


def test_every_key_a_process_publishes_is_one_another_process_of_the_run_hears(golden,
                                                                             tmp_path):
    """What a process says, another process hears: every publisher's key matches another
    process's subscription, and every token another's watch; the lockstep's keys (an
    observation, a neighbour message, a control) are heard by a process of the run's
    control, not only by the recorder, which hears everything."""
    threads = threading.active_count()
    sessions = _run_s_sessions(golden, tmp_path)
    assert threading.active_count() == threads  # what it built left no thread behind

    def heard_by(key, kind, speaker, recorder=True):
        return [name for name, s in sessions.items() if name != speaker
                and (recorder or name != "recorder")
                and any(key_matches(p, key) for p in s.declared[kind])]
    for name, session in sessions.items():
        for key in session.declared["publisher"]:
            assert heard_by(key, "subscriber", name), (name, key)
        for token in session.declared["token"]:
            assert heard_by(token, "watch", name), (name, token)
    keys = Keys("r")
    for i in golden.design.scenario.agent_ids:
        assert heard_by(keys.observation(i), "subscriber", "world", recorder=False) == \
            [f"agent-{i}"]
        assert heard_by(keys.control(i), "subscriber", f"agent-{i}", recorder=False) == \
            ["world"]
        neighbours = {f"agent-{j}" for e in golden.design.scenario.edges if i in e
                      for j in e if j != i}  # the ring's: each robot's two
        assert len(neighbours) == 2
        assert set(heard_by(keys.neighbour(i), "subscriber", f"agent-{i}",
                            recorder=False)) == neighbours
