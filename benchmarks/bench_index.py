"""Recall of the retrieval index: how many of a full match's best sides the index shortlists.

Run from the repository root (or anywhere)::

    python benchmarks/bench_index.py                          # tud-dev and LSP, 50 queries each
    python benchmarks/bench_index.py --data tud-dev --queries 20
    python benchmarks/bench_index.py --data lsp --queries 5 --refine none --db /tmp/lsp-db

Per data set a library is imported (or reused, ``--db DIR``; the LSP import estimates each
silhouette by GrabCut from the joints, about 0.7 s an exemplar), and ``--queries`` of its
exemplars, evenly spaced by id, are the queries:

- ``tud-dev`` (266 people, given silhouettes): each query prepared from its image with its own
  silhouette, its own sequence left out of the candidates (as ``gbdb eval`` does);
- ``lsp`` (1000 sports photographs): each query prepared from the box of its labelled joints
  drawn 10 % larger on each side (``gbdb.segmentation.prior.drawn_box``; GrabCut estimates the
  silhouette), its own image left out.

The ground truth of a query is the best ``--truth`` (15) exemplar sides by a full match of every
candidate side (``Matcher.rank`` with ``index_top_k`` and ``prefilter_top_k`` off, two workers):
the expensive part, so it is cached in ``--cache`` (a JSON file per data set and refinement) and
a rerun only matches the queries not in it. The same run gives the exact prefilter's order of
every side. Then, for each query, cheaply:

- ``index@K``: the share of the truth in the index's shortlist of K sides
  (``Matcher.shortlist`` with K sides, ``index_top_k`` or ``estimated_index_top_k`` as the
  query's silhouette is given or estimated), for K in ``--k`` (50, 100, 200, 400);
- ``exact prefilter 20``: the share in the exact prefilter's best ``prefilter_top_k`` (20) of
  every side: the sides fully matched before the index;
- ``both stages 20``: the share in the prefilter's best 20 of the index's shortlist at the
  default K: the sides fully matched now;
- ``index@K vs exact 20``: the share of the exact prefilter's 20 in the shortlist at the
  default K;
- the index search time (``Matcher.shortlist``: word costs, catalog rows, vector reads, one
  product), median over the queries.

Target (the retrieval index's issue): recall@K of the truth at least 0.95 at the default K.

Data: ``../shared/data`` beside the checkout: TUD Pedestrians ``tud/tud-dev.json`` (Andriluka,
Roth, Schiele, CVPR 2008) and Leeds Sports Pose ``lsp/lsp-train.json`` (Johnson, Everingham,
BMVC 2010). The latest figures are in ``benchmarks/README.md`` ("Retrieval index").
"""

from __future__ import annotations

import os

# Pin every thread pool before numpy and OpenCV load their libraries (the pool's workers pin
# themselves in their initialiser): two workers on two shared cores.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

cv2.setNumThreads(1)

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
FILES = {"tud-dev": DATA / "tud" / "tud-dev.json", "lsp": DATA / "lsp" / "lsp-train.json"}
SCRATCH = Path("/work/scratch-bench")


def open_library(data: str, db_dir: Path):
    """The library of ``data``: imported into ``db_dir`` unless it already holds exemplars."""
    from gbdb.formats.coco import import_coco
    from gbdb.store.database import init_database
    from gbdb.store.library import Library

    lib = Library(init_database(db_dir))
    if lib.count() == 0:
        src = FILES[data]
        if not src.is_file():
            sys.exit(f"bench_index: the data is not at {src}")
        t = time.perf_counter()
        report = import_coco(lib, src)
        print(
            f"imported {len(report.added)} exemplars of {src.name} in "
            f"{time.perf_counter() - t:.1f} s ({len(report.refused)} refused)"
        )
    # Whatever refresh an import left undone (a vocabulary or snapshot that was due): the
    # library as a user's would be at rest.
    lib.index.refresh(wait=True)
    return lib


def pick_queries(infos, n: int):
    """``n`` labelled exemplars evenly spaced by id."""
    infos = [i for i in infos if i.labelled]
    if n >= len(infos):
        return infos
    return [infos[int(k)] for k in np.linspace(0, len(infos) - 1, n).round()]


def seq_of(info) -> str:
    # As gbdb eval: an image without a sequence is its own.
    return info.sequence if info.sequence is not None else f"image:{info.id}"


