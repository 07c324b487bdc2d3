"""Files a run writes whole or not at all.

A process that is killed, or whose disk fills, while it writes verdict.json, result.npz or
a design must not leave a file that looks written: each is written to a temporary file
beside it, flushed to the disk, and renamed over the name (a rename within a directory is
atomic on POSIX). A write that fails removes its temporary file and raises, so the caller
can say which file is missing and why.
"""

from __future__ import annotations

import errno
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


def free_bytes(directory: str | Path) -> int:
    """The bytes an unprivileged writer may still put in ``directory``'s filesystem (that of
    its nearest ancestor that exists, when it is still to be made)."""
    there = Path(directory)
    while not there.exists() and there != there.parent:
        there = there.parent
    st = os.statvfs(there)
    return st.f_bavail * st.f_frsize


def writable_directory(path: str | Path, flag: str, create: bool = True) -> Path:
    """``path`` as a directory this process can write (made if missing and ``create``), or
    a SwarmError that names the path, ``flag`` (the option that gave it) and why not: a
    file there, a read-only filesystem, no permission. It writes a probe file (in the
    nearest directory that exists, when ``path`` is not made), which also catches a
    read-only filesystem that permissions alone do not show (root may write anywhere)."""
    from ..core.errors import SwarmError
    path = Path(path)
    there = path
    while not create and not there.exists() and there != there.parent:
        there = there.parent
    if there.exists() and not there.is_dir():
        raise SwarmError(f"{flag} {path}: {'' if there == path else f'{there} '}is a file, "
                         "not a directory")
    try:
        if create:
            path.mkdir(parents=True, exist_ok=True)
        probe = there / f".probe.{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise SwarmError(f"{flag} {path}: cannot write there "
                         f"({exc.strerror or type(exc).__name__})") from None
    return path


RESERVED_SUFFIX = ".reserved"  # a Reservation's file: "." + the name it is for + this


def release_leftovers(directory: str | Path) -> None:
    """Remove the reservations that processes killed before their end left in
    ``directory``."""
    for path in Path(directory).glob(f".*{RESERVED_SUFFIX}"):
        path.unlink(missing_ok=True)


class Reservation:
    """Disk space set aside now for a file written later: a full disk (a recording that
    filled it) must not cost the run its verdict. The space is a file of ``size`` bytes
    (allocated, not sparse); ``release`` removes it just before the real write."""

    def __init__(self, path: str | Path, size: int):
        self.path = Path(path)
        fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            try:
                os.posix_fallocate(fd, 0, max(size, 1))
            except OSError as exc:  # a filesystem without it: the space written, as zeros
                if exc.errno not in (errno.EOPNOTSUPP, errno.EINVAL):
                    raise
                for start in range(0, size, 1 << 20):
                    os.write(fd, bytes(min(1 << 20, size - start)))
                os.fsync(fd)
        except OSError:
            os.close(fd)
            self.path.unlink(missing_ok=True)
            raise
        os.close(fd)

    def release(self) -> None:
        self.path.unlink(missing_ok=True)


class _Tolerant:
    """A text stream whose writes and flushes never raise OSError: a process whose log sits
    on a full disk goes on (and says what it can once space is back) instead of dying of
    its own progress line."""

    def __init__(self, stream):
        self._stream = stream

    def write(self, text: str) -> int:
        try:
            return self._stream.write(text)
        except OSError:
            return len(text)

    def flush(self) -> None:
        try:
            self._stream.flush()
        except OSError:
            pass

    def __getattr__(self, name: str):
        return getattr(self._stream, name)


def tolerate_full_disk() -> None:
    """Make this process's stdout and stderr (its log, in a run) _Tolerant."""
    import sys
    for name in ("stdout", "stderr"):
        stream = getattr(sys, name)
        if stream is not None and not isinstance(stream, _Tolerant):
            setattr(sys, name, _Tolerant(stream))
