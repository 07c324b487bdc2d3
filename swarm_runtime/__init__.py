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


def __getattr__(name: str) -> str:
    """``__version__``: written once, in pyproject.toml, and read back from what the installer
    recorded, on first use: importlib.metadata is slow to import, and ``import swarm_runtime``
    (every process of a run) need not pay for it."""
    if name != "__version__":
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("swarm-runtime")
    except PackageNotFoundError:  # a source tree put on sys.path by hand, never installed
        return "0+unknown"
