"""Figures for finding people in a photo alone: recall, false positives and time of the person
detector (``gbdb.segmentation.detect``), and of OpenCV's HOG people detector where the
installed OpenCV still has it.

Run from the repository root::

    python benchmarks/bench_detect.py            # the report: learn on the tuning sets, test
    python benchmarks/bench_detect.py --tune     # choose settings: the tuning sets split
    python benchmarks/bench_detect.py --opencv-hog   # OpenCV 4's HOGDescriptor (Dalal, Triggs)

A person is found when a detection above the threshold overlaps the labelled person's box at
IoU >= 0.5; the reference box is the silhouette's box for TUD and the annotation's ``bbox`` for
PARSE and LSP. A photo with no person "reports a person" when any detection passes the
threshold. Time is the wall clock of one detection (OpenCV and BLAS on one thread), the
median over the test photos, and once on a TUD photo enlarged to 1000 x 800.

Splits (settings are chosen on the first two, figures reported on the last three):

- ``tud-tune``: the tud-dev images whose sequences are not in tud-arms (164, 23 sequences);
- ``lsp-tune``: LSP images 1-500;
- ``tud-arms`` (100), ``lsp-test`` (LSP 501-1000), ``parse`` (PARSE 1-100);
- the 161 empty photos: ``backgrounds/tud-empty`` (11) and ``backgrounds/inria`` (150).

The detector learns from exemplars as ``gbdb match`` does (at most
``gbdb.pipeline.people.MAX_TRAINING_EXEMPLARS`` of them, evenly spaced): ``tud`` from tud-tune,
``lsp`` from lsp-tune, ``both`` from the two together. With ``--tune`` each tuning set is split
by sequence (every third held out) and the held-out thirds, with the even-numbered INRIA photos
as negatives, give recall and false positives against the threshold.

Data (cite where figures are reported): TUD Pedestrians (Andriluka, Roth, Schiele, CVPR 2008),
PARSE (Ramanan, NIPS 2006), Leeds Sports Pose (Johnson, Everingham, BMVC 2010), INRIA person
(Dalal, Triggs, CVPR 2005), read from ``../shared/data``. Figures: ``benchmarks/README.md``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

cv2.setNumThreads(1)
DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def _iou(a, b) -> float:
    ix = max(0.0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    inter = ix * iy
    return inter / (a[2] * a[3] + b[2] * b[3] - inter)


def _image(path: Path) -> np.ndarray:
    return np.asarray(Image.open(path).convert("RGB"))


def people(name: str) -> list[dict]:
    """Each annotated person of a COCO file: image path, sequence, reference box."""
    path = DATA / name
    if not path.is_file():
        sys.exit(f"bench_detect: the data is not at {path}")
    doc = json.loads(path.read_text())
    base = path.parent
    anns = {a["image_id"]: a for a in doc["annotations"]}
    out = []
    for im in doc["images"]:
        a = anns.get(im["id"])
        if a is None:
            continue
        box = tuple(float(v) for v in a["bbox"])
        if name.startswith("tud") and a.get("mask_file"):
            m = np.asarray(Image.open(base / a["mask_file"]).convert("L")) > 127
            ys, xs = np.nonzero(m)
            box = (xs.min(), ys.min(), xs.max() + 1 - xs.min(), ys.max() + 1 - ys.min())
        out.append({"file": base / im["file_name"], "sequence": im.get("sequence"), "box": box})
    return out


def empty_photos() -> list[Path]:
    return sorted((DATA / "backgrounds" / "tud-empty").iterdir()) + sorted(
        (DATA / "backgrounds" / "inria").iterdir()
    )


def splits() -> dict[str, list[dict]]:
    dev, arms = people("tud/tud-dev.json"), people("tud/tud-arms.json")
    lsp = people("lsp/lsp-train.json")
    arms_seqs = {p["sequence"] for p in arms}
    return {
        "tud-tune": [p for p in dev if p["sequence"] not in arms_seqs],
        "lsp-tune": lsp[:500],
        "tud-arms": arms,
        "lsp-test": lsp[500:],
        "parse": people("parse/parse-train.json"),
    }


def learn(items: list[dict]):
    from gbdb.pipeline.people import MAX_TRAINING_EXEMPLARS
    from gbdb.segmentation.detect import train_detector

    step = max(1, -(-len(items) // MAX_TRAINING_EXEMPLARS))
    chosen = items[::step]
    t = time.perf_counter()
    det = train_detector([_image(p["file"]) for p in chosen], [p["box"] for p in chosen])
    return det, time.perf_counter() - t, len(chosen)


def best_scores(detect, items: list[dict]) -> tuple[np.ndarray, list[float]]:
    """Each person's best detection score at IoU >= 0.5 (-inf: none), and the times."""
    scores, times = [], []
    for p in items:
        img = _image(p["file"])
        t = time.perf_counter()
        found = detect(img)
        times.append(time.perf_counter() - t)
        hits = [s for box, s in found if _iou(box, p["box"]) >= 0.5]
        scores.append(max(hits, default=-np.inf))
    return np.array(scores), times


def top_scores(detect, files: list[Path]) -> np.ndarray:
    """Each empty photo's best detection score (-inf: none)."""
    return np.array([max((s for _, s in detect(_image(f))), default=-np.inf) for f in files])


def ours(det, floor: float):
    def detect(img):
        return [(d.box, d.score) for d in det.detect(img, threshold=floor)]

    return detect


