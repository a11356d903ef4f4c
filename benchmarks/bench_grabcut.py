"""Figures for box queries' silhouettes: GrabCut's IoU against the hand-drawn masks, and its time.

Run from the repository root::

    python benchmarks/bench_grabcut.py                    # tud-arms, every query
    python benchmarks/bench_grabcut.py --step 3 --db /tmp/tud-db

Each query's box is its silhouette's box 10 % larger on each side
(``gbdb.segmentation.prior.drawn_box``, the issue's protocol), and its shape prior comes from the
protocol's draw of exemplars for it (``select_exemplars`` with ``EvalConfig()``: other sequences
only, never the query itself), as ``gbdb eval --foreground box`` does. Rows, each one way of
turning the box into a silhouette:

- ``bare box``: GrabCut from the box alone;
- ``mean prior``: the symmetric mean of the draw's silhouettes laid into the box, one GrabCut,
  nothing fixed as background;
- ``+ sure background``: the same with the box's pixels under ``SegmentationParams.sure_background`` fixed;
- ``facing prior, one GrabCut``: the two passes with the prior of the exemplars nearest in
  box shape, facing the person's way, each over the whole box (no GrabCut of the legs' own);
- ``+ the legs' own (default)``: ``gbdb.segmentation.person.estimate_silhouette``, which then
  re-estimates the lower half of the box with a GrabCut of its own.

Times are wall clock per query, OpenCV pinned to one thread. Data: TUD Pedestrians
(``../shared/data/tud/tud-arms.json``, Andriluka, Roth, Schiele, CVPR 2008), imported into a
temporary database (or ``--db`` to reuse one). Figures are in ``benchmarks/README.md``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

cv2.setNumThreads(1)
sys.path.insert(0, str(Path(__file__).resolve().parent))


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def main(argv: list[str] | None = None) -> None:
    from bench_match import open_tud

    from gbdb.evaluate import EvalConfig, select_exemplars
    from gbdb.params import SegmentationParams, override
    from gbdb.segmentation.grabcut import grabcut_mask
    from gbdb.segmentation.person import estimate_person, estimate_silhouette
    from gbdb.segmentation.prior import (
        ShapePrior,
        drawn_box,
        normalised_with_aspect,
        place_prior,
    )
    from gbdb.silhouette import mask_bbox

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--step", type=int, default=1, help="every step-th query")
    ap.add_argument("--db", type=Path, help="database folder to reuse (imported if empty)")
    args = ap.parse_args(argv)

    defaults = SegmentationParams()

    def without_legs_pass(image, box, prior):
        # The facing prior's two passes over the whole box, legs included; no legs' own pass.
        return estimate_person(image, box, prior, params=override(defaults, legs_from=None))[0]

    def mean_prior(image, box, prior, sure_background):
        placed = place_prior(prior.mean(), box, image.shape[:2])
        sp = override(defaults, sure_background=sure_background)
        return grabcut_mask(image, box, prior=placed, params=sp)

    ways = {
        "bare box": lambda image, box, prior: grabcut_mask(image, box),
        "mean prior": lambda image, box, prior: mean_prior(image, box, prior, 0.0),
        "+ sure background": lambda image, box, prior: mean_prior(
            image, box, prior, defaults.sure_background
        ),
        "facing prior, one GrabCut": without_legs_pass,
        "+ the legs' own (default)": estimate_silhouette,
    }
    ious: dict[str, list[float]] = {k: [] for k in ways}
    secs: dict[str, list[float]] = {k: [] for k in ways}
    with tempfile.TemporaryDirectory(prefix="bench-grabcut-") as tmp:
        lib = open_tud(args.db or Path(tmp) / "db")
        infos = [i for i in lib.list() if i.labelled]
        byid = {i.id: i for i in infos}
        cfg = EvalConfig()
        normalised: dict[int, tuple | None] = {}
        queries = infos[:: args.step]
        for q in queries:
            ids = select_exemplars(q, infos, cfg, np.random.default_rng([cfg.seed, q.id]))
            for e in ids:
                if e not in normalised:
                    normalised[e] = normalised_with_aspect(lib.load_mask(byid[e]))
            prior = ShapePrior.from_normalised(normalised[e] for e in ids)
            image, truth = lib.load_image(q), lib.load_mask(q)
            box = drawn_box(mask_bbox(truth))
            for name, way in ways.items():
                t0 = time.perf_counter()
                mask = way(image, box, prior)
                secs[name].append(time.perf_counter() - t0)
                ious[name].append(_iou(mask, truth))
        lib.db.dispose()
    print(f"{len(queries)} queries of tud-arms, boxes 10 % larger than the silhouette each side")
    print(f"{'silhouette from the box':<26} {'IoU mean':>8} {'median':>7} {'< 0.6':>6} {'ms':>6}")
    for name in ways:
        v = np.array(ious[name])
        ms = 1000 * statistics.median(secs[name])
        print(
            f"{name:<26} {v.mean():>8.3f} {np.median(v):>7.3f} {(v < 0.6).mean():>6.2f} {ms:>6.0f}"
        )


if __name__ == "__main__":
    main()
