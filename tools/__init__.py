"""Entry points of the tools, run from the project's directory: ``python -m tools.recorder``
(the compose file's recorder service). The tools themselves are ``swarm_runtime.tools``."""
