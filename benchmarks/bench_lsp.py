"""People in any pose: Leeds Sports Pose under the protocol of ``docs/evaluation.md``.

Run from the repository root (or anywhere)::

    python benchmarks/bench_lsp.py baselines                 # mean pose, best exemplar (labels only)
    python benchmarks/bench_lsp.py protocol --db LSP-DB      # report half, 501-1000 as queries
    python benchmarks/bench_lsp.py protocol --db LSP-DB --queries lsp-0001..lsp-0500 --step 3
    python benchmarks/bench_lsp.py curve --db LSP-DB --step 5  # + benchmarks/lsp-learning-curve.png
    python benchmarks/bench_lsp.py next --db LSP-DB --seeds 3  # label --next against random labels

The library is ``lsp/lsp-train.json`` imported with ``gbdb import coco`` (each silhouette
estimated by GrabCut from the labelled joints), into ``--db DIR`` when it holds nothing yet.
Each query is one image given the box of its labelled joints drawn 10 % larger on each side,
matched against the other 999 (its own image excluded). Errors are pixels over all 14 joints,
occluded ones included: side-swap invariant (the issue's figure), strict (sides as labelled),
and PCK at 0.2 of the torso (left shoulder to right hip).

- ``baselines``: from the labels alone, per half: the mean pose of the other 999 (each placed by
  its joints' box) put in the query's box, and the best single exemplar of the other 999 (or its
  mirror image) chosen with the truth and placed by the box: a floor no ranking of whole
  exemplars goes below.
- ``protocol``: ``gbdb.evaluate.evaluate`` on the chosen queries (every ``--step``-th); ``--set
  GROUP.FIELD=VALUE`` changes a match setting (``consensus.appearance_weight=0``).
- ``curve``: the same queries against libraries of the first 100, 250 and 500 images of the
  tuning half, and all 1000; the table, and a plot with matplotlib (``pip install -e
  '.[bench]'``).
- ``next``: per seed, a library of 50 random tuning-half images and a pool of 150 others; 25 of
  the pool are added by ``gbdb.pipeline.least_confident`` (``gbdb label --next``) or at
  random, and the queries are matched against each library.

Data: Leeds Sports Pose (S. Johnson, M. Everingham, BMVC 2010) from ``../shared/data``. The latest
figures are in ``benchmarks/README.md`` ("People in any pose").
"""

from __future__ import annotations

import os

# Pin every thread pool before numpy and OpenCV load their libraries: two workers on two cores.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
LSP = DATA / "lsp" / "lsp-train.json"
REPORT = "lsp-0501..lsp-1000"
TUNING = "lsp-0001..lsp-0500"


def name(k: int) -> str:
    """The sequence of LSP image ``k`` (1-based)."""
    return f"lsp-{k:04d}"


def labelled_poses():
    """(1000, 14, 2) joints in image order, the joint names, and each joint's mirror (the
    file's keypoints are the parse14 template's joints, in its order, as the import finds)."""
    from gbdb.skeleton import load_template

    doc = json.loads(LSP.read_text())
    names = doc["categories"][0]["keypoints"]
    skeleton = load_template("parse14")
    if list(skeleton.joints) != names:
        sys.exit("bench_lsp: the file's keypoints are not parse14's joints")
    anns = sorted(doc["annotations"], key=lambda a: a["image_id"])
    poses = np.array([np.reshape(a["keypoints"], (-1, 3))[:, :2] for a in anns], float)
    return poses, names, skeleton.mirror_permutation()


def side_swap_errors(pred: np.ndarray, truth: np.ndarray, mirror: np.ndarray) -> np.ndarray:
    """(..., J) errors under the better of the two side assignments of each pose."""
    plain = np.linalg.norm(pred - truth, axis=-1)
    swapped = np.linalg.norm(pred[..., mirror, :] - truth, axis=-1)
    better = plain.mean(-1, keepdims=True) <= swapped.mean(-1, keepdims=True)
    return np.where(better, plain, swapped)


