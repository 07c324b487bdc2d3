"""swarm-runtime: multi-agent STL control with k-hop prescribed-performance observers.

The maths lives here, pure (numpy, networkx, scipy): ``stl``, ``graph``, ``design``,
``laws``, ``dynamics``, ``node`` (one agent's tick), ``world`` (the physics of a tick)
and ``sim`` (the in-process reference simulator). Processes, networking and files
live in ``agent/``, ``world/`` and ``tools/``.
"""

__version__ = "0.1.0"
