"""Liveness lock of a run file's writer (Linux OFD locks).

A writer holds an open-file-description write lock on its run file, independent of the flock()
locks HDF5 itself uses; the kernel releases it when the writer dies, even by kill -9. So a file
whose lock can be taken has no live writer, and resume or overwrite may proceed.
"""

from __future__ import annotations

import contextlib
import errno
import os
import struct
import time
from pathlib import Path

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None

from taichi_dem.storage.schema import RunFileError


def ofd_lock(fd: int) -> bool:
    """Try to take a non-blocking whole-file write lock on ``fd``; False if another holds one."""
    cmd = getattr(fcntl, "F_OFD_SETLK", None) if fcntl is not None else None
    if cmd is None:  # no OFD locks on this platform: no live-writer detection
        return True
    arg = struct.pack("@hhqqi4x", fcntl.F_WRLCK, os.SEEK_SET, 0, 0, 0)
    try:
        fcntl.fcntl(fd, cmd, arg)
        return True
    except OSError as exc:
        if exc.errno in (errno.EAGAIN, errno.EACCES):
            return False
        return True  # locking unsupported here (some network file systems): do not block


def take_writer_lock(path: Path) -> int:
    """Open ``path`` and lock it; returns the fd (close it to release). RunFileError if a live
    process holds the lock."""
    fd = os.open(path, os.O_RDWR)
    if not ofd_lock(fd):
        os.close(fd)
        raise RunFileError(f"run file {path} is being written by another live process "
                           f"(stop it before resuming or overwriting this run)")
    return fd


def check_not_live(path: Path) -> None:
    """RunFileError if a live writer holds ``path`` (a missing file is fine)."""
    with contextlib.suppress(FileNotFoundError, PermissionError, IsADirectoryError):
        os.close(take_writer_lock(path))


def remove_stale_temps(path: Path) -> None:
    """Delete temporary files left by a writer killed while creating or recovering ``path``."""
    for tmp in path.parent.glob(f".{path.name}.*.tmp"):
        try:
            fd = os.open(tmp, os.O_RDWR)
        except OSError:
            continue
        try:
            # locked = a live writer is about to move it into place; a tmp with no lock that is
            # seconds old is being built right now: leave both alone
            if ofd_lock(fd) and time.time() - tmp.stat().st_mtime > 60:
                tmp.unlink()
        except OSError:
            pass
        finally:
            os.close(fd)
