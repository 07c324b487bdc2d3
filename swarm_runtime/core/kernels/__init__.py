"""Compiled kernels of the laws' hot loops: the observer, the funnel bank, the plant and the
world's integrators.

Each kernel is the loop form of a formula that ``laws.py`` and ``dynamics.py`` state and
cite; the reference simulator and every process call the same kernels, so the two stay
bit-equal. They are compiled with numba, and the machine code is cached on disk
(``cache=True``), so a process that starts after the first one loads it instead of
compiling. ``warm()`` compiles all of them once, before a launcher starts its processes.

- ``observer``: the observer's backward-Euler step (eq. (18)) and its box bound.
- ``funnels``: the funnel bank of Theorem 2 (eqs. (31)-(34)) and the exact robustness.
- ``plant``: eq. (3), the disturbance, the inputs, the speed record, the right-hand side.
- ``dopri5``, ``rkc``: the world's integrators, registered in ``INTEGRATORS``, with the
  contract of ``contract``.

Why numba and not more numpy: a tick of the 16-robot case study evaluates about 40 task
instances 40 times and solves 90 observer roots; as numpy, each of those is a few dozen
calls on arrays of tens of entries, and the per-call overhead (1-3 us) was the whole cost.

The cache is keyed by the package's sources. numba checks a cached function against its
own file only: a caller compiled with a callee from another file keeps the callee's old
machine code when that file changes. So every kernel is cached in a directory named by a
hash of every source file of this package, and an edit anywhere recompiles them all.
"""

from __future__ import annotations

import hashlib
import tempfile
from pathlib import Path
from typing import Any

from numba.core import config as _numba_config
from numba.core.registry import CPUDispatcher
from numba.misc.appdirs import AppDirs

PACKAGE = Path(__file__).resolve().parent
numba_config: Any = _numba_config  # its settings are set at run time (mypy sees none)


def source_digest(package: Path = PACKAGE) -> str:
    """SHA-256 of the package's sources: every .py file's name and bytes, by name."""
    digest = hashlib.sha256()
    for path in sorted(package.glob("*.py")):
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


def _writable(directory: Path) -> bool:
    """Whether ``directory`` can be made and written to (numba's own test of a cache)."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=directory).close()
    except OSError:
        return False
    return True


def cache_directory(package: Path = PACKAGE) -> Path:
    """Where the kernels of these sources are cached: ``kernels-<digest>`` under the
    user's NUMBA_CACHE_DIR if set, else under the package's ``__pycache__`` (numba's own
    default), else, when that is not writable (a read-only site-packages, a container
    user), under numba's per-user cache directory."""
    name = f"kernels-{source_digest(package)[:16]}"
    if numba_config.CACHE_DIR:
        return Path(numba_config.CACHE_DIR) / name
    local = package / "__pycache__" / name
    if _writable(local):
        return local
    return Path(AppDirs(appname="numba", appauthor=False).user_cache_dir) / "swarm_runtime" / name


def stale_caches(cache: Path | None = None) -> list[Path]:
    """The caches of other sources beside ``cache`` (this one's by default), where they are
    this package's own: under its ``__pycache__`` or the per-user fallback. Every edit of
    the package leaves one; under a user's NUMBA_CACHE_DIR, which other checkouts may
    share, none is counted stale."""
    cache = CACHE if cache is None else cache
    if numba_config.CACHE_DIR and cache.parent == Path(numba_config.CACHE_DIR):
        return []
    return sorted(p for p in cache.parent.glob("kernels-*") if p.is_dir() and p != cache)


# numba picks a function's cache directory when njit(cache=True) decorates it
# (numba/core/caching.py: _UserProvidedCacheLocator reads numba_config.CACHE_DIR in
# __init__), so the setting is needed while the kernel modules load, and only then.
CACHE = cache_directory()
_user_setting = numba_config.CACHE_DIR
numba_config.CACHE_DIR = str(CACHE)
try:
    from . import contract, dopri5, funnels, observer, plant, rkc  # noqa: E402
finally:
    numba_config.CACHE_DIR = _user_setting

# The world's integrators, by the scenario's name for them (``Scenario.integrator``): one
# contract (``contract``), after scipy's solve_ivp METHODS.
INTEGRATORS = {"dopri5": dopri5.advance_dopri5, "rkc": rkc.advance_rkc}

MODULES = (observer, funnels, plant, dopri5, rkc)


def dispatchers() -> dict[str, CPUDispatcher]:
    """Every compiled kernel, by ``module.name``."""
    return {f"{m.__name__.rsplit('.', 1)[1]}.{name}": f for m in MODULES
            for name, f in vars(m).items()
            if isinstance(f, CPUDispatcher) and f.py_func.__module__ == m.__name__}


from .warmup import warm  # noqa: E402

__all__ = ["CACHE", "INTEGRATORS", "contract", "dispatchers", "dopri5",
           "funnels", "observer", "plant", "rkc", "source_digest", "stale_caches", "warm"]
