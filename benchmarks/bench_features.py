"""Figures for the descriptors: extraction time, rotated costs, storage, and a retrieval measurement.

Run from the repository root (one core: OpenCV and BLAS are pinned to one thread)::

    python benchmarks/bench_features.py                 # everything
    python benchmarks/bench_features.py --only retrieval

Reads the TUD data from ``../shared/data/tud`` beside the checkout (Andriluka, Roth, Schiele,
CVPR 2008; arms relabelled in ``tud-arms.json``). The latest figures are in ``benchmarks/README.md``.
"""

from __future__ import annotations

import os

# Pin every thread pool before numpy and OpenCV load their libraries.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from gbdb import features as F  # noqa: E402
from gbdb.params import DEFAULT, Params  # noqa: E402
from gbdb.store import descriptors as store  # noqa: E402

cv2.setNumThreads(1)

TUD = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "tud"
# Joint pairs of tud-arms.json whose _a/_b side is only consistent within the data set.
PAIRS = {"_a": "_b", "_b": "_a"}


@dataclasses.dataclass
class Person:
    image: np.ndarray
    mask: np.ndarray
    joints: np.ndarray  # (J, 2)
    names: list[str]
    sequence: str
    height: float


def load_tud(limit: int | None = None) -> list[Person]:
    """The people of tud-arms.json with their silhouettes."""
    meta = json.loads((TUD / "tud-arms.json").read_text())
    names = meta["categories"][0]["keypoints"]
    images = {im["id"]: im for im in meta["images"]}
    out = []
    for ann in meta["annotations"][:limit]:
        im = images[ann["image_id"]]
        bgr = cv2.imread(str(TUD / im["file_name"]), cv2.IMREAD_COLOR)
        mask = cv2.imread(str(TUD / ann["mask_file"]), cv2.IMREAD_GRAYSCALE) > 127
        kp = np.asarray(ann["keypoints"], np.float64).reshape(-1, 3)[:, :2]
        out.append(
            Person(
                cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB),
                mask,
                kp,
                names,
                im["sequence"],
                float(ann["bbox"][3]),
            )
        )
    return out


def median_ms(fn, repeat: int = 30, warmup: int = 3) -> float:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return 1e3 * statistics.median(ts)


def min_ms(fn, repeat: int = 30) -> float:
    """Fastest run: what the code costs when other processes leave the core alone."""
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return 1e3 * min(ts)


def bench_extraction(people: list[Person]) -> None:
    print("== extraction (one core, median over 30 runs each, 10 TUD images, mask given)")
    ex, qu, n_ex, n_qu = [], [], [], []
    for p in people[:10]:
        ex.append(
            median_ms(lambda p=p: F.extract_features(p.image, p.mask, role="exemplar", rng=0))
        )
        qu.append(median_ms(lambda p=p: F.extract_features(p.image, p.mask, role="query", rng=0)))
        n_ex.append(len(F.extract_features(p.image, p.mask, role="exemplar", rng=0)))
        n_qu.append(len(F.extract_features(p.image, p.mask, role="query", rng=0)))
    print(
        f"exemplar: median {statistics.median(ex):.1f} ms (range {min(ex):.1f}-{max(ex):.1f}), "
        f"points {statistics.median(n_ex):.0f}"
    )
    print(
        f"query:    median {statistics.median(qu):.1f} ms (range {min(qu):.1f}-{max(qu):.1f}), "
        f"points {statistics.median(n_qu):.0f}"
    )
    p = people[0]
    prep = median_ms(lambda: F.prepare_rotations(p.image, p.mask))
    print(f"prepare_rotations (12 orientations x 4 levels): {prep:.1f} ms")


