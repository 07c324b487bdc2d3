"""Secure mode: certificates, the access rules written from the graph, and a secure run
under attack: an impostor with agent 3's certificate, a snooper, an identity the run does
not know, a certificate of another CA, no certificate at all, and plain TCP."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from swarm_runtime.core.errors import FlagError, ProtocolError
from cryptography import x509
from cryptography.x509.oid import NameOID

from helpers import FakeSession, key_matches, rogue_payloads, running_swarm, wait_until
from swarm_runtime.core.wire import protocol
from swarm_runtime.core.scenarios import scenario
from swarm_runtime.core import sim
from swarm_runtime.runtime import design_file, security
from swarm_runtime.runtime.certs import (CertificateError, create_authority, identities,
                                         identity_files)
from swarm_runtime.cli import main as swarm
from swarm_runtime.core.faults import Fault, fault_to_json
from swarm_runtime.runtime.transport import (ConnectError, Inbox, free_port, lockstep_publisher,
                                             open_session)

ROOT = Path(__file__).resolve().parents[2]
from helpers import PAPER16  # noqa: E402 - the shared path
HORIZON = 2.5  # [s] of the run, at PACE times real time: 10 s, long enough for every
PACE = 0.25    # attack to happen while the swarm runs


# --- the rules, without a network -----------------------------------------------------

def test_each_agent_may_put_on_its_own_keys_and_hear_only_its_world_key_and_neighbours(paper):
    s, _ = paper
    keys = protocol.Keys("r")
    grants = security.run_grants(s, keys)
    comm = s.comm_graph()
    for i in s.agent_ids:
        g = grants[f"agent-{i}"]
        assert set(g.publish) == {keys.neighbour(i), keys.control(i)}
        assert set(g.subscribe) == ({keys.observation(i), keys.world_control}
                                    | {keys.neighbour(j) for j in comm.neighbors(i)})
        assert g.tokens == (keys.agent_alive(i),)
    # The recorder says only how far it has written (the world paces itself on it).
    assert grants["recorder"].publish == (keys.recorder_progress,)
    assert keys.recorder_progress in grants["world"].subscribe
    assert set(grants["recorder"].subscribe) == set(keys.recorded(s.agent_ids))
    assert set(grants["world"].publish) >= {keys.observation(i) for i in s.agent_ids}
    # The operator (swarm fault, swarm status) says only faults, and hears who is alive and
    # how far the run is recorded, never an agent's state.
    assert grants["operator"].publish == (keys.fault_commands,)
    assert set(grants["operator"].subscribe) == {keys.faults, keys.world_control,
                                                 keys.recorder_progress}
    assert set(grants["operator"].watch) == {keys.world_alive, keys.all_agents_alive,
                                             keys.recorder_alive}
    # Whatever anyone may hear, somebody may say (the operator says control/faults).
    said = {k for g in grants.values() for k in g.publish}
    heard = {k for g in grants.values() for k in g.subscribe}
    assert heard <= said


def test_every_process_declares_exactly_keys_its_grant_names(paper, tmp_path):
    """The processes' own subscriptions, publishers and tokens are in their grants, key
    for key: no wildcard wider than the rules (the rules would deny it)."""
    from swarm_runtime.runtime.agent import AgentProcess
    from swarm_runtime.tools.recorder import Recorder
    from swarm_runtime.runtime.world import WorldProcess, build_parser
    s, d = paper
    keys = protocol.Keys("r")
    grants = security.run_grants(s, keys)
    sessions = {}
    for i in s.agent_ids:
        sessions[f"agent-{i}"] = FakeSession()
        AgentProcess(d, i, keys, sessions[f"agent-{i}"], silence=1.0)
    sessions["world"] = FakeSession()
    WorldProcess(d, keys, sessions["world"],
                 build_parser().parse_args(["--scenario", str(PAPER16), "--recorder"]))
    sessions["recorder"] = FakeSession()
    Recorder(d, PAPER16.read_text(), keys, sessions["recorder"], tmp_path / "r.mcap", 1.0)
    for name, session in sessions.items():
        g = grants[name]
        assert set(session.declared["subscriber"]) == set(g.subscribe), name
        assert set(session.declared["publisher"]) <= set(g.publish), name
        # A token's key carries the session's id: each lies under one granted pattern.
        assert sorted(next(p for p in g.tokens if key_matches(p, t))
                      for t in session.declared["token"]) == sorted(g.tokens), name
        assert set(session.declared["watch"]) == set(g.watch), name


def test_swarm_status_in_a_secure_run_declares_exactly_the_operators_grant():
    from swarm_runtime.cli.status import listen
    keys = protocol.Keys("r")
    g = security.grants({}, keys)["operator"]
    session = FakeSession()
    heard = listen(session, "r", secure=True, wait=0.05)
    assert not heard.world  # nobody there: it listened, and declared only what it may
    assert set(session.declared["subscriber"]) == set(g.subscribe)
    assert set(session.declared["watch"]) == set(g.watch)
    assert session.declared["publisher"] == session.declared["token"] == []


def test_the_hub_applies_each_far_ends_grant_and_a_spoke_its_own_mirrored(paper):
    s, _ = paper
    keys = protocol.Keys("r")
    grants = security.run_grants(s, keys)
    hub = security.access_control("world", True, grants)
    assert hub["default_permission"] == "deny"
    names = {n for subject in hub["subjects"] for n in subject["cert_common_names"]}
    assert names == set(grants) - {"world", "router"}  # the router is granted nothing
    rules = {r["id"]: r for r in hub["rules"]}
    assert rules["agent-3 puts"]["flows"] == ["ingress"]
    assert set(rules["agent-3 puts"]["key_exprs"]) == set(grants["agent-3"].publish)
    assert set(rules["agent-3 hears"]["key_exprs"]) == set(grants["agent-3"].subscribe)
    assert rules["agent-3 hears"]["flows"] == ["egress"]
    spoke = security.access_control("agent-3", False, grants)
    assert spoke["subjects"] == [{"id": "cn hub", "cert_common_names": list(security.HUBS)}]
    mirrored = {r["id"]: r for r in spoke["rules"]}
    assert mirrored["agent-3 puts"]["flows"] == ["egress"]
    assert mirrored["agent-3 hears"]["flows"] == ["ingress"]
    with pytest.raises(FlagError, match="'mallory' has no grant"):
        security.access_control("mallory", False, grants)


def test_certificates_name_their_identity_and_a_missing_or_wrong_one_is_named(tmp_path):
    out = create_authority(tmp_path / "c", ["world", "agent-3"])
    ca, cert, key = identity_files(out, "agent-3")
    c = x509.load_pem_x509_certificate(cert.read_bytes())
    assert c.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "agent-3"
    issuer = x509.load_pem_x509_certificate(ca.read_bytes())
    assert c.issuer == issuer.subject
    c.verify_directly_issued_by(issuer)
    hosts = c.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "agent-3" in hosts.get_values_for_type(x509.DNSName)
    assert oct(key.stat().st_mode & 0o777) == "0o600"
    with pytest.raises(CertificateError, match=r"no agent-5\.pem, agent-5\.key for identity"):
        identity_files(out, "agent-5")
    (out / "agent-5.pem").write_bytes(cert.read_bytes())
    (out / "agent-5.key").write_bytes(key.read_bytes())
    with pytest.raises(CertificateError, match="issued to 'agent-3', not to 'agent-5'"):
        identity_files(out, "agent-5")
    # A certificate of another authority (an older run's) beside this run's ca.pem.
    older = create_authority(tmp_path / "old", ["agent-3"])
    for suffix in ("pem", "key"):
        (out / f"agent-3.{suffix}").write_bytes((older / f"agent-3.{suffix}").read_bytes())
    with pytest.raises(CertificateError, match="was not issued by the CA of"):
        identity_files(out, "agent-3")


@pytest.mark.parametrize("argv, message", [
    (["--mode", "peer"], "--secure needs --mode client or router"),
    (["--connect", "tcp/127.0.0.1:7447"], "speaks only TLS; use tls/127.0.0.1:7447"),
])
def test_an_agent_refuses_a_secure_setting_it_cannot_honour(tmp_path, argv, message, capsys):
    from swarm_runtime.runtime.agent import main
    certs = create_authority(tmp_path / "c", identities([3]))
    code = main(["--scenario", str(PAPER16), "--id", "3", "--secure", str(certs), *argv])
    assert code == 2
    assert message in capsys.readouterr().err


def test_swarm_certs_writes_one_certificate_per_process_of_the_scenario(tmp_path, paper):
    s, _ = paper
    assert swarm(["certs", str(tmp_path / "c"), str(PAPER16)]) == 0
    for name in identities(s.agent_ids):
        identity_files(tmp_path / "c", name)
        # Each process's directory holds the CA and its own pair, and no other key.
        assert sorted(p.name for p in (tmp_path / "c" / name).iterdir()) == sorted(
            ["ca.pem", f"{name}.pem", f"{name}.key"])
    assert swarm(["certs", str(tmp_path / "d"), str(PAPER16), "--days", "0"]) == 2


def test_swarm_up_checks_every_certificate_before_it_starts_anything(tmp_path, capsys):
    certs = create_authority(tmp_path / "c", ["world", "recorder", "operator"], split=True)
    code = swarm(["up", str(PAPER16), "--secure", str(certs), "--out", str(tmp_path / "run")])
    assert code == 2
    assert "has no ca.pem, agent-1.pem, agent-1.key for identity 'agent-1'" in \
        capsys.readouterr().err
    assert not (tmp_path / "run" / "pids.json").exists()  # no process was started


# --- TLS only ---------------------------------------------------------------------------

def test_secure_settings_neither_listen_nor_connect_on_plain_tcp(tmp_path):
    """transport/link/protocols = ["tls"]: a secure hub cannot even listen on tcp/, and a
    secure spoke cannot reach a plain router that is there."""
    certs = create_authority(tmp_path / "c", ["world", "agent-3"])
    grants = security.grants({3: ()}, protocol.Keys("tcp"))
    with pytest.raises(ConnectError, match="Unsupported protocol: tcp"):
        open_session("router", [], [f"tcp/127.0.0.1:{free_port()}"], patience=0.5,
                     settings=security.session_settings(certs, "world", True, grants))
    plain = f"tcp/127.0.0.1:{free_port()}"
    router = open_session("router", [], [plain])
    spoke = security.session_settings(certs, "agent-3", False, grants)
    try:
        # The control: the same settings but the protocol list reach the plain router.
        open_session("client", [plain], [], patience=5.0, settings={
            k: v for k, v in spoke.items() if k != "transport/link/protocols"}).close()
        with pytest.raises(ConnectError, match="Unable to connect"):
            open_session("client", [plain], [], patience=0.5, settings=spoke)
    finally:
        router.close()


# --- a spoke's own rules, on a real link ------------------------------------------------

def test_a_spoke_sends_only_what_its_own_rules_grant_even_through_an_open_router(tmp_path):
    """A router without rules forwards anything; agent 3's own (mirrored) rules still keep
    it from putting on agent 5's keys, and let its own keys through."""
    certs = create_authority(tmp_path / "c", ["router", "agent-3", "agent-4"])
    keys = protocol.Keys("spoke")
    grants = security.grants({3: (4,), 4: (3,), 5: (4,)}, keys)
    endpoint = f"tls/127.0.0.1:{free_port()}"
    tls_only = {"transport/link/protocols": ["tls"]}
    router = open_session("router", [], [endpoint], settings=tls_only | {
        "transport/link/tls": security.tls(certs, "router")})
    try:
        listener = open_session("client", [endpoint], [], settings=tls_only | {
            "transport/link/tls": security.tls(certs, "agent-4")})
        sender = open_session("client", [endpoint], [], settings=security.session_settings(
            certs, "agent-3", False, grants))
        heard = Counter()
        subs = [listener.declare_subscriber(
            k, lambda s: heard.update([(str(s.key_expr), s.payload.to_bytes())]))
            for k in (keys.neighbour(3), keys.neighbour(5))]

        def probe_heard():  # the subscriptions have reached the sender: a probe comes back
            sender.put(keys.neighbour(3), b"probe")
            return wait_until(lambda: heard[(keys.neighbour(3), b"probe")] > 0, 0.2)
        assert wait_until(probe_heard, 10.0, every=0.0)
        for _ in range(5):
            sender.put(keys.neighbour(5), b"forged")
            sender.put(keys.neighbour(3), b"mine")
        # The last put is a granted one: once all five are in, every forged one put before
        # them would have come (one sender, one link, in order).
        assert wait_until(lambda: heard[(keys.neighbour(3), b"mine")] == 5)
        assert not [k for k in heard if k[0] == keys.neighbour(5)], heard
        assert heard[(keys.neighbour(3), b"mine")] == 5
        del subs
        for s in (listener, sender):
            s.close()
    finally:
        router.close()


