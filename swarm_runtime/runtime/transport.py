"""Zenoh sessions for the processes of a run: connection flags, publishers, one inbox.

This is the only module of the package that imports zenoh, and nothing in the maths
imports it. The embedded default needs nothing installed: the world is a Zenoh router
listening on loopback and every other process connects to it as a client. ``swarm
router`` runs a router of its own for runs across machines.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import socket
import ssl
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import zenoh

from ..core.errors import FlagError, SwarmError
from .flags import ENV_LEASE, LEASE, add_lease_flag, add_scheduling_flag, add_timing_flags, \
    check_scheduling, lease_from
from .flags import timing_overrides  # noqa: F401 - for the processes

DEFAULT_PORT = 7447


# Environment variables that stand in for the connection flags (a flag given wins), so that
# a compose file or a shell sets them once for every process.
ENV_MODE, ENV_CONNECT, ENV_RUN, ENV_CONFIG = ("SWARM_MODE", "SWARM_CONNECT", "SWARM_RUN",
                                              "SWARM_ZENOH_CONFIG")



MODES = ("peer", "client", "router")


def add_zenoh_flags(parser: argparse.ArgumentParser, default_mode: str) -> None:
    """The connection flags every process shares (as in zenoh-python's examples); each
    defaults to its environment variable (SWARM_MODE, SWARM_CONNECT as a comma-separated
    list, SWARM_RUN, SWARM_ZENOH_CONFIG), then to the built-in default."""
    mode = os.environ.get(ENV_MODE) or default_mode  # checked in Connection.from_args
    group = parser.add_argument_group("zenoh")
    group.add_argument("--mode", choices=MODES, default=mode,
                       help=f"zenoh session mode (default: ${ENV_MODE}, else {default_mode})")
    group.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                       help=f"endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable; "
                            f"default: ${ENV_CONNECT}, comma-separated)")
    group.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                       help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)")
    group.add_argument("--run", default=os.environ.get(ENV_RUN) or "default", metavar="ID",
                       help=f"run id: the key prefix swarm/<ID>, so that runs never mix "
                            f"(default: ${ENV_RUN}, else 'default')")
    group.add_argument("--zenoh-config", default=os.environ.get(ENV_CONFIG) or None,
                       metavar="FILE",
                       help="a Zenoh configuration file (JSON5) to start from; the run's own "
                            f"settings go on top (default: ${ENV_CONFIG})")
    group.add_argument("--secure", metavar="DIR",
                       help="secure mode: mutual TLS with the certificates in DIR (swarm certs "
                            "DIR) and access control from the scenario's graph; tls/ endpoints")
    add_lease_flag(group)
    parser.set_defaults(_env_connect=[e.strip() for e in
                                      os.environ.get(ENV_CONNECT, "").split(",") if e.strip()])


def connect_endpoints(args) -> list[str]:
    """The endpoints to connect to: the --connect flags, else $SWARM_CONNECT, else none."""
    return args.connect if args.connect is not None else list(getattr(args, "_env_connect", []))


def default_endpoint(args) -> str:
    """The loopback endpoint of the embedded default, TLS in secure mode."""
    return f"{'tls' if getattr(args, 'secure', None) else 'tcp'}/127.0.0.1:{DEFAULT_PORT}"


@dataclass(frozen=True)
class Connection:
    """How one process joins a run, as one value: built once from its flags and their
    environment variables (``from_args``), then passed down; nothing below reads argparse.

    ``secure`` is the certificate directory of secure mode (``swarm certs``), or None.
    """

    mode: str
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    run: str = "default"
    secure: str | None = None
    zenoh_config: str | None = None
    lease: float = LEASE

    @classmethod
    def from_args(cls, args, role: str = "client") -> Connection:
        """The settings of a process parsed with ``add_zenoh_flags``, with its role's
        default endpoints: a ``"client"`` (an agent) connects to the embedded default
        unless it is itself a router, the ``"recorder"`` connects there in any mode, and
        the ``"world"`` listens there unless it connects elsewhere."""
        if args.mode not in MODES:  # only an environment variable can get past argparse
            raise SwarmError(f"${ENV_MODE}={args.mode!r}: expected one of {', '.join(MODES)}")
        connect, listen = connect_endpoints(args), list(args.listen)
        if role == "world":
            if not listen and args.mode == "router" and not connect:
                listen = [default_endpoint(args)]
        elif not connect and (args.mode != "router" or role == "recorder"):
            connect = [default_endpoint(args)]
        return cls(args.mode, tuple(connect), tuple(listen), args.run,
                   getattr(args, "secure", None) or None, getattr(args, "zenoh_config", None),
                   lease_from(getattr(args, "lease", None)))

    def open(self, identity: str, s, patience: float = 30.0) -> zenoh.Session:
        """The session of one process of a run, secure when ``secure`` is set.

        ``identity`` is the common name of the process's certificate; the access-control
        rules come from the scenario ``s`` and the run id (``security.py``). A process
        whose grant does not depend on the graph (the operator) may pass ``s=None``.
        """
        connect, listen, settings = list(self.connect), list(self.listen), None
        if self.secure:
            from . import security
            if self.mode == "peer":
                raise FlagError("--secure needs --mode client or router: the access rules "
                                 "are enforced where every link ends, at a router")
            if self.mode == "router" and connect:
                raise FlagError("--secure with --mode router and --connect: a secure run has "
                                 "one router, where every link ends; connect to it with "
                                 "--mode client")
            connect = [security.require_tls(e) for e in connect]
            listen = [security.require_tls(e) for e in listen]
            settings = security.run_settings(self.secure, identity, self.mode == "router",
                                             self.run, s)
        return open_session(self.mode, connect, listen, patience, settings, self.zenoh_config,
                            self.lease)


def add_process_flags(parser: argparse.ArgumentParser) -> None:
    """The flags of every process of a run besides the connection: the timing overrides
    (``flags.py``, shared with the swarm commands), the run's design file and how the
    process shares the cores (``share_the_cores``)."""
    add_timing_flags(parser)
    parser.add_argument("--design", metavar="FILE",
                        help="the run's design file (swarm up writes it); without it the "
                             "process designs the scenario itself")
    add_scheduling_flag(parser)


def share_the_cores(policy: str) -> None:
    """Run this process, and every thread it starts, under ``policy``.

    The processes of a run outnumber the cores, and each message wakes someone: under
    Linux's default policy a woken thread preempts the running one, so the sender of a
    message is switched out mid-tick for a receiver that soon blocks again. Under
    SCHED_BATCH a woken thread waits for the running one to block or use up its slice.
    Measured on two cores (the case study, ``perf stat`` of ``swarm up``): 226,000 context
    switches against 140,000, 17% less CPU, 11% more ticks a second; the lockstep is the
    same. Applied to the threads already running (numpy's, Zenoh's if opened) by their
    ids; threads started later inherit it. Only threads under the default policy change:
    a real-time policy given with ``chrt`` stays. ``inherit`` changes nothing. Where the
    platform has no such policy (not Linux) the process runs as it is; where it refuses
    it, the process runs as it is and says so.
    """
    check_scheduling(policy)
    batch = getattr(os, "SCHED_BATCH", None)
    if policy == "inherit" or batch is None:
        return
    try:
        threads = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        threads = [0]  # the calling thread
    for tid in threads:
        try:
            if os.sched_getscheduler(tid) == os.SCHED_OTHER:
                os.sched_setscheduler(tid, batch, os.sched_param(0))
        except ProcessLookupError:
            continue  # a thread that ended meanwhile
        except OSError as exc:
            print(f"note: --scheduling batch refused ({exc.strerror}); running under the "
                  "default policy", file=sys.stderr)
            return


def check_endpoint(text: str) -> str:
    """A zenoh endpoint such as tcp/127.0.0.1:7447; a FlagError naming the problem."""
    proto, sep, address = text.partition("/")
    if not sep or proto not in ("tcp", "udp", "tls", "quic", "unixsock-stream", "ws"):
        raise FlagError(f"endpoint {text!r} must look like tcp/HOST:PORT")
    if proto in ("tcp", "udp", "tls", "quic", "ws"):
        host, colon, port = address.rpartition(":")
        if not colon or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise FlagError(f"endpoint {text!r} needs HOST:PORT with a port in 1..65535")
    return text


def config_from_file(path: str) -> zenoh.Config:
    """A user's Zenoh configuration file, or a SwarmError that names it and what is wrong."""
    try:
        with open(path, encoding="utf-8") as f:
            f.read(1)
    except OSError as exc:
        raise SwarmError(f"--zenoh-config {path}: cannot read it: {exc.strerror}") from None
    try:
        return zenoh.Config.from_file(path)
    except zenoh.ZError as exc:
        raise SwarmError(f"--zenoh-config {path}: not a Zenoh configuration: {exc}") from None


_sessions_opened = False


def sessions_opened() -> bool:
    """Whether this process has opened a Zenoh session (its runtime threads then live on,
    even after the session closes, and a forked child would not have them)."""
    return _sessions_opened


class ConnectError(SwarmError, ValueError):
    """A session could not reach any of its endpoints in time."""


def open_session(mode: str, connect: list[str], listen: list[str],
                 patience: float = 30.0, settings: dict | None = None,
                 config_file: str | None = None, lease: float | None = None) -> zenoh.Session:
    """Open a session; multicast scouting is off, so only the given endpoints are used.

    A process may start before the one it connects to listens (compose starts services
    in any order): opening is retried for ``patience`` seconds, then ConnectError.
    ``settings`` (config path -> value) are the secure mode's TLS and access control; a
    TLS handshake that is refused is not retried: ConnectError says which side refused.
    ``lease``: seconds a silent link lives (default: $SWARM_LEASE, else ``LEASE``).
    """
    global _sessions_opened
    if not _sessions_opened and os.environ.get("RUST_LOG"):
        zenoh.init_log_from_env_or("error")  # Zenoh's own logging, as RUST_LOG says, on stderr
    _sessions_opened = True  # from now on this process has Zenoh's threads (see forking.py)
    conf = zenoh.Config() if config_file is None else config_from_file(config_file)
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    lease = lease_from(os.environ.get(ENV_LEASE)) if lease is None else lease
    conf.insert_json5("transport/link/tx/lease", str(round(lease * 1000)))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps([check_endpoint(e) for e in connect]))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps([check_endpoint(e) for e in listen]))
    for path, value in (settings or {}).items():
        conf.insert_json5(path, json.dumps(value))
    tls_files = (settings or {}).get("transport/link/tls")
    deadline = Deadline(patience)
    while True:
        try:
            return zenoh.open(conf)
        except zenoh.ZError as exc:
            where = ", ".join(connect or listen) or "no endpoint"
            refused = [f"{e}: {why}" for e in connect
                       if tls_files and (why := tls_refusal(e, tls_files))]
            if refused:
                raise ConnectError(f"cannot join the run on {where}: the TLS handshake "
                                   f"failed: {'; '.join(refused)}") from None
            if deadline.passed():
                hint = "" if tls_files else plain_hint(connect)
                raise ConnectError(f"cannot open a zenoh session ({mode}) on {where} within "
                                   f"{patience:g} s: {str(exc).split(' at ')[0]}{hint}") from None
            time.sleep(0.1)


