"""Small synthetic libraries and batches for the batch and cluster tests."""

from __future__ import annotations

import json
import math
from pathlib import Path

from gbdb import synth
from gbdb.demo import figure_labels
from gbdb.imageio import encode_png
from gbdb.skeleton import load_template

#: Quick matching: no refinement, few full matches (the pool or the cluster decides nothing).
FAST = ["--refine", "none", "--top-k", "4"]


def write_queries(root: Path, n: int, *, rng: int = 21, photo: bool = False, box: bool = False):
    """A COCO file of ``n`` synthetic walkers given with their masks (and, optionally, the last
    one again from its box alone, and a photo of two other walkers with nothing said about
    them, which the person detector searches). Returns the COCO file's path."""
    root.mkdir(parents=True, exist_ok=True)
    images, anns = [], []
    for k, fig in enumerate(synth.make_walkers(n, rng=rng)):
        (root / f"q{k}.png").write_bytes(encode_png(fig.image))
        (root / f"q{k}-mask.png").write_bytes(encode_png(fig.mask))
        images.append({"id": 10 + k, "file_name": f"q{k}.png"})
        anns.append(
            {"id": 100 + k, "image_id": 10 + k, "category_id": 1, "mask_file": f"q{k}-mask.png"}
        )
    if box:
        x, y, w, h = (float(v) for v in fig.bbox)
        anns.append({"id": 99, "image_id": 10 + n - 1, "category_id": 1, "bbox": [x, y, w, h]})
    if photo:
        import sys

        sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
        from test_detect import two_walkers

        picture, _ = two_walkers()
        (root / "two.png").write_bytes(encode_png(picture))
        images.append({"id": 1, "file_name": "two.png"})
    path = root / "queries.json"
    cats = [{"id": 1, "name": "person"}]
    path.write_text(json.dumps({"images": images, "annotations": anns, "categories": cats}))
    return path


def write_people(root: Path, n: int, *, rng: int = 5, extras: bool = False) -> Path:
    """A COCO keypoint file of ``n`` labelled synthetic walkers with their masks, in two
    sequences. With ``extras``: two people given only a box (GrabCut with the library's
    prior), one annotation whose mask file is missing (refused) and one person twice (the
    second already in the database)."""
    root.mkdir(parents=True, exist_ok=True)
    skel = load_template("default14")
    images, anns = [], []
    figures = synth.make_walkers(n, rng=rng)
    for k, fig in enumerate(figures):
        (root / f"p{k}.png").write_bytes(encode_png(fig.image))
        (root / f"p{k}-mask.png").write_bytes(encode_png(fig.mask))
        images.append({"id": k + 1, "file_name": f"p{k}.png", "sequence": f"walk-{k % 2}"})
        kp = [v for j in figure_labels(fig) for v in (j.x, j.y, 2)]
        anns.append(
            {
                "id": 1000 + k,
                "image_id": k + 1,
                "category_id": 1,
                "keypoints": kp,
                "mask_file": f"p{k}-mask.png",
                "bbox": [float(v) for v in fig.bbox],
            }
        )
    if extras:
        for k in (3, 7):  # the same images again, as another person given by a box alone
            box = [float(v) for v in figures[k].bbox]
            box = [box[0] - 2, box[1] - 2, math.floor(box[2]) + 4, math.floor(box[3]) + 4]
            anns.append(dict(anns[k], id=2000 + k, bbox=box, mask_file=None))
        anns.append(dict(anns[1], id=3001, mask_file="missing.png"))
        anns.append(dict(anns[2], id=3002))
    cats = [{"id": 1, "name": "person", "keypoints": list(skel.joints)}]
    path = root / "people.json"
    path.write_text(json.dumps({"images": images, "annotations": anns, "categories": cats}))
    return path


def assert_same(a, b, tol: float = 1e-9, where: str = "") -> None:
    """Two JSON values equal, numbers to ``tol``."""
    if isinstance(a, float) or isinstance(b, float):
        assert isinstance(a, int | float) and isinstance(b, int | float), where
        assert abs(a - b) <= tol, f"{where}: {a} != {b}"
    elif isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for k in a:
            assert_same(a[k], b[k], tol, f"{where}.{k}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), f"{where}: lengths differ"
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, tol, f"{where}[{k}]")
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"