def bench_costs(people: list[Person], n_angles: int = 13, k: int = 60) -> None:
    print(f"== rotated costs: 250 exemplar points x {k} candidates x {n_angles} angles")
    a, b = people[0], people[20]
    ex = F.extract_features(a.image, a.mask, role="exemplar", rng=0)
    qf = F.extract_features(b.image, b.mask, role="query", rng=0)
    stack = F.prepare_rotations(a.image, a.mask)
    thetas = np.radians(15.0 * (np.arange(n_angles) - n_angles // 2))
    # Candidates as the refinement will have them: the query points nearest to where a coarse
    # alignment puts each exemplar point (here: the k nearest after matching the boxes' centres).
    shift = qf.xy.mean(0) - ex.xy.mean(0)
    d = np.linalg.norm((ex.xy + shift)[:, None] - qf.xy[None], axis=-1)
    cand = np.argsort(d, axis=1)[:, :k]
    rot = F.rotated_descriptors(stack, ex.xy, thetas)
    runs = {
        "rotate": lambda: F.rotated_descriptors(stack, ex.xy, thetas),
        "costs (normalised L2)": lambda: F.gb_costs(rot, qf.descriptors, cand),
        "costs (raw L2)": lambda: F.gb_costs(rot, qf.descriptors, cand, normalised=False),
        "rotate + costs": lambda: F.gb_costs(
            F.rotated_descriptors(stack, ex.xy, thetas), qf.descriptors, cand
        ),
        "rotate, all 24 angles of the full circle": lambda: F.rotated_descriptors(
            stack, ex.xy, np.radians(15.0 * np.arange(24))
        ),
    }
    for label, fn in runs.items():
        med = median_ms(fn, repeat=60)
        low = min_ms(fn, repeat=60)
        print(f"{label}: median {med:.1f} ms, fastest {low:.1f} ms")


def bench_storage(people: list[Person]) -> None:
    print("== storage: one exemplar's descriptor file")
    p = people[0]
    feats = F.extract_features(p.image, p.mask, role="exemplar", rng=0)
    stack = F.prepare_rotations(p.image, p.mask)
    thetas = np.radians(15.0 * np.arange(24))
    rot = F.rotated_descriptors(stack, feats.xy, thetas)
    with tempfile.TemporaryDirectory() as tmp:
        plain = store.write_features(Path(tmp) / "plain.h5", feats)
        withrot = store.write_features(Path(tmp) / "rot.h5", feats, rotated=rot, thetas=thetas)
        s_plain, s_rot = plain.stat().st_size, withrot.stat().st_size
        t_plain = median_ms(lambda: store.read_features(plain))
        t_rot = median_ms(lambda: store.read_rotated(withrot))
        t_write = median_ms(lambda: store.write_features(Path(tmp) / "w.h5", feats), repeat=10)
    t_prep = median_ms(lambda: F.prepare_rotations(p.image, p.mask))
    t_compute = median_ms(lambda: F.rotated_descriptors(stack, feats.xy, thetas))
    print(
        f"descriptors only: {s_plain / 1e3:.0f} kB, read {t_plain:.2f} ms, write (with fsync) "
        f"{t_write:.1f} ms; x 10,000 exemplars: {s_plain * 1e4 / 1e9:.2f} GB, "
        f"read {t_plain * 10:.0f} s"
    )
    print(
        f"with 24 stored rotations: {s_rot / 1e3:.0f} kB, read {t_rot:.2f} ms; x 10,000: "
        f"{s_rot * 1e4 / 1e9:.1f} GB, read {t_rot * 10:.0f} s"
    )
    print(
        f"computing them instead: prepare_rotations {t_prep:.1f} ms + 24 angles {t_compute:.1f} ms "
        "(plus reading the image and mask)"
    )


def _variants() -> dict[str, Params]:
    d = DEFAULT.descriptor

    def v(**kw) -> Params:
        return dataclasses.replace(DEFAULT, descriptor=dataclasses.replace(d, **kw))

    return {
        "dense (default, gain 16)": DEFAULT,
        "sparse, NMS threshold 10": v(sparse=True),
        "sparse, NMS threshold 30": v(sparse=True, sparse_threshold=30.0),
        "dense, gain 8": v(sigmoid_gain=8.0),
        "dense, gain 32": v(sigmoid_gain=32.0),
        "dense, gain 128": v(sigmoid_gain=128.0),
        "sparse, gain 128": v(sparse=True, sigmoid_gain=128.0),
        "dense, radii 0.05-0.35": v(radius_max=0.35),
        "dense, radii 0.05-0.7": v(radius_max=0.7),
        "dense, no scale normalisation": v(normalise_scale=False),
    }


def joint_retrieval(
    people: list[Person], n_pairs: int = 300, rng: int = 0, *, query_masks: bool = True
) -> None:
    """For a joint of exemplar A, does B's nearest descriptor lie near B's same joint?

    The descriptor at A's joint (the joint's own location) is compared with every sample point of B
    (query density); the error is the distance from the best point to B's joint, in units of B's
    height. Side-paired joints (_a/_b) count the nearer of the two sides, since left and right are
    not told apart by the labelling; the strict figure is given too. With ``query_masks`` off, B is
    described without its silhouette (all edges of its box, the scale still from the silhouette),
    as a query without a foreground would be.
    """
    print(
        f"== joint retrieval by descriptor alone: {n_pairs} pairs of TUD people, other sequences, "
        f"query {'with' if query_masks else 'without'} its silhouette"
    )
    gen = np.random.default_rng(rng)
    pairs = []
    while len(pairs) < n_pairs:
        i, j = gen.integers(len(people), size=2)
        if people[i].sequence != people[j].sequence:
            pairs.append((int(i), int(j)))
    names = people[0].names
    counterpart = [
        names.index(n[:-2] + PAIRS[n[-2:]]) if n[-2:] in PAIRS else k for k, n in enumerate(names)
    ]
    print(
        "variant | cost | median err / H (side-free) | within 0.1 H | strict median | chance median"
    )
    for label, params in _variants().items():
        stacks = [
            F.prepare_rotations(p.image, p.mask, params=params, angle_step=None) for p in people
        ]
        feats = [
            F.extract_features(p.image, p.mask, role="query", params=params, rng=0)
            if query_masks
            else F.extract_features(
                p.image,
                None,
                role="query",
                params=params,
                rng=0,
                bbox=cv2.boundingRect(p.mask.astype(np.uint8)),
                scale=math.sqrt(p.mask.sum()),
            )
            for p in people
        ]
        for normalised in (True, False):
            errs, strict, chance = [], [], []
            for i, j in pairs:
                a, b, fb = people[i], people[j], feats[j]
                da = F.descriptors(stacks[i], a.joints)  # (J, D)
                cost = F.gb_costs(
                    da[None],
                    fb.descriptors,
                    np.tile(np.arange(len(fb)), (len(da), 1)),
                    normalised=normalised,
                )[0]
                best = fb.xy[np.argmin(cost, axis=1)]  # (J, 2)
                e_same = np.linalg.norm(best - b.joints, axis=1)
                e_other = np.linalg.norm(best - b.joints[counterpart], axis=1)
                errs.extend(np.minimum(e_same, e_other) / b.height)
                strict.extend(e_same / b.height)
                rand = fb.xy[gen.integers(len(fb), size=len(da))]
                chance.extend(np.linalg.norm(rand - b.joints, axis=1) / b.height)
            errs = np.asarray(errs)
            print(
                f"{label} | {'normalised L2' if normalised else 'L2'} | {np.median(errs):.3f} | "
                f"{np.mean(errs < 0.1):.2f} | {np.median(strict):.3f} | {np.median(chance):.3f}"
            )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default="extraction,costs,storage,retrieval")
    ap.add_argument("--pairs", type=int, default=300)
    args = ap.parse_args(argv)
    if not (TUD / "tud-arms.json").is_file():
        print(f"the shared TUD data is not at {TUD.resolve()}", file=sys.stderr)
        return 1
    want = set(args.only.split(","))
    people = load_tud()
    print(
        f"{len(people)} TUD people, person height median {statistics.median(p.height for p in people):.0f} px"
    )
    if "extraction" in want:
        bench_extraction(people)
    if "costs" in want:
        bench_costs(people)
    if "storage" in want:
        bench_storage(people)
    if "retrieval" in want:
        joint_retrieval(people, n_pairs=args.pairs)
        joint_retrieval(people, n_pairs=args.pairs, query_masks=False)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
