"""Opening run files with h5py: SWMR write, and reads that work on a closed file, a live SWMR
file and a killed writer's file (HDF5 status flags left set)."""

from __future__ import annotations

import os
import time
from pathlib import Path

import h5py

from taichi_dem.storage.schema import RunFileError


class Handle:
    """Base of the reader and writer: a context manager whose exit calls ``close()``."""

    _f: h5py.File | None = None

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


def fapl() -> h5py.h5p.PropFAID:
    """File-access properties: low bound v110 (SWMR-capable, readable by HDF5 >= 1.10 tools)."""
    p = h5py.h5p.create(h5py.h5p.FILE_ACCESS)
    p.set_libver_bounds(h5py.h5f.LIBVER_V110, h5py.h5f.LIBVER_LATEST)
    return p


def is_flags_error(exc: OSError) -> bool:
    """Whether HDF5 refused an open because a live or killed writer left its status flags."""
    msg = str(exc)
    return "already open for" in msg or "h5clear" in msg or "consistency flags" in msg


def open_swmr_write(path: Path, wait_s: float = 5.0) -> h5py.File:
    """Open an existing file directly in SWMR-write mode (never in plain write mode)."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            fid = h5py.h5f.open(os.fsencode(path), h5py.h5f.ACC_RDWR | h5py.h5f.ACC_SWMR_WRITE, fapl())
            return h5py.File(fid)
        except OSError as exc:
            # "unable to lock file": another process (an HDF5 tool, a locking reader) has it open
            if "lock" not in str(exc) or time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def open_read(path: Path) -> h5py.File:
    """Read-only open of a run file in any state (closed, live SWMR writer, killed writer)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"run file {path} does not exist")
    if path.is_dir():
        raise RunFileError(f"run file {path} is a directory")
    # probe with a plain read open first: a SWMR read open skips HDF5's truncation check
    try:
        h5py.File(path, "r", locking=False).close()
    except OSError as exc:
        if not is_flags_error(exc):  # flags set = a live or killed SWMR writer: read via SWMR
            raise RunFileError(f"cannot read run file {path}: not a readable HDF5 file "
                               f"(corrupt or truncated?): {exc}") from None
    last = ""
    for _ in range(20):
        try:
            return h5py.File(path, "r", swmr=True, locking=False)
        except OSError as exc:
            last = str(exc)
        time.sleep(0.05)  # e.g. a non-SWMR writer holds it: retry briefly, then give up
    raise RunFileError(f"cannot read run file {path}: {last}")
