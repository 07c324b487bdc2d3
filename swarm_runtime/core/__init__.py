"""The core: the paper's maths, the wire protocol (bytes in, bytes out), the fault schedule
and the reference simulator. It imports no transport, no process or signal control, no OS
module, no viewer and nothing above it (``tests/core/test_architecture.py``)."""
