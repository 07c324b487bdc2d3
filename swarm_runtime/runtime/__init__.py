"""The runtime: Zenoh sessions and the inbox (``transport``), the agent and world processes
(``agent``, ``world``), the supervisor (``launcher``, ``forking``), secure mode
(``security``, ``certs``) and the design file handed to every process (``design_file``)."""
