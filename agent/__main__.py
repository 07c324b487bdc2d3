"""``python -m agent``, from the project's directory: ``swarm agent``, one agent process
(``swarm_runtime.runtime.agent``); the same main, the same flags."""
import sys

from swarm_runtime.runtime.agent import main

sys.exit(main())
