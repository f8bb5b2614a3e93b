"""The piece of atomic file writing every writer shares: after a rename into place, fsync the
directory so the new entry survives a crash (temp file, fsync, rename, directory fsync)."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path


def fsync_dir(directory: Path, strict: bool = False) -> None:
    """fsync ``directory``. Where the platform or file system cannot (``strict`` False), the
    data file itself is already fsynced, so this is skipped; ``strict`` raises instead."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        if strict:
            raise
        return
    try:
        if strict:
            os.fsync(fd)
        else:
            with contextlib.suppress(OSError):
                os.fsync(fd)
    finally:
        os.close(fd)