def plain_hint(connect: list[str]) -> str:
    """Why plain Zenoh found nobody: a listener that does not answer it is most likely a
    secure run (TLS only); no listener at all is a world not up (yet)."""
    for endpoint in connect:
        proto, _, address = endpoint.partition("/")
        host, _, port = address.rpartition(":")
        if proto != "tcp" or not port.isdigit():
            continue
        try:
            socket.create_connection((host.strip("[]"), int(port)), timeout=1.0).close()
        except OSError:
            continue
        return (f" (something listens on {address} but does not answer plain Zenoh: a secure "
                f"run listens on tls/ only; join it with --secure DIR)")
    return " (nobody listens there)"


def not_connected(seconds: float) -> str:
    """Why a process that never saw the world's liveliness token gives up.

    ``zenoh.open`` can return a session that reaches nobody: a client whose certificate
    names an identity the rules grant nothing, or one whose run id the rules do not
    cover (a Zenoh peer whose authentication failed gets a session too). The token is
    the proof of a working connection, so every process waits for it.
    """
    return (f"not connected to the run: the world's liveliness token did not appear within "
            f"{seconds:g} s (the world is not up, it runs under another --run, or this "
            f"process is not let in: in a secure run its certificate must come from the "
            f"run's CA and name an identity of this scenario)")