def prepare(lib, data: str, info, params):
    """The query of one exemplar: its silhouette (tud-dev) or its joints' drawn box (LSP)."""
    from gbdb.pipeline import prepare_query
    from gbdb.segmentation.prior import drawn_box

    image = lib.load_image(info)
    if data == "tud-dev":
        return prepare_query(image, params=params, mask=lib.load_mask(info))
    xy = np.array([(j.x, j.y) for j in info.joints if j.x is not None], float)
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    box = drawn_box((lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1]))
    from gbdb.pipeline import shape_prior

    return prepare_query(image, params=params, bbox=box, prior=shape_prior(lib))


def ground_truth(lib, params, query, ids, skeleton, workers: int) -> dict:
    """Every candidate side fully matched and prefiltered exactly: the cache entry."""
    from gbdb import params as P
    from gbdb.pipeline import Matcher

    every = P.override(
        params, match__ranking__index_top_k=None, match__ranking__prefilter_top_k=None
    )
    t = time.perf_counter()
    with Matcher(lib, every, workers=workers) as m:
        ranking = m.rank(query, ids, skeleton)
    elapsed = time.perf_counter() - t
    return {
        "results": [
            [r.exemplar_id, bool(r.mirrored), float(r.score), bool(r.ok)] for r in ranking.results
        ],
        "prefilter": [[e, bool(s), float(d)] for e, s, d in ranking.prefilter],
        "seconds": elapsed,
        "sides": len(ranking.results),
    }


def recall(truth: set, got) -> float:
    return len(truth & set(got)) / max(len(truth), 1)


