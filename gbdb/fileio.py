"""Durable file writes: a file appears whole under its name or not at all.

A reader (or a process killed mid-write) never sees half a file: bytes go to a temporary name in
the same folder, are flushed to disk, and the rename into place is the moment the file exists.
"""

from __future__ import annotations

import hashlib
import os
import uuid
from pathlib import Path


def sha256_hex(data: bytes) -> str:
    """The SHA-256 of ``data`` as 64 hexadecimal characters (content addresses, duplicates)."""
    return hashlib.sha256(data).hexdigest()


def fsync_dir(folder: Path) -> None:
    """Make a rename in ``folder`` durable; a no-op where the platform cannot open folders."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_atomic(path: Path, data: bytes) -> None:
    """Write bytes under a temporary name in the same folder, fsync, then rename into place.

    Parameters
    ----------
    path : the final name; its folder is created when missing
    data : the whole content

    Raises
    ------
    OSError
        As the operating system reports it; no partial file is left under ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)
