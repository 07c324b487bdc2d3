"""The repository's shells over the package's tools, run from the project's directory:
``python -m tools.recorder`` is ``swarm record``. The tools themselves are
``swarm_runtime.tools``."""
