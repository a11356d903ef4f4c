"""Files derived from a library that can always be made again: kept beside the catalog so that a
costly result (the person detector learnt from the exemplars) is made once, not per process.

A derived file is named by a key that its maker computes from everything it was made from, so a
file is never stale: a change of its inputs is a new key. Files are written whole under a
temporary name and renamed into place (two processes making the same key write the same bytes),
read without locks, and the least recently used ones are deleted once a kind holds more than a
few of them and more than a few megabytes. Nothing
in the catalog refers to them, ``gbdb check`` leaves them alone, and deleting the folder costs
only the time to make them again.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from gbdb.fileio import write_atomic

DERIVED_DIR = "derived"
#: Files of a kind always kept, the most recently used first ...
KEEP_PER_KIND = 8
#: ... and beyond them, older ones (by last use) while the kind's files come to no more than
#: this: an evaluation learns a person detector (33 kB) per query sequence, 17 on tud-arms alone,
#: and should find them all again the next time.
KEEP_BYTES_PER_KIND = 32 * 2**20
_NAME = re.compile(r"^[a-z0-9-]{1,64}$")


class DerivedFiles:
    """The derived files of one database folder.

    Parameters
    ----------
    root : the database's folder
    """

    def __init__(self, root: Path):
        self.folder = Path(root) / DERIVED_DIR

    def _path(self, kind: str, key: str) -> Path:
        if not (_NAME.match(kind) and _NAME.match(key)):
            raise ValueError(f"derived file names are short lowercase words: {kind!r}, {key!r}")
        return self.folder / kind / f"{key}.bin"

    def read(self, kind: str, key: str) -> bytes | None:
        """The bytes stored under ``kind`` and ``key``, or None if there are none (or they
        cannot be read); a read counts as a use."""
        path = self._path(kind, key)
        try:
            data = path.read_bytes()
            os.utime(path)
        except OSError:
            return None
        return data

    def write(self, kind: str, key: str, data: bytes) -> None:
        """Store bytes under ``kind`` and ``key``, then drop the least recently used files of
        that kind beyond the ``KEEP_PER_KIND`` newest once the kind's files exceed
        ``KEEP_BYTES_PER_KIND``. A folder that cannot be written is no error: the result is only
        made again next time."""
        path = self._path(kind, key)
        try:
            write_atomic(path, data)
            held = []
            for p in path.parent.glob("*.bin"):
                st = p.stat()
                held.append((st.st_mtime, st.st_size, p))
            held.sort(key=lambda h: h[0], reverse=True)
            total = 0
            for rank, (_, size, old) in enumerate(held):
                total += size
                if rank >= KEEP_PER_KIND and total > KEEP_BYTES_PER_KIND:
                    old.unlink(missing_ok=True)
        except OSError:
            return
