"""The partial results of a batch: each finished query appended to ``OUT.partial.jsonl`` as it
finishes, so an interrupted batch (ctrl-c, the client killed, the machine gone) resumes where it
stopped; the results file itself is written whole at the end (:func:`gbdb.fileio.write_atomic`).

The first line names the batch (a hash of its queries and settings), each further line is one
query's record (:mod:`gbdb.batch.records`). A line cut short by a kill is ignored, and a partial
file of another batch is refused rather than mixed in.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from gbdb.errors import GbdbError, InputError
from gbdb.fileio import write_atomic


def partial_path(results: Path) -> Path:
    """``OUT.partial.jsonl`` beside the results file ``OUT``."""
    results = Path(results)
    return results.with_name(results.name + ".partial.jsonl")


def batch_key(*parts) -> str:
    """A name for a batch: the hash of what decides its results (queries, settings, seed)."""
    text = json.dumps([repr(p) for p in parts])
    return hashlib.sha256(text.encode()).hexdigest()[:32]


class PartialResults:
    """The partial file of one batch, open for appending.

    Parameters
    ----------
    results : the results file the batch writes at the end
    key : :func:`batch_key` of the batch
    resume : keep the records a previous run of the same batch left (else start afresh)

    Raises
    ------
    InputError
        ``resume`` and the partial file belongs to another batch.
    GbdbError
        The partial file cannot be written.
    """

    def __init__(self, results: Path, key: str, resume: bool = False):
        self.path = partial_path(results)
        self.key = key
        self.done: dict[int, dict] = self._read() if resume else {}
        try:
            if resume and self.path.exists():
                self._fh = open(self.path, "a", encoding="utf-8")
                self._drop_torn_tail()
            else:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self._fh = open(self.path, "w", encoding="utf-8")
                self._write_line({"batch": key})
        except OSError as exc:
            raise GbdbError(f"{self.path}: cannot write ({exc.strerror})") from None

    def _read(self) -> dict[int, dict]:
        if not self.path.exists():
            return {}
        records: dict[int, dict] = {}
        with open(self.path, encoding="utf-8") as fh:
            lines = fh.read().split("\n")
        try:
            head = json.loads(lines[0])
        except ValueError:
            head = None
        if not isinstance(head, dict) or head.get("batch") != self.key:
            raise InputError(
                f"{self.path} is of another batch (other queries or settings): remove it, or "
                "run without --resume"
            )
        for line in lines[1:]:
            try:
                rec = json.loads(line)
            except ValueError:
                continue  # the line a kill cut short; its query runs again
            if isinstance(rec, dict) and isinstance(rec.get("index"), int):
                records[rec["index"]] = rec
        return records

    def _drop_torn_tail(self) -> None:
        # A kill mid-line leaves text without its newline: end it, so the next record starts
        # on a line of its own (the torn one is then ignored on reading).
        with open(self.path, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            if fh.tell() == 0:
                return
            fh.seek(-1, os.SEEK_END)
            torn = fh.read(1) != b"\n"
        if torn:
            self._fh.write("\n")
            self._fh.flush()

    def _write_line(self, obj: dict) -> None:
        self._fh.write(json.dumps(obj) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def add(self, record: dict) -> None:
        """Append one finished query's record (flushed to disk before returning)."""
        try:
            self._write_line(record)
        except OSError as exc:
            raise GbdbError(f"{self.path}: cannot write ({exc.strerror})") from None
        self.done[record["index"]] = record

    def close(self) -> None:
        self._fh.close()

    def finish(self, results: Path, data: bytes) -> None:
        """Write the results file whole, then remove the partial file it replaces."""
        self.close()
        try:
            write_atomic(Path(results), data)
        except OSError as exc:
            raise GbdbError(f"{results}: cannot write ({exc.strerror})") from None
        self.path.unlink(missing_ok=True)