def baselines() -> None:
    poses, names, mirror = labelled_poses()
    lo, size = poses.min(1), poses.max(1) - poses.min(1)
    unit = (poses - lo[:, None]) / size[:, None]
    flipped = unit[:, mirror].copy()
    flipped[..., 0] = 1.0 - flipped[..., 0]
    for half, queries in (("tuning (1-500)", range(500)), ("report (501-1000)", range(500, 1000))):
        mean_pose, best = [], []
        for q in queries:
            others = np.r_[0:q, q + 1 : len(poses)]
            placed_mean = lo[q] + unit[others].mean(0) * size[q]
            mean_pose.append(side_swap_errors(placed_mean, poses[q], mirror).mean())
            cands = np.concatenate([unit[others], flipped[others]]) * size[q] + lo[q]
            best.append(side_swap_errors(cands, poses[q], mirror).mean(-1).min())
        print(
            f"{half}: mean pose in the box {np.mean(mean_pose):.2f} px, best single exemplar "
            f"placed by the box {np.mean(best):.2f} px (mean person height "
            f"{size[list(queries), 1].mean():.0f} px)"
        )


def open_library(db: Path):
    from gbdb.formats.coco import import_coco
    from gbdb.store.database import init_database
    from gbdb.store.library import Library

    lib = Library(init_database(db))
    if lib.count() == 0:
        t = time.perf_counter()
        report = import_coco(lib, LSP)
        print(f"imported {len(report.added)} exemplars in {time.perf_counter() - t:.0f} s")
    return lib


def settings(changes: list[str]):
    from gbdb.params import override
    from gbdb.pipeline import settings_for

    params = settings_for("eval")
    for change in changes or []:
        key, _, value = change.partition("=")
        params = override(params, **{"match__" + key.replace(".", "__"): json.loads(value)})
    return params


def query_names(selection: str, step: int) -> list[str]:
    """Every ``step``-th sequence of a selection (a name or ``FIRST..LAST``) of LSP's."""
    from gbdb.sequences import expand_sequences

    return expand_sequences([selection], [name(k) for k in range(1, 1001)])[::step]


def run_protocol(lib, params, queries, workers: int, library=None):
    from gbdb.evaluate import EvalConfig, evaluate

    cfg = EvalConfig(
        all_others=True,
        foreground="box",
        side_swap=True,
        queries=queries,
        workers=workers,
        exemplar_sequences=library,
    )
    return evaluate(lib, cfg, params)


def summary(report) -> dict:
    rows = {r["group"]: r for r in report.table()}
    unanswered = sum(o.best_exemplar is None for o in report.outcomes)
    return {
        "queries": len(report.outcomes),
        "mean": rows["mean"]["mean"],
        "strict": rows["mean"]["strict"],
        "pck_torso": rows["mean"]["pck_torso"],
        "wrist": rows["wrist"]["mean"],
        "ankle": rows["ankle"]["mean"],
        "unanswered": unanswered,
        "seconds_per_query": report.seconds / max(len(report.outcomes), 1),
    }


def protocol(args) -> None:
    from gbdb.evaluate import format_table

    lib = open_library(args.db)
    report = run_protocol(
        lib, settings(args.set), query_names(args.queries, args.step), args.workers
    )
    s = summary(report)
    print(
        f"queries {args.queries} every {args.step}: {s['queries']}; settings {args.set or 'default'}"
    )
    print(format_table(report))
    print(
        f"mean {s['mean']:.2f} px, strict {s['strict']:.2f} px, PCK@0.2 torso {s['pck_torso']:.3f}, "
        f"{s['unanswered']} unanswered, {s['seconds_per_query']:.2f} s per query"
    )


