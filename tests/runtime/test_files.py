"""Results written whole or not at all, and a full or read-only disk named, not a
traceback: files.write_atomic and the world's results on a 64 KiB tmpfs."""

from __future__ import annotations

import errno
import os

import pytest

from swarm_runtime.core import sim
from swarm_runtime.runtime.files import oserror_text, write_atomic

from helpers import remount_read_only, tmpfs  # noqa: E402 - tests/ is on sys.path


@pytest.fixture
def small_disk(tmp_path):
    """A 64 KiB tmpfs: the full disk of a real run, without filling this one."""
    with tmpfs(tmp_path / "disk", "64k") as where:
        yield where


def test_a_write_that_fills_the_disk_leaves_the_old_file_and_no_temporary(small_disk):
    path = small_disk / "verdict.json"
    write_atomic(path, lambda f: f.write(b"old"))
    with pytest.raises(OSError) as raised:
        write_atomic(path, lambda f: f.write(os.urandom(200_000)))
    assert raised.value.errno == errno.ENOSPC
    assert path.read_bytes() == b"old"
    assert sorted(p.name for p in small_disk.iterdir()) == ["verdict.json"]
    assert oserror_text(raised.value).startswith("No space left on device")


def test_a_read_only_disk_is_named(small_disk):
    remount_read_only(small_disk)
    with pytest.raises(OSError) as raised:
        write_atomic(small_disk / "verdict.json", lambda f: f.write(b"{}"))
    assert raised.value.errno == errno.EROFS
    assert oserror_text(raised.value) == \
        f"Read-only file system: {small_disk / '.verdict.json.' }{os.getpid()}.tmp"


@pytest.mark.parametrize("disk", ["full", "read-only"])
def test_the_world_says_which_result_it_could_not_write(paper, small_disk, disk):
    """The case study's results over 0.5 s are over 64 KiB of arrays: on 64 KiB the
    verdict fits and result.npz does not; read-only, neither is written. Either way the
    world names the directory and the error and says what was kept, and leaves no file
    that looks whole."""
    from swarm_runtime.runtime.results import write_results
    _, d = paper
    result = sim.run_lockstep(d, horizon=0.5)
    arrays = (result.X, result.X_hat, result.xi, result.U, result.rho_hat, result.e_task)
    assert sum(a.nbytes for a in arrays) > 64 * 1024  # the test's premise
    verdict = sim.verdict(result, d)
    if disk == "read-only":
        remount_read_only(small_disk)
    lines: list[str] = []
    assert not write_results(small_disk, verdict, result, lines.append)
    (said,) = lines
    names = sorted(p.name for p in small_disk.iterdir())
    if disk == "full":
        assert "No space left on device" in said and "verdict.json was written" in said
        assert names == ["verdict.json"]
        assert (small_disk / "verdict.json").read_text().startswith("{")
    else:
        assert "Read-only file system" in said and "neither verdict.json nor result.npz" in said
        assert names == []
    assert str(small_disk) in said and "Traceback" not in said


def test_a_reservation_takes_its_space_until_it_is_released(small_disk):
    from swarm_runtime.runtime.files import Reservation, free_bytes
    before = free_bytes(small_disk)
    kept = Reservation(small_disk / ".results.reserved", 32 * 1024)
    assert before - free_bytes(small_disk) >= 32 * 1024
    with pytest.raises(OSError) as raised:  # what is kept is not there to fill
        write_atomic(small_disk / "recording.mcap", lambda f: f.write(os.urandom(48 * 1024)))
    assert raised.value.errno == errno.ENOSPC
    kept.release()
    write_atomic(small_disk / "verdict.json", lambda f: f.write(os.urandom(32 * 1024)))
    with pytest.raises(OSError):  # more than the disk holds: nothing left behind
        Reservation(small_disk / ".big.reserved", 1 << 20)
    assert sorted(p.name for p in small_disk.iterdir()) == ["verdict.json"]
