"""Secure mode: who may say and hear what, written as Zenoh access-control rules.

Pure: plain data in, the JSON of a Zenoh configuration out (``transport.py`` loads it).

In the paper agent i uses only its own measurements and what its direct neighbours N_i
tell it. The communication graph of the scenario therefore decides every permission. A
process is known by the common name of its certificate (``certs.py``):

    identity    puts on                          subscribes to
    agent-i     agent/i/nbr, agent/i/ctrl        world/obs/i, world/ctl, agent/j/nbr (j in N_i)
    world       world/obs/*, world/ctl,          agent/*/ctrl, control/faults,
                world/faults                     recorder/progress
    recorder    recorder/progress                every data key of the run, one narrow key each
    operator    control/faults                   world/faults, world/ctl, recorder/progress
    router      relays; puts and hears nothing itself

plus the liveliness tokens of the start barrier (``alive/world``, ``alive/agent/i``,
``alive/recorder``; the operator watches them all, for ``swarm status``). Anything not
granted is denied (``default_permission: deny``), so a certificate of an unknown name, or
of a name the graph does not know, can do nothing.

Where the rules are enforced. Every link in secure mode ends at a router (the world in the
embedded default, ``swarm router`` across machines): the router is the hub and each other
process a spoke. The hub knows, per link, the certificate on the far end, and applies that
identity's grant in both directions: ingress (what the identity may put, subscribe to and
declare) and egress (what may be forwarded to it). A spoke's only link is to the hub; it
applies its own grant mirrored: it sends only what it may put and accepts only what it may
hear. So a spoke with a stolen or mis-set configuration still cannot get anything through
the hub that its certificate is not granted.

A measured property of Zenoh's rules shapes the subscriptions: a subscription whose key
expression is wider than what the rules allow (``swarm/<run>/**`` where only parts of it
are granted) is itself denied. And in a secure run whose world subscribed to
``agent/*/ctrl``, no agent's input reached the world: tick 0 timed out. With one exact
subscription per agent every input arrives. Every process therefore declares exact
subscriptions, one per key (the world and the recorder included), so that every
declaration on every link lies inside the grants, and the rules grant exactly those.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .certs import agent_name, identity_files
from ..core.errors import FlagError
from ..core.wire.protocol import Keys

HUBS = ("world", "router")  # the identities a spoke may find at the other end of its link
LIVELINESS_WATCH = ("declare_liveliness_subscriber", "liveliness_query")


@dataclass(frozen=True)
class Grant:
    """What one identity may do, as key expressions of its run."""

    publish: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ()
    tokens: tuple[str, ...] = ()   # liveliness tokens it declares
    watch: tuple[str, ...] = ()    # liveliness it watches


def grants(neighbours: dict[int, tuple[int, ...]], keys: Keys) -> dict[str, Grant]:
    """Every identity's grant, from the communication graph (agent -> its neighbours N_i)."""
    ids = sorted(neighbours)
    out = {
        "world": Grant(publish=(*(keys.observation(i) for i in ids), keys.world_control,
                                keys.faults),
                       subscribe=(*(keys.control(i) for i in ids), keys.fault_commands,
                                  keys.recorder_progress),
                       tokens=(keys.world_alive,),
                       watch=(keys.all_agents_alive, keys.recorder_alive)),
        "recorder": Grant(publish=(keys.recorder_progress,), subscribe=keys.recorded(ids),
                          tokens=(keys.recorder_alive,), watch=(keys.world_alive,)),
        # swarm fault, and swarm status: who is alive and how far the run has been
        # recorded, but no agent's state.
        "operator": Grant(publish=(keys.fault_commands,),
                          subscribe=(keys.faults, keys.world_control, keys.recorder_progress),
                          watch=(keys.world_alive, keys.all_agents_alive, keys.recorder_alive)),
        "router": Grant(),
    }
    for i, n_i in neighbours.items():
        out[agent_name(i)] = Grant(
            publish=(keys.neighbour(i), keys.control(i)),
            subscribe=(keys.observation(i), keys.world_control,
                       *(keys.neighbour(j) for j in sorted(n_i))),
            tokens=(keys.agent_alive(i),), watch=(keys.world_alive,))
    return out


