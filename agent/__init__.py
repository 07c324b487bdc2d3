"""``python -m agent``: the repository's shell over ``swarm agent``, one agent process.
The process itself is ``swarm_runtime.runtime.agent``."""
