"""transport.Inbox on real Zenoh sessions: the order a process sees its messages in, and the
ways a main thread blocked on a hot channel is woken (a cold message, its timeout)."""

from __future__ import annotations

import threading
import time

import pytest

from swarm_runtime.runtime.transport import Inbox, close_quietly, free_port, open_session


@pytest.fixture
def pair():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session("router", [], [endpoint], patience=10.0)
    client = open_session("client", [endpoint], [], patience=10.0)
    yield router, client
    close_quietly(client)
    close_quietly(router)


def wait_for(predicate, seconds=5.0):
    """Whether ``predicate`` holds within ``seconds``: as soon as it does."""
    end = time.monotonic() + seconds
    while not predicate() and time.monotonic() < end:
        time.sleep(0.01)
    return predicate()


def reached(inbox, client, seconds=5.0, key="t/probe") -> bool:
    """Whether the inbox's subscriptions have reached the client, as soon as they have: a
    probe on a cold key subscribed after them is put until it comes back (Zenoh declares
    a session's subscriptions to its peer in order: the probe's last). A probe that
    finds no subscriber is dropped, so one comes back at most once in the usual case."""
    inbox.subscribe(key)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        client.put(key, b"probe")
        item = inbox.get(0.5)
        if item is not None and item[1] == key:
            return True
    return False


def test_a_process_s_last_input_comes_before_its_token_s_end(pair):
    """The world waits on agent 1's key; agent 2 sends its input and is gone at once. The
    input must be seen before the end of the token, or the world would call agent 2 lost
    with its input of the tick in hand."""
    router, client = pair
    inbox = Inbox(router)
    inbox.subscribe("t/ctl/1", hot=True)
    inbox.subscribe("t/ctl/2", hot=True)
    inbox.watch_liveliness("t/alive/*")
    token = client.liveliness().declare_token("t/alive/2")
    assert inbox.get(5.0, "t/ctl/1")[0] == "alive"
    assert reached(inbox, client)
    client.put("t/ctl/2", b"input of tick k")
    token.undeclare()
    assert wait_for(lambda: not inbox.queue.empty())  # the token's end has come
    first, second = inbox.get(1.0, "t/ctl/1"), inbox.get(1.0, "t/ctl/1")
    assert first == ("data", "t/ctl/2", b"input of tick k")
    assert second == ("gone", "t/alive/2", b"")


def test_a_cold_message_wakes_a_thread_blocked_on_a_hot_channel(pair):
    router, client = pair
    inbox = Inbox(router)
    inbox.subscribe("t/nbr/5", hot=True)
    inbox.subscribe("t/world/ctl")
    assert reached(inbox, client)
    # Put once the main thread blocks on the hot channel (it sets inbox.expect to wait).
    blocked = threading.Event()  # set before the put: the put came while it was blocked

    def put_when_blocked():
        if wait_for(lambda: inbox.expect == "t/nbr/5"):
            blocked.set()
            client.put("t/world/ctl", b"stop")
    threading.Thread(target=put_when_blocked, daemon=True).start()
    item = inbox.get(10.0, "t/nbr/5")  # None would be the timeout: not woken
    assert item == ("data", "t/world/ctl", b"stop") and blocked.is_set()


@pytest.mark.parametrize("timeout", [0.05, 0.5])
def test_a_blocked_wait_ends_at_its_timeout_with_nothing(pair, timeout):
    router, _ = pair
    inbox = Inbox(router)
    inbox.subscribe("t/obs/3", hot=True)
    began = time.monotonic()
    assert inbox.get(timeout, "t/obs/3") is None
    took = time.monotonic() - began
    assert took >= timeout  # never before it; how much after is the machine's load
    assert inbox.expect is None  # nobody pokes a key that is no longer waited on


@pytest.mark.parametrize("others", [True, False])
@pytest.mark.parametrize("expect", ["t/nbr/5", "t/obs/12", None])
def test_a_cold_message_comes_before_the_backlog_sent_after_it(pair, expect, others):
    """A paused agent wakes to a backlog: the world's Membership that lost it at tick k,
    then its observations of ticks k + 1 on. Whichever key it waits on, the Membership
    must come before every one of those observations, or the agent runs the ticks on with
    the laws of an agent in the loop (it once ran 225 ticks so, then waited for ever)."""
    router, client = pair
    inbox = Inbox(router)
    inbox.subscribe("t/obs/12", hot=True)
    inbox.subscribe("t/nbr/5", hot=True)
    inbox.subscribe("t/world/ctl")
    assert reached(inbox, client)
    client.put("t/world/ctl", b"lost at k")
    for k in range(1, 41):
        client.put("t/obs/12", b"obs %d" % k)
        client.put("t/nbr/5", b"nbr %d" % k)
    client.put("t/world/ctl", b"marker")  # sent last: once it is queued, all is here
    assert wait_for(lambda: inbox.queue.qsize() == 2)
    seen = []
    while (item := inbox.get(0.2, expect, others=others)) is not None:
        seen.append(item[2])
    assert seen[0] == b"lost at k"
    assert [p for p in seen if p.startswith(b"obs")] == [b"obs %d" % k for k in range(1, 41)]
    assert [p for p in seen if p.startswith(b"nbr")] == [b"nbr %d" % k for k in range(1, 41)]
    assert len(seen) == 82
