"""How every kernel is compiled: numba's nopython mode, cached on disk, without the GIL.

The cache's directory is set by the package (``kernels/__init__.py``) while the kernel
modules load: numba picks it when this decorator is applied.
"""

from __future__ import annotations

from typing import Any

from numba import njit

# Every kernel releases the GIL while it runs (nogil): a process's other threads (the
# world's heartbeat, zenoh's callbacks into Python) keep running through a long step, as
# the stiff ticks of a run whose funnels broke take up to a second of CPU each.
compiled: Any = njit(cache=True, nogil=True)