# --- a secure run under attack ----------------------------------------------------------

def _tls_only(certs: Path, name: str) -> dict:
    """TLS with ``name``'s certificate and no access rules of its own: a process that does
    not restrict itself, so that what stops it is the hub."""
    return {"transport/link/protocols": ["tls"], "transport/link/tls": security.tls(certs, name)}


def _malformed(payload: bytes) -> bool:
    try:
        protocol.decode(payload)
    except ProtocolError:
        return True
    return False


def _listen(inbox: Inbox, seconds: float) -> Counter:
    got: Counter[tuple] = Counter()
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        item = inbox.get(left)
        if item is not None:
            got[(item[0], item[1])] += 1
    return got


@pytest.fixture(scope="module")
def attacked(tmp_path_factory, paper):
    """A secure `swarm up` of the case study, attacked while it runs."""
    s, _ = paper
    tmp = tmp_path_factory.mktemp("secure")
    certs = create_authority(tmp / "certs", identities(s.agent_ids) + ["mallory"])
    other = create_authority(tmp / "other", ["agent-3"])
    out = tmp / "run"
    found = {}
    # Paced: the run lasts HORIZON / PACE seconds however fast the machine is, so every
    # attack lands while it runs.
    with running_swarm(str(PAPER16), out, "--secure", str(certs), "--horizon", str(HORIZON),
                       "--json", until_tick=20, pace=PACE) as proc:
        where = json.loads((out / "run.json").read_text())
        keys = protocol.Keys(where["run"])
        endpoint = where["endpoint"]
        found["endpoint"], found["run"] = endpoint, where["run"]
        # Strangers at the door: another CA, no certificate, plain TCP.
        for case, settings in (
                ("other CA", _tls_only(other, "agent-3") | {
                    "transport/link/tls": security.tls(other, "agent-3")}),
                ("foreign certificate", {  # trusts the run's CA, shows another CA's cert
                    "transport/link/protocols": ["tls"],
                    "transport/link/tls": security.tls(certs, "agent-3") | {
                        "connect_certificate": str(other / "agent-3.pem"),
                        "connect_private_key": str(other / "agent-3.key")}}),
                ("no certificate", {"transport/link/protocols": ["tls"],
                                    "transport/link/tls": {
                                        "root_ca_certificate": str(certs / "ca.pem")}}),
                ("plain TCP", None)):
            target = endpoint if settings else endpoint.replace("tls/", "tcp/")
            t0 = time.monotonic()
            with pytest.raises(ConnectError) as refused:
                open_session("client", [target], [], patience=3.0, settings=settings).close()
            found[case] = (str(refused.value), time.monotonic() - t0)
        # The impostor: agent 3's certificate, publishing on agent 5's keys and others'.
        impostor = open_session("client", [endpoint], [], settings=_tls_only(certs, "agent-3"))
        snooper = open_session("client", [endpoint], [], settings=_tls_only(certs, "agent-3"))
        stranger = open_session("client", [endpoint], [], settings=_tls_only(certs, "mallory"))
        try:
            spy = Inbox(snooper)
            for key in (keys.neighbour(9), keys.observation(9), keys.control(9),
                        f"{keys.prefix}/**", keys.neighbour(4)):
                spy.subscribe(key)
            spy.watch_liveliness(keys.world_alive)
            lurker = Inbox(stranger)
            lurker.subscribe(keys.neighbour(4))
            lurker.watch_liveliness(keys.world_alive)
            rogue = rogue_payloads(where["run"])
            forged = protocol.NeighbourMessage(5, 10_000, {}, {}, {}).encode()  # claims to be 5
            sent = rogue + [(keys.neighbour(5), forged)] * 3
            # As the world: a Stop and a Membership that drops agent 7. Either would end or
            # change the run, which the tests below would see.
            sent += [(keys.world_control, protocol.Stop(30, "forged", True).encode()),
                     (keys.world_control, protocol.Membership(30, {7: 30}, {},
                                                              "forged").encode())]
            own = [(keys.neighbour(3), p) for k, p in rogue
                   if k == keys.neighbour(5) and _malformed(p)]
            publishers = {}
            for key, payload in sent + own:
                if key not in publishers:
                    publishers[key] = lockstep_publisher(impostor, key)
                publishers[key].put(payload)
            found["own"] = len(own)
            found["spy"] = _listen(spy, 1.0)
            found["lurker"] = _listen(lurker, 0.5)
            # Faults: the impostor's command is not let in; the operator's is (a loss of
            # probability 0, which changes nothing, so the run stays the reference).
            forged_fault = Fault("drop", start=1.0, duration=0.2, source=1, target=2)
            lockstep_publisher(impostor, keys.fault_commands).put(
                protocol.FaultCommand(0, fault_to_json(forged_fault)).encode())
            found["operator"] = swarm(["fault", "loss", "--run", where["run"], "--connect",
                                       endpoint, "--secure", str(certs), "--source", "1",
                                       "--target", "2", "--loss", "0", "--duration", "0.1"])
            assert proc.poll() is None, "the run ended before the attacks did"
        finally:
            for session in (impostor, snooper, stranger):
                session.close()
        stdout, _ = proc.communicate(timeout=180)
    found["verdict"] = json.loads(stdout)
    found["out"] = out
    return found


