"""``python -m world``: the world process, run from the project's directory (the compose
file's world service). The process itself is ``swarm_runtime.runtime.world``."""
