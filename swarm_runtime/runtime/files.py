"""Files a run writes whole or not at all.

A process that is killed, or whose disk fills, while it writes verdict.json, result.npz or
a design must not leave a file that looks written: each is written to a temporary file
beside it, flushed to the disk, and renamed over the name (a rename within a directory is
atomic on POSIX). A write that fails removes its temporary file and raises, so the caller
can say which file is missing and why.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO


def write_atomic(path: str | Path, write: Callable[[BinaryIO], object]) -> Path:
    """Call ``write`` on a temporary file beside ``path``, then rename it to ``path``: a
    reader sees the old file (or none) until the new one is whole. Any error (ENOSPC,
    EROFS, EIO ...) removes the temporary file and is raised."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")  # writers never share one
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def oserror_text(exc: OSError) -> str:
    """An OSError as a user reads it: what failed, on which path ('No space left on
    device: verdict.json')."""
    what = exc.strerror or type(exc).__name__
    return f"{what}: {exc.filename}" if exc.filename else what
