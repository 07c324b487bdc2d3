import sys

from swarm_runtime.runtime.world import main

sys.exit(main())
