"""``python -m world``: the repository's shell over ``swarm world``, the world process.
The process itself is ``swarm_runtime.runtime.world``."""