def tls_refusal(endpoint: str, tls_files: dict) -> str | None:
    """Why a TLS handshake with ``endpoint`` fails with these files; None when it succeeds
    or when nobody listens there yet (then opening is worth retrying).

    Zenoh only says "unable to connect"; this handshake, done with Python's ssl, tells
    an untrusted server from a refused certificate. A missing client certificate
    (``connect_certificate`` absent) is probed as such.
    """
    proto, _, address = endpoint.partition("/")
    if proto != "tls":
        return None
    host, _, port = address.rpartition(":")
    host = host.strip("[]")
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    ctx.load_verify_locations(tls_files["root_ca_certificate"])
    if tls_files.get("connect_certificate"):
        ctx.load_cert_chain(tls_files["connect_certificate"], tls_files["connect_private_key"])
    try:
        sock = socket.create_connection((host, int(port)), timeout=2.0)
    except OSError:
        return None
    try:
        with ctx.wrap_socket(sock, server_hostname=host) as tls:
            tls.settimeout(0.5)
            tls.recv(1)  # TLS 1.3: a refused client certificate shows up on the first read
    except ssl.SSLCertVerificationError as exc:
        return f"the server's certificate is not trusted by this run's CA ({exc.verify_message})"
    except ssl.SSLError as exc:
        return f"the server refused this process's certificate ({exc.reason or exc})"
    except (TimeoutError, OSError):
        return None
    finally:
        sock.close()
    return None


