"""The key expressions of a run, under one prefix ``swarm/<run>``, so that two runs never
hear each other. Who speaks on each key, and with which message: ``protocol.py``.

Pure: strings only; ``transport.py`` subscribes and publishes on them, ``security.py``
grants them.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import FlagError


@dataclass(frozen=True)
class Keys:
    """Every key expression of one run."""

    run: str

    def __post_init__(self):
        if not self.run or any(c in self.run for c in "/*$#?") or self.run != self.run.strip():
            raise FlagError(f"run id {self.run!r} must be a non-empty key chunk "
                             "(no '/', '*', '$', '#', '?' or surrounding spaces)")

    @property
    def prefix(self) -> str:
        return f"swarm/{self.run}"

    def observation(self, i: int) -> str:
        return f"{self.prefix}/world/obs/{i}"

    def neighbour(self, i: int) -> str:
        return f"{self.prefix}/agent/{i}/nbr"

    def control(self, i: int) -> str:
        return f"{self.prefix}/agent/{i}/ctrl"

    @property
    def all_controls(self) -> str:
        return f"{self.prefix}/agent/*/ctrl"

    @property
    def world_control(self) -> str:
        return f"{self.prefix}/world/ctl"

    @property
    def faults(self) -> str:
        return f"{self.prefix}/world/faults"

    @property
    def fault_commands(self) -> str:
        return f"{self.prefix}/control/faults"

    @property
    def world_alive(self) -> str:
        return f"{self.prefix}/alive/world"

    def agent_alive(self, i: int) -> str:
        """Agent i's liveliness tokens, one per session (``agent_token``): Zenoh shows two
        tokens on one key as one, so a token of another session on agent i's key would
        hide agent i's death; on keys of their own, each is seen to go."""
        return f"{self.prefix}/alive/agent/{i}/*"

    def agent_token(self, i: int, session: str) -> str:
        """The liveliness token of agent i declared by the session with id ``session``."""
        return f"{self.prefix}/alive/agent/{i}/{session}"

    @property
    def recorder_alive(self) -> str:
        return f"{self.prefix}/alive/recorder"

    @property
    def recorder_progress(self) -> str:
        return f"{self.prefix}/recorder/progress"

    def recorded(self, ids) -> tuple[str, ...]:
        """Every data key of a run of agents ``ids``, one exact key each (the recorder's
        subscriptions): no wildcard, since access control denies a declaration wider than
        what it grants, and the agents must see the recorder's subscriptions to their keys."""
        per_agent = tuple(key for i in ids for key in (self.observation(i), self.neighbour(i),
                                                       self.control(i)))
        return (self.world_control, self.faults, self.fault_commands) + per_agent

    @property
    def all_agents_alive(self) -> str:
        return f"{self.prefix}/alive/agent/*/*"

    def agent_of_key(self, key: str) -> int | None:
        """The agent id in ``<prefix>/agent/<i>/...`` or ``<prefix>/alive/agent/<i>/<session>``,
        else None."""
        head = self.prefix + "/"
        if not key.startswith(head):
            return None
        parts = key[len(head):].split("/")
        if parts[:1] == ["agent"] and len(parts) >= 2:
            chunk = parts[1]
        elif parts[:2] == ["alive", "agent"] and len(parts) == 4:
            chunk = parts[2]
        else:
            return None
        return int(chunk) if chunk.isdigit() else None