def run_grants(s, keys: Keys) -> dict[str, Grant]:
    """``grants`` for a loaded scenario: its communication graph decides."""
    comm = s.comm_graph()
    return grants({i: tuple(sorted(comm.neighbors(i))) for i in s.agent_ids}, keys)


# What a link to an identity carries, as seen by the hub: (rule, flow, messages, grant
# field). A spoke applies the same table to its own grant with the flows swapped: what the
# hub lets in from it is what it sends out, and the other way round.
LINK_RULES = (
    ("puts", "ingress", ("put",), "publish"),
    ("subscribes", "ingress", ("declare_subscriber",), "subscribe"),
    ("hears", "egress", ("put",), "subscribe"),
    ("is heard", "egress", ("declare_subscriber",), "publish"),
    ("declares", "ingress", ("liveliness_token",), "tokens"),
    ("watches", "ingress", LIVELINESS_WATCH, "watch"),
    ("sees", "egress", ("liveliness_token",), "watch"),
)
SWAPPED = {"ingress": "egress", "egress": "ingress"}


def link_rules(name: str, g: Grant, hub: bool) -> list[dict]:
    """The rules of a link to (``hub``) or from (spoke) the identity ``name``."""
    return [{"id": f"{name} {what}", "permission": "allow",
             "flows": [flow if hub else SWAPPED[flow]], "messages": list(messages),
             "key_exprs": list(getattr(g, field))}
            for what, flow, messages, field in LINK_RULES if getattr(g, field)]


def access_control(identity: str, hub: bool, all_grants: dict[str, Grant]) -> dict:
    """The ``access_control`` section of one process's configuration.

    ``hub``: the process is a router, and every other identity may be at the far end of
    one of its links; otherwise it is a spoke whose one link leads to a hub.
    """
    if identity not in all_grants:
        raise FlagError(f"identity {identity!r} has no grant in this run "
                         f"(known: {', '.join(sorted(all_grants))})")
    rules, subjects, policies = [], [], []
    if hub:
        far_ends = {name: ([name], link_rules(name, g, hub=True))
                    for name, g in all_grants.items() if name != identity}
    else:
        far_ends = {"hub": (list(HUBS), link_rules(identity, all_grants[identity], hub=False))}
    for subject, (names, subject_rules) in far_ends.items():
        if not subject_rules:
            continue
        subjects.append({"id": f"cn {subject}", "cert_common_names": names})
        rules += subject_rules
        policies.append({"id": f"for {subject}", "subjects": [f"cn {subject}"],
                         "rules": [r["id"] for r in subject_rules]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def tls(cert_dir: str | Path, identity: str) -> dict:
    """The ``transport/link/tls`` section: this identity's certificate, mutual TLS, one CA."""
    ca, cert, key = (str(p.resolve()) for p in identity_files(cert_dir, identity))
    return {"root_ca_certificate": ca, "enable_mtls": True, "verify_name_on_connect": True,
            "listen_certificate": cert, "listen_private_key": key,
            "connect_certificate": cert, "connect_private_key": key}


def session_settings(cert_dir: str | Path, identity: str, hub: bool,
                     all_grants: dict[str, Grant]) -> dict[str, object]:
    """Every configuration entry secure mode sets, as Zenoh config path -> JSON value."""
    return {"transport/link/protocols": ["tls"],
            "transport/link/tls": tls(cert_dir, identity),
            "access_control": access_control(identity, hub, all_grants)}


def run_settings(cert_dir: str | Path, identity: str, hub: bool, run: str,
                 s=None) -> dict[str, object]:
    """``session_settings`` for one process of run ``run``; the grants come from the
    scenario ``s``, or need no graph (``s=None``: the operator)."""
    keys = Keys(run)
    return session_settings(cert_dir, identity, hub,
                            run_grants(s, keys) if s is not None else grants({}, keys))


def require_tls(endpoint: str) -> str:
    """A secure run's endpoint: tls/HOST:PORT, or a FlagError naming the endpoint."""
    if not endpoint.startswith("tls/"):
        raise FlagError(f"endpoint {endpoint!r}: a secure run speaks only TLS; "
                         f"use tls/{endpoint.partition('/')[2] or 'HOST:PORT'}")
    return endpoint
