"""``python -m world``, from the project's directory: ``swarm world``, the world process
(``swarm_runtime.runtime.world``); the same main, the same flags."""
import sys

from swarm_runtime.runtime.world import main

sys.exit(main())