def test_the_secure_case_study_is_the_reference_bit_for_bit(attacked):
    v = attacked["verdict"]
    assert v["stop_reason"] == "horizon", v.get("message")
    c = v["counters"]
    assert c["deadline_misses"] == 0 and c["observer_bound_violations"] == 0
    assert c["estimate_bound_violations"] == 0 and c["funnel_violations"] == 0
    # The reference of the scenario the run was given: the design certifies its tick over
    # the run's own horizon, and puts that horizon on a tick.
    s = scenario.load(str(PAPER16), horizon=HORIZON)
    reference = sim.run_lockstep(design_file.design_for(s, None))
    arrays = np.load(attacked["out"] / "result.npz")
    assert np.array_equal(arrays["X"], reference.X)
    assert np.array_equal(arrays["X_hat"], reference.X_hat)
    assert attacked["endpoint"].startswith("tls/")


def test_agent_3s_certificate_on_agent_5s_keys_is_heard_by_none_of_5s_neighbours(attacked,
                                                                                 paper):
    s, _ = paper
    v = attacked["verdict"]
    published = v["counters"]["ticks"] + 1  # agent 5 speaks at ticks 0..K
    comm = s.comm_graph()
    for i in comm.neighbors(5):
        # One message from 5 per tick, the genuine ones; none of the impostor's 20.
        assert v["received_by"][str(i)]["5"] == published, i
        if i not in comm.neighbors(3):
            assert v["agents_rejected"][str(i)] == 0, i
    # The same impostor on its own key is heard: it was connected and heard where allowed.
    for i in comm.neighbors(3):
        assert v["agents_rejected"][str(i)] == attacked["own"], i
    # Nor did its puts on world/obs/2 and agent/4/ctrl reach agent 2 or the world.
    assert v["agents_rejected"]["2"] == (attacked["own"] if 2 in comm.neighbors(3) else 0)
    assert v["counters"]["rejected"] == 0


