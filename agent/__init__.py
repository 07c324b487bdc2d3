"""``python -m agent``: one agent process, run from the project's directory (the compose
file's agent services). The process itself is ``swarm_runtime.runtime.agent``."""
