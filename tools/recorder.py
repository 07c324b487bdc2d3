"""``python -m tools.recorder``: the recorder process (``swarm_runtime.tools.recorder``)."""
import sys

from swarm_runtime.tools.recorder import main

if __name__ == "__main__":
    sys.exit(main())
