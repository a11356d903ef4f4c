"""Derived files: made once, read back, and the least recently used dropped only past both the
count and the size a kind may hold."""

from __future__ import annotations

import os
import time

from gbdb.store import derived
from gbdb.store.derived import DerivedFiles


def _age(files: DerivedFiles, kind: str, key: str, seconds_ago: float) -> None:
    # Last use is the file's mtime; set it rather than sleep between writes.
    t = time.time() - seconds_ago
    os.utime(files._path(kind, key), (t, t))


def test_small_files_are_all_kept_and_big_ones_beyond_the_newest_go(tmp_path, monkeypatch):
    files = DerivedFiles(tmp_path)
    for k in range(20):
        files.write("detector", f"d{k}", b"x" * 100)
        _age(files, "detector", f"d{k}", 100 - k)
    # Twenty small files are under the size a kind may hold: every one is read back.
    assert all(files.read("detector", f"d{k}") == b"x" * 100 for k in range(20))

    monkeypatch.setattr(derived, "KEEP_BYTES_PER_KIND", 1000)
    for k in range(12):
        files.write("table", f"t{k}", b"y" * 400)
        _age(files, "table", f"t{k}", 100 - k)
    # Past 1000 bytes only the KEEP_PER_KIND most recently used are left.
    kept = sorted(p.stem for p in (tmp_path / "derived" / "table").glob("*.bin"))
    assert kept == sorted(f"t{k}" for k in range(12 - derived.KEEP_PER_KIND, 12))
    # A read is a use: the oldest kept file, read, outlives a newer one at the next write.
    oldest = f"t{12 - derived.KEEP_PER_KIND}"
    assert files.read("table", oldest) is not None
    files.write("table", "t12", b"y" * 400)
    assert files.read("table", oldest) is not None
    assert files.read("table", f"t{13 - derived.KEEP_PER_KIND}") is None
