"""When the ``swarm`` command started: the ``cli`` package imports this module before
anything else, so the start-up that ``swarm up`` prints (from the command to tick 0)
counts every import after it."""

import time

STARTED_UNIX = time.time()
