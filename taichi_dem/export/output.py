"""Staged output: all files of one export appear together, complete, or not at all.

Every output file (and the VTU data folder) is first written under a temporary name beside its
final path (same directory, so the final rename is atomic, as in
:func:`taichi_dem.storage.durable.atomic_write`); only when the whole export has succeeded are
they moved into place, folders first, with the permissions of a newly created file (the
temporary names are created private). On any error the temporary files are removed and the
previous outputs, if any, stay as they were.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path

from taichi_dem.storage.durable import temp_path

__all__ = ["Staging"]


class Staging:
    """Context manager collecting staged outputs; see the module docstring.

    ``file(final)`` returns a temporary path to fill in place of ``final``; ``folder(final)``
    returns a temporary directory that replaces the directory ``final`` as a whole."""

    def __init__(self) -> None:
        self._files: list[tuple[Path, Path]] = []
        self._folders: list[tuple[Path, Path]] = []

    def __enter__(self) -> Staging:
        return self

    def file(self, final: str | os.PathLike) -> Path:
        final = Path(final)
        tmp = temp_path(final, "export")
        self._files.append((tmp, final))
        return tmp

    def folder(self, final: str | os.PathLike) -> Path:
        final = Path(final)
        tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".export.tmp", dir=final.parent))
        self._folders.append((tmp, final))
        return tmp

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self._discard()
            return
        umask = os.umask(0)
        os.umask(umask)
        try:
            for tmp, final in self._folders:
                os.chmod(tmp, 0o777 & ~umask)
                old = None
                if final.exists():
                    old = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".old.tmp",
                                                dir=final.parent))
                    os.replace(final, old / final.name)
                os.replace(tmp, final)
                if old is not None:
                    shutil.rmtree(old)
            for tmp, final in self._files:
                os.chmod(tmp, 0o666 & ~umask)
                os.replace(tmp, final)
        except BaseException:
            self._discard()
            raise

    def _discard(self) -> None:
        for tmp, _ in self._files:
            with contextlib.suppress(OSError):
                tmp.unlink()
        for tmp, _ in self._folders:
            shutil.rmtree(tmp, ignore_errors=True)