def test_only_the_operator_can_inject_a_fault(attacked):
    assert attacked["operator"] == 0  # swarm fault --secure: confirmed by the world
    (injected,) = attacked["verdict"]["counters"]["faults_injected"]
    assert "loss 0" in injected["fault"]  # and agent 3's forged drop never arrived


def test_an_agent_cannot_hear_a_non_neighbour(attacked, paper):
    s, _ = paper
    spy = attacked["spy"]
    assert 9 not in s.comm_graph().neighbors(3) and 4 in s.comm_graph().neighbors(3)
    keys = protocol.Keys(attacked["run"])
    heard = {key for kind, key in spy if kind == "data"}
    # Agent 9's keys and the wildcard brought nothing; the neighbour's key did.
    assert heard == {keys.neighbour(4)}, heard
    assert ("alive", keys.world_alive) in spy


def test_an_identity_the_run_does_not_know_is_let_in_by_tls_and_granted_nothing(attacked):
    # zenoh.open returned a session, and it reaches nobody: not even the world's token,
    # which is how every process of a run finds out (transport.not_connected).
    assert attacked["lurker"] == Counter()


@pytest.mark.parametrize("case, says", [
    ("other CA", "the server's certificate is not trusted by this run's CA"),
    ("foreign certificate", "the server refused this process's certificate"),
    ("no certificate", "the server refused this process's certificate"),
    ("plain TCP", "a secure run listens on tls/ only"),
])
def test_a_stranger_cannot_join_and_is_told_why(attacked, case, says):
    message, seconds = attacked[case]
    assert says in message, message
    if case != "plain TCP":  # a refused handshake is not retried
        assert seconds < 2.0