def free_port() -> int:
    """A TCP port on loopback that nobody listens on now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def lockstep_publisher(session: zenoh.Session, key: str):
    """Reliable, congestion control BLOCK (never drops), batched (express off)."""
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                     reliability=zenoh.Reliability.RELIABLE, express=False)


def direct(callback):
    """``callback`` run on Zenoh's own receiving thread, not on a Python thread of its own.

    zenoh-python's default (``indirect``) hands every sample to a Python thread per
    subscriber, which then wakes the main thread: two thread switches per message. Our
    callbacks only enqueue bytes, so they may run where the sample arrives.
    """
    return zenoh.handlers.Callback(callback, indirect=False)


class Inbox:
    """Every subscription of a process, read by its main thread.

    Two kinds of subscription:

    - **hot** (``subscribe(key, hot=True)``): the lockstep traffic. Each is a Zenoh FIFO
      channel that the main thread reads itself, blocking in ``recv()`` with the GIL
      released, so no Python runs on Zenoh's threads for these messages. A callback would
      take the GIL on Zenoh's receiving thread for every sample, and hand over to the
      main thread through a queue: on a 16-agent lockstep harness, callbacks ran at about
      two thirds of the tick rate of channels (docs/bench.md, its history).
    - **cold** (the default, and liveliness): rare messages (control, faults, tokens). A
      callback on Zenoh's thread queues the raw bytes, then wakes the main thread.

    The main thread says which hot key it waits for (``get(timeout, expect=KEY)``) and,
    once the other channels are empty, blocks on that one. Whatever else must wake it
    puts a *poke* on that key, local
    to the session (``Locality.SESSION_LOCAL``, so it never leaves the process): a cold
    message, and the watchdog thread once a wait has lasted ``PERIOD`` (the timeout, and
    draining the other channels, so that a flood on a key nobody waits for cannot fill
    its channel and stall Zenoh's receiving thread). A poke carries a random token of
    this process, so a remote message never passes for one.

    Order across the two kinds: a cold message comes before every hot sample taken after
    it was queued. One link delivers in the order sent, and a cold sample is queued
    before its link's next sample reaches a channel, so a world's ``Membership`` of tick
    k comes before its observation of tick k + 1, however long a backlog a paused process
    finds (taken from the channels first, it once let an agent run 225 ticks on before
    it read that it was lost). A liveliness change keeps its place after the data drained
    with it: a process's last input comes before its token's end.
    """

    PERIOD = 0.1      # [s] how often the watchdog looks at a blocked main thread
    CAPACITY = 65536  # samples a hot channel holds before Zenoh's thread waits for it

    def __init__(self, session: zenoh.Session):
        self.session = session
        self.queue: queue.SimpleQueue = queue.SimpleQueue()
        self.subscribers: list[zenoh.Subscriber] = []
        self.hot: dict[str, Any] = {}          # key -> subscriber with a FIFO channel
        self.pending: deque[tuple[str, str, bytes]] = deque()  # drained, not yet returned
        self.tokens: deque[tuple[str, str, bytes]] = deque()   # liveliness, after the data
        self.poke = os.urandom(16)
        self.expect: str | None = None         # the hot key the main thread is blocked on
        self.blocked_since = 0.0
        self.closed = False
        self.watchdog: threading.Thread | None = None

    def subscribe(self, key: str, hot: bool = False) -> None:
        if hot:
            channel: Any = zenoh.handlers.FifoChannel(self.CAPACITY)
            self.hot[key] = self.session.declare_subscriber(key, channel)
            self.subscribers.append(self.hot[key])
            if self.watchdog is None:
                self.watchdog = threading.Thread(target=self._watch, name="inbox-watchdog",
                                                 daemon=True)
                self.watchdog.start()
            return
        q = self.queue

        def on_sample(sample):
            q.put(("data", str(sample.key_expr), sample.payload.to_bytes()))
            self._wake()

        self.subscribers.append(self.session.declare_subscriber(key, direct(on_sample)))

    def watch_liveliness(self, key: str) -> None:
        """Liveliness changes of tokens under ``key`` arrive as ("alive"|"gone", key, b"")."""
        q = self.queue

        def on_change(sample):
            kind = "alive" if sample.kind == zenoh.SampleKind.PUT else "gone"
            q.put((kind, str(sample.key_expr), b""))
            self._wake()

        self.subscribers.append(
            self.session.liveliness().declare_subscriber(key, direct(on_change), history=True))

    def get(self, timeout: float, expect: str | None = None,
            others: bool = True) -> tuple[str, str, bytes] | None:
        """The next (kind, key, payload), or None after ``timeout`` seconds.

        ``expect``: the hot key whose message the caller needs next; the wait blocks on
        its channel. Messages of other keys are not lost: they come first in later calls.
        ``others``: before and after blocking on ``expect``, take what the other hot
        channels hold (as it came). False leaves it in its channel until a call that
        expects that key, or expects none, or a wait of ``PERIOD``: a caller that needs
        every channel's next message anyway (the world's N inputs) then reads each
        channel about once a tick, where taking the other N - 1 around each of N waits
        reads N^2 times.
        """
        deadline = time.monotonic() + max(timeout, 0.0)
        channel: Any = None if expect is None else self.hot.get(expect)
        key = expect or ""
        while True:
            if self.pending:
                return self.pending.popleft()
            if channel is None or not self.queue.empty() or self.tokens:
                # Data first: a process's last input comes before its token's end.
                self._drain()
                if self.pending:
                    return self.pending.popleft()
            if self.tokens:
                return self.tokens.popleft()
            if channel is not None:
                sample = channel.try_recv()
                if sample is not None:
                    payload = sample.payload.to_bytes()
                    if payload != self.poke:
                        return self._after_cold(("data", key, payload))
                    continue
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            if channel is None:
                try:
                    item = self.queue.get(timeout=min(left, self.PERIOD))
                except queue.Empty:
                    continue
                (self.pending if item[0] == "data" else self.tokens).append(item)
                continue
            # Before blocking, what the other channels hold (a lost agent's late input,
            # a message of the next tick) is taken, so it is handled about when it came.
            if others:
                self._drain(skip=expect)
                if self.pending:
                    continue
            # Published before the queue is looked at again: a cold message queued after
            # that look reads this key and pokes it (see _wake).
            self.blocked_since = time.monotonic()
            self.expect = expect
            if not self.queue.empty():
                self.expect = None
                continue
            try:
                sample = channel.recv()
            finally:
                self.expect = None
            payload = sample.payload.to_bytes()
            # What came meanwhile on other keys, next in line; after a poke (the watchdog's,
            # every PERIOD of a long wait) always, so that no channel fills meanwhile.
            if payload != self.poke:
                item = self._after_cold(("data", key, payload))
                if others:
                    self._drain(skip=expect)
                return item
            self._drain(skip=expect)

    def _after_cold(self, item: tuple[str, str, bytes]) -> tuple[str, str, bytes]:
        """A hot sample just taken, or, if cold messages were queued before it was, the
        first of those (the sample waits in ``pending`` behind them)."""
        if self.queue.empty():
            return item
        self._cold()
        self.pending.append(item)
        return self.pending.popleft()

    def _cold(self) -> None:
        """Move the queued cold messages into ``pending`` (data) and ``tokens``."""
        while not self.queue.empty():  # only this thread takes from it
            item = self.queue.get_nowait()
            (self.pending if item[0] == "data" else self.tokens).append(item)

    def _drain(self, skip: str | None = None) -> None:
        """Move what the channels not waited on hold into ``pending``, behind the cold
        messages queued before them."""
        self._cold()
        for key, channel in self.hot.items():
            if key == skip:
                continue
            while (sample := channel.try_recv()) is not None:
                payload = sample.payload.to_bytes()
                if payload != self.poke:
                    self.pending.append(("data", key, payload))

    def _wake(self) -> None:
        """Wake the main thread if it is blocked on a hot channel (Zenoh's or the
        watchdog's thread)."""
        key = self.expect
        if key is not None:
            self.session.put(key, self.poke, allowed_destination=zenoh.Locality.SESSION_LOCAL)

    def _watch(self) -> None:
        while not self.closed:
            time.sleep(self.PERIOD)
            if self.expect is not None and time.monotonic() - self.blocked_since >= self.PERIOD:
                try:
                    self._wake()
                except zenoh.ZError:  # the session is closing
                    return


class ThrottledLog:
    """Lines about dropped messages, at most ``burst`` per ``interval`` seconds.

    A flood of rogue messages must not become a flood of log lines (300k messages once
    wrote 148 MB): past the burst, lines are counted, and the next line after the
    interval says how many were left out.
    """

    def __init__(self, emit, interval: float = 5.0, burst: int = 5):
        self.emit, self.interval, self.burst = emit, interval, burst
        self.start, self.count, self.left_out = time.monotonic(), 0, 0

    def __call__(self, text: str) -> None:
        now = time.monotonic()
        if now - self.start >= self.interval:
            self.flush()
            self.start, self.count = now, 0
        if self.count < self.burst:
            self.emit(text)
            self.count += 1
        else:
            self.left_out += 1

    def flush(self) -> None:
        if self.left_out:
            self.emit(f"... and {self.left_out} more dropped message(s) not shown "
                      f"(at most {self.burst} lines per {self.interval:g} s)")
            self.left_out = 0


class Deadline:
    """A point in monotonic time; ``left()`` seconds remain until it passes."""

    def __init__(self, seconds: float):
        self.at = time.monotonic() + seconds

    def left(self) -> float:
        return self.at - time.monotonic()

    def passed(self) -> bool:
        return self.left() <= 0


def close_quietly(session: zenoh.Session) -> None:
    """Close a session; a close that hangs must not keep a process alive at exit."""
    closer = threading.Thread(target=session.close, daemon=True)
    closer.start()
    closer.join(timeout=2.0)
