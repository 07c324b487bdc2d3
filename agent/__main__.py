import sys

from swarm_runtime.runtime.agent import main

sys.exit(main())
