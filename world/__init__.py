"""The world process: the physics of the swarm, in lockstep with the agents."""
