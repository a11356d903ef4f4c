"""Empty photos that ``gbdb match photo.jpg`` reports a person in, before and after the
match confirms the detector's boxes (``gbdb.pipeline.people.person_score``).

Run from the repository root, on a database of labelled exemplars::

    python benchmarks/bench_people.py --db TUD-DB
    python benchmarks/bench_people.py --db TUD-DEV-DB --skip-sequences-of tud/tud-arms.json
    python benchmarks/bench_people.py --db TUD-DB --empty-folds 2

With ``--empty-folds K`` the library also holds empty photos (``gbdb add-empty``), as a user's
would: the 161 are added to the database where it lacks them (and stay: they are the
library's from then on, for every later match), dealt into K folds, and each
fold's photos are searched by the detector learnt from the other folds' (and from any other
empty photo the library holds), so no photo is counted by a detector that learnt from it. The
figures without empty photos (the detector learnt from the exemplars alone) come first.

The library is every labelled exemplar of the database (or of the sequences not in the COCO
file given, so a tuning library leaves the report's sequences out); the person detector learns
from it as ``gbdb match`` does. Each of the 161 empty photos (``backgrounds/tud-empty`` and
``backgrounds/inria`` in ``../shared/data``) goes through ``estimate_people``: the photo
"reports a person" when any box the detector proposes passes ``PeopleParams.threshold``, and,
for the figure without the match, when any box is proposed at all. Times are the wall clock of
the whole photo (the detection and every proposal's match), median and maximum.

Data: TUD (Andriluka, Roth, Schiele, CVPR 2008), INRIA person (Dalal, Triggs, CVPR 2005).
Figures: ``benchmarks/README.md``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from PIL import Image

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def empty_photos() -> list[Path]:
    """The 161 photos with nobody in them."""
    files = []
    for folder in ("backgrounds/tud-empty", "backgrounds/inria"):
        files += sorted(
            p for p in (DATA / folder).iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg")
        )
    if not files:
        sys.exit(f"bench_people: no empty photos under {DATA / 'backgrounds'}")
    return files


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--db", required=True, help="database folder of labelled exemplars")
    ap.add_argument(
        "--skip-sequences-of",
        metavar="COCO",
        help="leave out the sequences of this COCO file (under ../shared/data)",
    )
    ap.add_argument("--workers", type=int, default=1, help="processes for the full matches")
    ap.add_argument(
        "--empty-folds",
        type=int,
        default=0,
        metavar="K",
        help="also: the library holds the empty photos, counted in K folds",
    )
    args = ap.parse_args(argv)
    if args.empty_folds == 1:
        sys.exit("bench_people: --empty-folds needs at least 2 (a fold searched by the others)")

    from gbdb.pipeline import Matcher, settings_for
    from gbdb.pipeline.people import person_detector
    from gbdb.store.database import open_database
    from gbdb.store.library import Library

    params = settings_for("match")
    library = Library(open_database(Path(args.db)), params)
    infos = [i for i in library.list() if i.labelled]
    if args.skip_sequences_of:
        doc = json.loads((DATA / args.skip_sequences_of).read_text())
        skip = {im.get("sequence") for im in doc["images"]}
        infos = [i for i in infos if i.sequence not in skip]
    if len({i.template for i in infos}) != 1:
        sys.exit("bench_people: the library must hold one template's exemplars")
    ids = [i.id for i in infos]
    skeleton = library.skeleton(infos[0].template)
    files = empty_photos()
    print(f"library: {len(ids)} exemplars")
    with Matcher(library, params, workers=args.workers) as matcher:
        t = time.perf_counter()
        detector = person_detector(library, ids, empty_ids=[])
        print(f"without empty photos: detector ready in {time.perf_counter() - t:.0f} s")
        report(count(matcher, files, ids, skeleton, detector), detector, params)
        if args.empty_folds:
            stored = add_empties(library, files)
            others = [e.id for e in library.empty_photos() if e.id not in set(stored)]
            counts = []
            t = time.perf_counter()
            for k in range(args.empty_folds):
                held = list(range(k, len(files), args.empty_folds))
                learnt = others + [e for i, e in enumerate(stored) if i % args.empty_folds != k]
                det = person_detector(library, ids, empty_ids=learnt)
                counts.append(count(matcher, [files[i] for i in held], ids, skeleton, det))
            print(
                f"with the empty photos, {args.empty_folds} folds ({len(learnt)} empty photos "
                f"learnt from in the last, {time.perf_counter() - t:.0f} s in all):"
            )
            n, proposed, reported, seconds = zip(*counts, strict=True)
            pooled = (sum(n), sum(proposed), sum(reported), [x for s in seconds for x in s])
            report(pooled, det, params)


def add_empties(library, files: list[Path]) -> list[int]:
    """The empty photos' ids in the library, each added where it is not there yet."""
    from gbdb.errors import DuplicateError
    from gbdb.pipeline import add_empty_photo

    out = []
    for path in files:
        try:
            out.append(add_empty_photo(library, path).id)
        except DuplicateError:
            by_sha = {sha: i for i, sha in library.empty_photo_hashes()}
            out.append(by_sha[hashlib.sha256(path.read_bytes()).hexdigest()])
    return out


def count(matcher, files, ids, skeleton, detector) -> tuple[int, int, int, list[float]]:
    """(photos, with a box proposed, with a person reported, seconds of each photo)."""
    from gbdb.errors import NoPersonError
    from gbdb.pipeline.people import estimate_people

    proposed = reported = 0
    seconds = []
    for path in files:
        image = np.asarray(Image.open(path).convert("RGB"))
        t = time.perf_counter()
        try:
            estimate_people(matcher, image, ids, skeleton, detector=detector)
            reported += 1
            proposed += 1
        except NoPersonError as exc:
            proposed += exc.proposed > 0
        seconds.append(time.perf_counter() - t)
    return len(files), proposed, reported, seconds


def report(counts, detector, params) -> None:
    n, proposed, reported, seconds = counts
    pp = params.people
    propose = detector.params.threshold if pp.propose_threshold is None else pp.propose_threshold
    print(
        f"  empty photos: {n}; propose threshold {propose}, person score "
        f"detection - {pp.match_weight} x match score > {pp.threshold}"
    )
    print(f"  a box proposed (the detector alone): {proposed} ({proposed / n:.3f})")
    print(f"  a person reported (confirmed by its match): {reported} ({reported / n:.3f})")
    print(f"  seconds a photo: median {statistics.median(seconds):.2f}, max {max(seconds):.2f}")


if __name__ == "__main__":
    main()
