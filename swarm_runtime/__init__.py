"""swarm-runtime: multi-agent STL control with k-hop prescribed-performance observers.

Three layers, imports going down only (``docs/architecture.md``):

- ``swarm_runtime.core``: the paper's maths, pure (numpy, networkx, scipy for the design):
  STL, graphs, the design, the laws, one agent's tick, the world's tick, the wire protocol
  and the in-process reference simulator.
- ``swarm_runtime.runtime``: the processes' edges: Zenoh, the agent and world processes,
  the supervisor, secure mode and the run's design file.
- ``swarm_runtime.tools``: the recorder, recordings, their analysis and the live views.

``swarm_runtime.cli`` is the ``swarm`` command over all three; ``swarm_runtime/scenarios``
holds the bundled scenario files (``swarm scenario paper16``).
"""

from importlib.metadata import PackageNotFoundError, version

try:  # written once, in pyproject.toml; read back from what the installer recorded
    __version__ = version("swarm-runtime")
except PackageNotFoundError:  # a source tree put on sys.path by hand, never installed
    __version__ = "0+unknown"
del PackageNotFoundError, version