def curve(args) -> None:
    lib = open_library(args.db)
    params = settings(args.set)
    queries = query_names(REPORT, args.step)
    rows = []
    for size in (100, 250, 500, 1000):
        library = None if size == 1000 else [f"{name(1)}..{name(size)}"]
        s = summary(run_protocol(lib, params, queries, args.workers, library))
        rows.append((size, s))
        print(
            f"library {size:>4}: mean {s['mean']:.2f} px, strict {s['strict']:.2f}, "
            f"PCK@0.2 torso {s['pck_torso']:.3f}, wrist {s['wrist']:.1f}, ankle {s['ankle']:.1f} "
            f"({s['queries']} queries, {s['seconds_per_query']:.2f} s each)",
            flush=True,
        )
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("(no plot: pip install -e '.[bench]' for matplotlib)")
        return
    sizes = [r[0] for r in rows]
    fig, left = plt.subplots(figsize=(6, 4), dpi=120)
    left.plot(sizes, [r[1]["mean"] for r in rows], "o-", label="mean error (side-swap)")
    left.plot(sizes, [r[1]["strict"] for r in rows], "s--", label="mean error (strict)")
    left.set_xscale("log")
    left.set_xticks(sizes, [str(s) for s in sizes])
    left.set_xlabel("exemplars in the library")
    left.set_ylabel("mean joint error (px)")
    right = left.twinx()
    right.plot(
        sizes, [r[1]["pck_torso"] for r in rows], "^:", color="tab:green", label="PCK@0.2 torso"
    )
    right.set_ylabel("PCK at 0.2 of the torso")
    right.set_ylim(0, 1)
    lines = left.get_legend_handles_labels()[0] + right.get_legend_handles_labels()[0]
    left.legend(lines, [ln.get_label() for ln in lines], loc="upper right", fontsize=8)
    left.set_title(f"LSP 501-1000 (every {args.step}th), box given", fontsize=10)
    fig.tight_layout()
    fig.savefig(args.out)
    print(f"wrote {args.out}")


def next_labels(args) -> None:
    from gbdb.pipeline import least_confident, settings_for

    lib = open_library(args.db)
    params = settings(args.set)
    by_name = {i.sequence: i.id for i in lib.list() if i.labelled}
    queries = query_names(REPORT, args.step)
    gains = []
    for seed in range(args.seeds):
        rng = np.random.default_rng(seed)
        tuning = rng.permutation(np.arange(1, 501))
        start, pool = tuning[:50], tuning[50:200]
        t = time.perf_counter()
        chosen = least_confident(
            lib,
            [by_name[name(k)] for k in pool],
            25,
            params=settings_for("suggest"),
            among=[by_name[name(k)] for k in start],
        )
        t_next = time.perf_counter() - t
        id_to_k = {by_name[name(k)]: k for k in pool}
        suggested = [id_to_k[e] for e, _, _ in chosen]
        randomly = list(rng.choice(pool, 25, replace=False))
        means = {}
        for how, added in (("suggested", suggested), ("random", randomly)):
            library = [name(k) for k in list(start) + list(added)]
            means[how] = summary(run_protocol(lib, params, queries, args.workers, library))["mean"]
        gains.append(means["random"] - means["suggested"])
        print(
            f"seed {seed}: 50 + 25 suggested {means['suggested']:.2f} px, 50 + 25 random "
            f"{means['random']:.2f} px (choosing took {t_next:.0f} s for 150)",
            flush=True,
        )
    print(
        f"suggested better by {np.mean(gains):.2f} px on average ({', '.join(f'{g:+.2f}' for g in gains)})"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("what", choices=["baselines", "protocol", "curve", "next"])
    ap.add_argument("--db", type=Path, help="the LSP database (imported there when empty)")
    ap.add_argument("--queries", default=REPORT, help="FIRST..LAST of the queries (protocol)")
    ap.add_argument("--step", type=int, default=1, help="every N-th query of the range")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--set", action="append", metavar="GROUP.FIELD=VALUE")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("lsp-learning-curve.png"))
    args = ap.parse_args()
    if not LSP.is_file():
        sys.exit(f"bench_lsp: the data is not at {LSP}")
    if args.what == "baselines":
        baselines()
        return
    if args.db is None:
        sys.exit("bench_lsp: give --db DIR (an LSP database, or an empty folder to import into)")
    {"protocol": protocol, "curve": curve, "next": next_labels}[args.what](args)


if __name__ == "__main__":
    main()
