"""The agent process: one robot's observer and controller, on the network."""
