"""The files lock: writers of a database's files share it, whoever deletes unreferenced files
holds it alone.

A writer (adding an exemplar, saving labels, recomputing descriptors) writes its files before it
commits the rows that refer to them, and a content-addressed file may already exist and be
reused. Between the two, the files look unreferenced: a repair would quarantine them and a
removal of another exemplar of the same image would delete the image the writer relies on. So
writers hold the lock *shared* from their first file until their commit, and the operations
that delete or move files no committed row refers to (``check --repair``, ``rm``'s clean-up)
hold it *exclusive*: they wait for writers in flight and block new ones while they decide.

On SQLite the lock is ``flock`` on ``gbdb.lock`` in the database folder (every process on the
machine sees it). On PostgreSQL, where writers may run on several machines sharing the folder,
it is a PostgreSQL advisory lock, which every client of the catalog sees whatever the file
system.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from sqlalchemy import text
from sqlalchemy.engine import Engine

from gbdb.errors import DatabaseError
from gbdb.store.database import LOCK_FILE

#: How long an operation waits for the lock before it gives up with a message.
DEFAULT_TIMEOUT = 600.0
#: Polling interval while waiting, seconds.
POLL = 0.02


def advisory_key(name: str) -> int:
    """A signed 64-bit key for PostgreSQL's advisory locks, stable across machines."""
    digest = hashlib.sha256(f"gbdb:{name}".encode()).digest()
    return int.from_bytes(digest[:8], "big", signed=True)


class FilesLock:
    """The files lock of one database folder and catalog.

    Parameters
    ----------
    root : the database folder
    engine : the catalog's engine (PostgreSQL: the advisory lock lives there)
    timeout : seconds to wait before raising DatabaseError
    """

    def __init__(self, root: Path, engine: Engine, timeout: float = DEFAULT_TIMEOUT):
        self.root = Path(root)
        self.engine = engine
        self.timeout = float(timeout)

    @property
    def uses_postgres(self) -> bool:
        return self.engine.dialect.name == "postgresql"

    @contextmanager
    def shared(self) -> Iterator[bool]:
        """Held by a writer from its first file to its commit; many writers at once."""
        with self._held(False, self.timeout) as held:
            yield held

    @contextmanager
    def exclusive(self, timeout: float | None = None) -> Iterator[bool]:
        """Held by whoever deletes or moves unreferenced files, or writes the retrieval index's
        snapshot; nobody else meanwhile.

        Parameters
        ----------
        timeout : seconds to wait (default the lock's); 0 tries once and yields False instead
            of raising when the lock is taken (for work the next caller may do as well)
        """
        with self._held(True, self.timeout if timeout is None else timeout) as held:
            yield held

    @contextmanager
    def _held(self, exclusive: bool, timeout: float) -> Iterator[bool]:
        if self.uses_postgres:
            with self._advisory(exclusive, timeout) as held:
                yield held
        else:
            with self._flock(exclusive, timeout) as held:
                yield held

    def _give_up(self, exclusive: bool) -> DatabaseError:
        what = "alone" if exclusive else "shared"
        return DatabaseError(
            f"{self.root}: waited {self.timeout:g} s for the files lock ({what}); another gbdb "
            "process is adding, repairing or removing exemplars"
        )

    @contextmanager
    def _flock(self, exclusive: bool, timeout: float) -> Iterator[bool]:
        path = self.root / LOCK_FILE
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            mode = (fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH) | fcntl.LOCK_NB
            deadline = time.monotonic() + timeout
            while True:
                try:
                    fcntl.flock(fd, mode)
                    break
                except BlockingIOError:
                    if timeout <= 0:
                        yield False
                        return
                    if time.monotonic() > deadline:
                        raise self._give_up(exclusive) from None
                    time.sleep(POLL)
            try:
                yield True
            finally:
                fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)

    @contextmanager
    def _advisory(self, exclusive: bool, timeout: float) -> Iterator[bool]:
        key = advisory_key("files")
        take = "pg_try_advisory_lock" if exclusive else "pg_try_advisory_lock_shared"
        give = "pg_advisory_unlock" if exclusive else "pg_advisory_unlock_shared"
        # A connection of its own, held for the lock's life: session-level advisory locks
        # belong to the connection that took them, not to any transaction.
        with self.engine.connect() as conn:
            conn = conn.execution_options(isolation_level="AUTOCOMMIT")
            deadline = time.monotonic() + timeout
            while not conn.execute(text(f"SELECT {take}(:k)"), {"k": key}).scalar():
                if timeout <= 0:
                    yield False
                    return
                if time.monotonic() > deadline:
                    raise self._give_up(exclusive)
                time.sleep(POLL)
            try:
                yield True
            finally:
                conn.execute(text(f"SELECT {give}(:k)"), {"k": key})
