"""The repository's shells over the package's tools, run from the project's directory:
``python -m tools.recorder`` is ``swarm record``. The tools themselves are
``swarm_runtime.tools``. ``python -m tools.snapshot``, for the project's own work: whether a
change left the designs and runs as they were, to the bit."""