def report() -> None:
    from gbdb.segmentation.detect import DetectParams

    thr = DetectParams().threshold
    sets = splits()
    empties = empty_photos()
    print(f"threshold {thr}; recall at IoU >= 0.5; empty photos: {len(empties)}")
    tests = ["tud-arms", "lsp-test", "parse"]
    print(f"{'detector':<8} {'learn s':>8} " + " ".join(f"{t:>9}" for t in tests) + "   fp  ms")
    for name, train in (
        ("tud", sets["tud-tune"]),
        ("lsp", sets["lsp-tune"]),
        ("both", sets["tud-tune"] + sets["lsp-tune"]),
    ):
        det, secs, n = learn(train)
        detect = ours(det, thr)
        row, ms = [], []
        for t in tests:
            s, times = best_scores(detect, sets[t])
            row.append(f"{(s > thr).mean():>9.3f}")
            ms.append(f"{t} {1000 * statistics.median(times):.0f}")
        fp = (top_scores(detect, empties) > thr).mean()
        print(f"{name:<8} {secs:>8.0f} " + " ".join(row) + f" {fp:.3f}  " + ", ".join(ms))
        print(f"         ({n} exemplars, {len(det.models)} window shapes)")
    big = cv2.resize(_image(sets["tud-arms"][0]["file"]), (1000, 800))
    t = time.perf_counter()
    det.detect(big)
    print(f"1000 x 800 photo: {1000 * (time.perf_counter() - t):.0f} ms (detector 'both')")


def tune(names=("tud-tune", "lsp-tune")) -> None:
    sets = splits()
    negatives = sorted((DATA / "backgrounds" / "inria").iterdir())[::2]
    for name in names:
        items = sets[name]
        seqs = sorted({str(p["sequence"]) for p in items})
        held = set(seqs[::3])
        train = [p for p in items if str(p["sequence"]) not in held]
        val = [p for p in items if str(p["sequence"]) in held]
        det, secs, n = learn(train)
        detect = ours(det, -1.0)
        s, times = best_scores(detect, val)
        f = top_scores(detect, negatives)
        print(f"{name}: learnt from {n} in {secs:.0f} s, {len(val)} held out")
        for thr in (-0.5, -0.25, 0.0, 0.25, 0.5, 0.75, 1.0):
            print(
                f"  threshold {thr:+.2f}: recall {(s > thr).mean():.3f}  fp {(f > thr).mean():.3f}"
            )


def opencv_hog() -> None:
    """OpenCV's HOG people detector (the Dalal-Triggs model shipped with OpenCV 4)."""
    if not hasattr(cv2, "HOGDescriptor"):
        sys.exit(f"OpenCV {cv2.__version__} has no HOGDescriptor (OpenCV 5 moved it out)")
    hog = cv2.HOGDescriptor()
    hog.setSVMDetector(cv2.HOGDescriptor_getDefaultPeopleDetector())

    def detect(img, min_height: float = 80.0):
        h, w = img.shape[:2]
        # Enlarged so a person of min_height fills the 96 px person part of its 128 px window;
        # padded so a person filling a small photo still has a window around them.
        f = max(1.0, 96.0 / min(min_height, 0.35 * h))
        p = int(0.2 * max(h, w))
        im = cv2.copyMakeBorder(img, p, p, p, p, cv2.BORDER_REPLICATE)
        im = cv2.resize(im, None, fx=f, fy=f) if f != 1 else im
        rects, weights = hog.detectMultiScale(
            cv2.cvtColor(im, cv2.COLOR_RGB2BGR),
            hitThreshold=-1.0,
            winStride=(8, 8),
            scale=1.1,
            groupThreshold=0,
        )
        out = []
        for (x, y, ww, hh), s in zip(rects, np.ravel(weights) if len(weights) else [], strict=True):
            x, y, ww, hh = x / f - p, y / f - p, ww / f, hh / f
            # The person is the window's middle 32 x 96 of 64 x 128.
            out.append(((x + 0.25 * ww, y + 0.125 * hh, 0.5 * ww, 0.75 * hh), float(s)))
        out.sort(key=lambda t: -t[1])
        kept = []
        for b, s in out:
            if all(_iou(b, k) <= 0.4 for k, _ in kept):
                kept.append((b, s))
        return kept

    sets = splits()
    f = top_scores(detect, empty_photos())
    res = {t: best_scores(detect, sets[t]) for t in ("tud-arms", "lsp-test", "parse")}
    for thr in (-0.5, 0.0, 0.5, 1.0, 1.5):
        row = "  ".join(f"{t} {(s > thr).mean():.3f}" for t, (s, _) in res.items())
        print(f"hitThreshold {thr:+.1f}: {row}  fp {(f > thr).mean():.3f}")
    print(
        "median ms: "
        + ", ".join(f"{t} {1000 * statistics.median(v):.0f}" for t, (_, v) in res.items())
    )
    big = cv2.resize(_image(sets["tud-arms"][0]["file"]), (1000, 800))
    t = time.perf_counter()
    detect(big)
    print(f"1000 x 800 photo: {1000 * (time.perf_counter() - t):.0f} ms")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tune", action="store_true", help="the tuning sets split, thresholds")
    ap.add_argument("--only", metavar="SET", help="with --tune: tud-tune or lsp-tune alone")
    ap.add_argument("--opencv-hog", action="store_true", help="OpenCV 4's HOG people detector")
    args = ap.parse_args(argv)
    if args.opencv_hog:
        opencv_hog()
    elif args.tune:
        tune((args.only,) if args.only else ("tud-tune", "lsp-tune"))
    else:
        report()


if __name__ == "__main__":
    main()
