"""The label page's joint suggestions on a library of 100 tud-dev exemplars: the first request
(cold: the exemplars are read) and the ones after it (warm: the server keeps its matcher's
exemplars), each for a different exemplar, as a labeller moving through the list asks.

Run: python benchmarks/bench_suggest.py [--exemplars 100] [--requests 8] [--db DIR]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2  # noqa: E402

from gbdb.formats.coco import import_coco  # noqa: E402
from gbdb.pipeline import suggest_joints  # noqa: E402
from gbdb.store.database import init_database, open_database  # noqa: E402
from gbdb.store.library import Library  # noqa: E402

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def first_people(path: Path, n: int, out: Path) -> Path:
    """A copy of a COCO file with its first ``n`` annotations (and their images), beside it
    logically: image names stay relative to the original folder."""
    coco = json.loads(path.read_text())
    anns = coco["annotations"][:n]
    ids = {a["image_id"] for a in anns}
    coco["annotations"] = anns
    coco["images"] = [im for im in coco["images"] if im["id"] in ids]
    out.write_text(json.dumps(coco))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--exemplars", type=int, default=100)
    ap.add_argument("--requests", type=int, default=8)
    ap.add_argument("--db", help="use (or build and keep) the library here")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    tud = DATA / "tud" / "tud-dev.json"
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.db) if args.db else Path(tmp) / "db"
        if not (root / "gbdb.json").is_file():
            lib = Library(init_database(root))
            subset = first_people(tud, args.exemplars, Path(tmp) / "subset.json")
            import_coco(lib, subset, images_dir=tud.parent)
        lib = Library(open_database(root))
        infos = [i for i in lib.list() if i.labelled]
        step = max(1, len(infos) // args.requests)
        chosen = infos[::step][: args.requests]
        times, errors = [], []
        for info in chosen:
            t0 = time.perf_counter()
            got = suggest_joints(lib, info.id)
            times.append(time.perf_counter() - t0)
            assert got is not None
            # How far the suggestion is from the exemplar's own labels (mean over joints).
            truth = {j.name: (j.x, j.y) for j in info.joints if j.x is not None}
            off = [
                math.hypot(v["x"] - truth[n][0], v["y"] - truth[n][1])
                for n, v in got["joints"].items()
                if n in truth
            ]
            errors.append(statistics.fmean(off))
        print(f"library              {len(infos)} labelled exemplars")
        print(f"first suggestion     {times[0]:.2f} s (exemplars read)")
        warm = times[1:]
        if warm:
            print(
                f"after the first      median {statistics.median(warm):.2f} s, "
                f"max {max(warm):.2f} s over {len(warm)} requests"
            )
        print(f"joint error          mean {statistics.fmean(errors):.2f} px over the requests")
        print(f"load average         {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
