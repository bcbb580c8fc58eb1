"""Durable file writes: the one temp-file + ``os.replace`` helper and fsync.

A file written through :func:`atomic_write` is, at its final path, either the old version or the
complete new one: it is built in a temporary file of the same directory (same file system, so
the rename is atomic) and moved into place; on any error the temporary file is removed.
"""

from __future__ import annotations

import contextlib
import os
import secrets
from pathlib import Path
from typing import Callable

__all__ = ["fsync_path", "temp_path", "atomic_write", "atomic_write_bytes"]


def fsync_path(path: str | os.PathLike) -> None:
    """fsync a file or a directory (a directory: so a rename in it survives a crash); errors
    (e.g. a file system without fsync) are ignored."""
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def temp_path(path: str | os.PathLike, tag: str = "tmp") -> Path:
    """A new empty temporary file ``.NAME.XXXX.TAG.tmp`` beside ``path`` (same directory),
    created with mode 0666 less the umask, so the file that replaces ``path`` has the
    permissions of any other file the user creates (``mkstemp`` would make it 0600)."""
    path = Path(path)
    for _ in range(100):
        tmp = path.parent / f".{path.name}.{secrets.token_hex(4)}.{tag}.tmp"
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
            return tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"cannot create a temporary file beside {path}")


def atomic_write(path: str | os.PathLike, write: Callable[[Path], object], *, fsync: bool = False,
                 suffix: str = "") -> Path:
    """Create ``path`` atomically: ``write(tmp)`` fills a temporary file beside it, which then
    replaces ``path``. ``suffix`` is appended to the temporary name for writers that pick the
    format from the extension (matplotlib, imageio). Creates the parent directory."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(path, "tmp")
    if suffix:
        tmp_s = tmp.with_name(tmp.name + suffix)
        os.replace(tmp, tmp_s)
        tmp = tmp_s
    try:
        write(tmp)
        if fsync:
            fsync_path(tmp)
        os.replace(tmp, path)
        if fsync:
            fsync_path(path.parent)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return path


def atomic_write_bytes(path: str | os.PathLike, data: bytes, *, fsync: bool = False) -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_write`)."""
    return atomic_write(path, lambda tmp: tmp.write_bytes(data), fsync=fsync)
