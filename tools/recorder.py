"""``python -m tools.recorder``, from the project's directory: ``swarm record``, the
recorder process (``swarm_runtime.tools.recorder``); the same main, the same flags."""
import sys

from swarm_runtime.tools.recorder import main

if __name__ == "__main__":
    sys.exit(main())
