"""``python -m swarm_runtime.cli``: the ``swarm`` command without its script."""
import sys

from swarm_runtime.cli import main

sys.exit(main())