def run(data: str, args) -> list[str]:
    """One data set: ground truth (cached), then the recalls. Returns the table's rows."""
    from gbdb import params as P
    from gbdb.matching.retrieve import index_top_k, prefilter_items
    from gbdb.pipeline import Matcher, settings_for

    db_dir = Path(args.db) if args.db else SCRATCH / f"{data}-db"
    lib = open_library(data, db_dir)
    params = settings_for("match")
    if args.refine is not None:
        params = P.override(params, match__refine__mode=args.refine)
    ranking = params.match.ranking
    # Every query of a data set has the same kind of silhouette (tud-dev's given, LSP's
    # estimated from a box), so the default K, the matcher's own rule, is one per data set.
    default_k = None
    top_pre = ranking.prefilter_top_k
    infos = lib.list()
    labelled = [i for i in infos if i.labelled]
    queries = pick_queries(labelled, args.queries)
    cache_file = Path(args.cache) / f"index-truth-{data}-{params.match.refine.mode}.json"
    cache = json.loads(cache_file.read_text()) if cache_file.is_file() else {}
    vocab = lib.index.vocabulary()
    print(
        f"{data}: {len(labelled)} labelled exemplars, {len(queries)} queries, vocabulary "
        f"{'none' if vocab is None else len(vocab.words)} words, refinement "
        f"{params.match.refine.mode}, default K {ranking.index_top_k} (given silhouettes) / "
        f"{ranking.estimated_index_top_k} (estimated), prefilter {top_pre}"
    )
    per_k = {k: [] for k in args.k}
    exact20, both20, short_vs_exact, search_ms, truth_s, n_sides = [], [], [], [], [], []
    n_new = 0
    for qn, qi in enumerate(queries):
        ids = [c.id for c in labelled if seq_of(c) != seq_of(qi)]
        skeleton = lib.skeleton(qi.template)
        query = prepare(lib, data, qi, params)
        default_k = index_top_k(params, query)
        key = f"{qi.id}:{qi.uid}"
        if key not in cache:
            if n_new >= args.max_new:
                continue
            entry = ground_truth(lib, params, query, ids, skeleton, args.workers)
            cache[key] = entry
            n_new += 1
            cache_file.parent.mkdir(parents=True, exist_ok=True)
            tmp = cache_file.with_suffix(".tmp")
            tmp.write_text(json.dumps(cache))
            os.replace(tmp, cache_file)
            per = entry["seconds"] / max(entry["sides"], 1)
            print(
                f"  query {qn + 1}/{len(queries)} (exemplar {qi.id}): {entry['sides']} sides "
                f"fully matched in {entry['seconds']:.0f} s ({1000 * per:.0f} ms a side, "
                f"{args.workers} workers; load {os.getloadavg()[0]:.1f})",
                flush=True,
            )
        entry = cache[key]
        truth_s.append(entry["seconds"])
        n_sides.append(entry["sides"])
        ok = [(e, m) for e, m, _, good in entry["results"] if good]
        truth = set(ok[: args.truth])
        exact = [(e, m) for e, m, _ in entry["prefilter"]][:top_pre]
        exact20.append(recall(truth, exact))
        matcher = Matcher(lib, params)
        for k in args.k:
            pk = P.override(
                params, match__ranking__index_top_k=k, match__ranking__estimated_index_top_k=k
            )
            mk = Matcher(lib, pk, source=matcher.source)
            t = time.perf_counter()
            short = mk.shortlist(query, ids)
            dt = time.perf_counter() - t
            per_k[k].append(recall(truth, short))
            if k == default_k:
                search_ms.append(1000 * dt)
                short_vs_exact.append(recall(set(exact), short))
                pre = prefilter_items(query, matcher.source, short, params)
                both20.append(recall(truth, [(e, m) for e, m, _ in pre]))
        if default_k not in args.k:
            t = time.perf_counter()
            short = matcher.shortlist(query, ids)
            search_ms.append(1000 * (time.perf_counter() - t))
            short_vs_exact.append(recall(set(exact), short))
            pre = prefilter_items(query, matcher.source, short, params)
            both20.append(recall(truth, [(e, m) for e, m, _ in pre]))
    lib.db.dispose()
    n = len(exact20)
    if n == 0:
        return [f"| {data} | 0 queries with ground truth | |"]
    if n < len(queries):
        print(f"  {len(queries) - n} queries left without ground truth (--max-new)")

    def fmt(values):
        return f"{statistics.mean(values):.3f} (min {min(values):.2f})"

    rows = [
        f"| {data}: {n} queries, {min(n_sides)}-{max(n_sides)} candidate sides, "
        f"top {args.truth} | |"
    ]
    for k in args.k:
        mark = " (default)" if k == default_k else ""
        rows.append(f"| index@{k}{mark} | {fmt(per_k[k])} |")
    rows.append(f"| exact prefilter {top_pre} (before the index) | {fmt(exact20)} |")
    rows.append(f"| both stages: prefilter {top_pre} of index@{default_k} | {fmt(both20)} |")
    rows.append(f"| index@{default_k} vs exact prefilter {top_pre} | {fmt(short_vs_exact)} |")
    rows.append(
        f"| index search, median (max) | {statistics.median(search_ms):.1f} ms "
        f"({max(search_ms):.1f}) |"
    )
    rows.append(f"| ground truth per query, median | {statistics.median(truth_s):.0f} s |")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default="tud-dev,lsp", help="comma-separated: tud-dev, lsp")
    ap.add_argument("--queries", type=int, default=50, metavar="N")
    ap.add_argument("--db", help="the library's folder (one data set); built there if empty")
    ap.add_argument("--refine", choices=["none", "chains"], help="refinement (default: as shipped)")
    ap.add_argument("--truth", type=int, default=15, help="best sides of the full match")
    ap.add_argument("--k", default="50,100,200,400", help="shortlist sizes")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cache", default=str(SCRATCH), help="folder of the ground truth JSON")
    ap.add_argument(
        "--max-new",
        type=int,
        default=10**9,
        metavar="N",
        help="compute at most N new ground truths this run (the rest: from the cache only)",
    )
    args = ap.parse_args()
    args.k = [int(k) for k in args.k.split(",")]
    names = [d.strip() for d in args.data.split(",") if d.strip()]
    if args.db and len(names) != 1:
        sys.exit("bench_index: --db names one data set's library")
    print(f"load {os.getloadavg()[0]:.1f} {os.getloadavg()[1]:.1f} {os.getloadavg()[2]:.1f}")
    rows = []
    for data in names:
        rows += run(data, args)
    print("\n| recall of the full match's best sides (mean over queries) | figure |")
    print("|---|---|")
    print("\n".join(rows))
    print(f"load {os.getloadavg()[0]:.1f} {os.getloadavg()[1]:.1f} {os.getloadavg()[2]:.1f}")


if __name__ == "__main__":
    main()
