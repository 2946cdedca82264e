"""Atomic file replacement: a fresh temporary file next to the target,
written whole and fsynced, then renamed over it (``os.replace``).  A reader
(or a program restarted after a SIGKILL at any moment) sees the old file or
the new one, never a mix or a truncated one.  The directory is fsynced too,
so that the rename itself survives a power loss.

Used by signing's timestamp store (:mod:`uuv_core.signing`) and the
autopilot's persistent state (:mod:`autopilot.storage`).
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path


def atomic_write(path: str | Path, data: bytes, mode: int = 0o600) -> None:
    """Replace ``path`` by ``data`` atomically (OSError if it cannot be done;
    the old file is then unchanged and no temporary is left behind)."""
    path = Path(path)
    # a fresh temporary (O_EXCL, never a planted symlink) next to the file
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        try:
            os.fchmod(fd, mode)
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    _fsync_directory(path.parent)


def _fsync_directory(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return  # not every platform opens a directory
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


__all__ = ["atomic_write"]
