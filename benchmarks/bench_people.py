"""Empty photos that ``gbdb match photo.jpg`` reports a person in, before and after the
match confirms the detector's boxes (``gbdb.pipeline.people.person_score``).

Run from the repository root, on a database of labelled exemplars::

    python benchmarks/bench_people.py --db TUD-DB
    python benchmarks/bench_people.py --db TUD-DEV-DB --skip-sequences-of tud/tud-arms.json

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
    args = ap.parse_args(argv)

    from gbdb.errors import NoPersonError
    from gbdb.pipeline import Matcher, settings_for
    from gbdb.pipeline.people import estimate_people, person_detector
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
    t = time.perf_counter()
    detector = person_detector(library, ids)
    print(f"library: {len(ids)} exemplars; detector ready in {time.perf_counter() - t:.0f} s")
    pp = params.people
    propose = detector.params.threshold if pp.propose_threshold is None else pp.propose_threshold
    proposed = reported = 0
    seconds = []
    files = empty_photos()
    with Matcher(library, params, workers=args.workers) as matcher:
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
    n = len(files)
    print(
        f"empty photos: {n}; propose threshold {propose}, person score "
        f"detection - {pp.match_weight} x match score > {pp.threshold}"
    )
    print(f"  a box proposed (the detector alone): {proposed} ({proposed / n:.3f})")
    print(f"  a person reported (confirmed by its match): {reported} ({reported / n:.3f})")
    print(f"  seconds a photo: median {statistics.median(seconds):.2f}, max {max(seconds):.2f}")


if __name__ == "__main__":
    main()
