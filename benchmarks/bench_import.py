"""Import ../shared/data/tud/tud-dev.json (266 images) into a new database: time and size on disk.

Run: python benchmarks/bench_import.py [--keep DIR]
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2  # noqa: E402

from gbdb.formats.coco import import_coco  # noqa: E402
from gbdb.store.database import init_database  # noqa: E402
from gbdb.store.library import Library  # noqa: E402

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def folder_size(path: Path, sub: str | None = None) -> int:
    base = path / sub if sub else path
    return sum(p.stat().st_size for p in base.rglob("*") if p.is_file())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--file", default=str(DATA / "tud" / "tud-dev.json"))
    ap.add_argument("--keep", help="build the database here and keep it")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    tmp = None
    if args.keep:
        root = Path(args.keep)
    else:
        tmp = tempfile.mkdtemp(prefix="gbdb-bench-")
        root = Path(tmp) / "db"
    lib = Library(init_database(root))
    t0 = time.perf_counter()
    report = import_coco(lib, args.file)
    elapsed = time.perf_counter() - t0
    n = len(report.added)
    print(f"file                 {args.file}")
    print(f"template             {report.template}")
    print(f"imported             {n} exemplars, refused {len(report.refused)}")
    print(f"estimated masks      {sum(i.mask_estimated for i in report.added)} (GrabCut)")
    print(
        f"time                 {elapsed:.1f} s ({1000 * elapsed / max(n, 1):.0f} ms per exemplar)"
    )
    total = folder_size(root)
    print(f"size on disk         {total / 1e6:.1f} MB in all")
    for sub in ("images", "descriptors"):
        print(f"  {sub:<18} {folder_size(root, sub) / 1e6:.1f} MB")
    print(f"  catalog            {(root / 'catalog.sqlite').stat().st_size / 1e6:.2f} MB")
    for what, reason in report.refused[:5]:
        print(f"refused: {what}: {reason}")
    lib.db.dispose()
    if tmp:
        shutil.rmtree(tmp)


if __name__ == "__main__":
    main()