def test_an_agent_that_never_sees_the_world_says_it_is_not_connected(tmp_path):
    """A secure router is up and lets agent 3 in, but there is no world: zenoh.open
    succeeds, and the agent gives up on the missing token with a message, exit status 3."""
    certs = create_authority(tmp_path / "c", identities([3]))
    endpoint = f"tls/127.0.0.1:{free_port()}"
    scenario_file = PAPER16
    router = subprocess.Popen([sys.executable, "-m", "swarm_runtime.cli", "router", "--listen",
                               endpoint, "--secure", str(certs), "--scenario",
                               str(scenario_file), "--run", "lonely"],
                              stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        assert "routing on tls/" in router.stderr.readline()
        agent = subprocess.run([sys.executable, "-m", "agent", "--scenario", str(scenario_file),
                                "--id", "3", "--run", "lonely", "--connect", endpoint,
                                "--secure", str(certs), "--silence", "2"],
                               capture_output=True, text=True, cwd=ROOT, timeout=60)
    finally:
        router.terminate()
        router.wait(timeout=10)
    assert agent.returncode == 3, agent.stderr
    assert "not connected to the run: the world's liveliness token did not appear within 2 s" \
        in agent.stderr


@pytest.mark.parametrize("hub_name", ["world", "router"])
@pytest.mark.parametrize("rules", [True, False])
def test_agent_3_cannot_hide_the_death_of_agent_7_behind_a_token_of_its_own(paper, tmp_path,
                                                                           rules, hub_name):
    """Agent 3 may declare only its own token: with the rules, a token it declares under
    agent 7's id is refused, and the world hears only agent 7's; without them (the
    control), the world hears both. Either way agent 7's own token has a key of its
    session's, so the world sees it go when agent 7 dies (two tokens on one key would
    look like one, and the key would go only when both went)."""
    s, _ = paper
    certs = create_authority(tmp_path / "c", identities(s.agent_ids))
    keys = protocol.Keys("tokens")
    grants = security.run_grants(s, keys)
    endpoint = f"tls/127.0.0.1:{free_port()}"
    hub = (security.session_settings(certs, hub_name, True, grants) if rules else
           _tls_only(certs, hub_name))
    router = open_session("router", [], [endpoint], settings=hub)
    try:
        # The world watches: the hub itself (swarm up), or a client of a router (compose).
        world = router if hub_name == "world" else open_session(
            "client", [endpoint], [], settings=_tls_only(certs, "world"))
        agent7 = open_session("client", [endpoint], [], settings=_tls_only(certs, "agent-7"))
        agent3 = open_session("client", [endpoint], [], settings=_tls_only(certs, "agent-3"))
        own, foreign = (keys.agent_token(7, str(s.zid())) for s in (agent7, agent3))
        tokens = [agent7.liveliness().declare_token(own),
                  agent3.liveliness().declare_token(foreign)]
        inbox = Inbox(world)
        inbox.watch_liveliness(keys.all_agents_alive)
        heard = {("alive", own): 1} if rules else {("alive", own): 1, ("alive", foreign): 1}
        assert _listen(inbox, 0.5) == heard
        agent7.close()  # agent 7 dies
        seen = _listen(inbox, 1.0)
        assert ("gone", own) in seen and ("gone", foreign) not in seen, seen
        del tokens
        for session in {world, agent3} - {router}:
            session.close()
    finally:
        router.close()
