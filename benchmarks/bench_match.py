"""Figures for the matcher: one query against one exemplar, and one query against the protocol's
exemplars on both cores.

Run from the repository root::

    python benchmarks/bench_match.py                      # both parts, the commands' pipeline
    python benchmarks/bench_match.py --only pair --refine none
    python benchmarks/bench_match.py --only query --queries 8 --db /tmp/tud-db

``pair``: 30 (query, exemplar) pairs of ``tud-arms.json`` (query i against exemplar i mod n of the
protocol's draw for it), median time of each stage of ``match_exemplar`` (``MatchResult.timings``),
with the query's features and the exemplar already loaded; OpenCV and BLAS pinned to one thread.
Target: at most 100 ms median (150 ms with the refinement, issue 5).

``query``: the protocol's draw for each query (``select_exemplars`` with ``EvalConfig()``: 8
frames of 7 other sequences, about 45 exemplars), wall time of ``prepare_query`` plus
``Matcher.rank`` at the default prefilter K, mirrored exemplars on, in a pool of two workers
(each pinned to one thread) that is kept across queries. The first query, which starts the pool
and fills the workers' exemplar caches, is reported apart. Interpreter start-up is not counted.
Target: at most 3 s.

Data: TUD Pedestrians, ``../shared/data/tud/tud-arms.json`` beside the checkout (Andriluka, Roth,
Schiele, CVPR 2008; arms relabelled), imported into a temporary database with
``gbdb.formats.coco.import_coco`` (or ``--db`` to reuse one). The latest figures are in
``benchmarks/README.md`` ("Matching speed").
"""

from __future__ import annotations

import os

# Pin every thread pool before numpy and OpenCV load their libraries (the pool's workers pin
# themselves in their initialiser).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from gbdb import pipeline  # noqa: E402

cv2.setNumThreads(1)

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
STAGES = ("costs", "seeding", "correspondence", "refinement", "deformation", "total")


def open_tud(db_dir: Path):
    """A library holding tud-arms.json: imported into ``db_dir`` unless it already is."""
    from gbdb.formats.coco import import_coco
    from gbdb.store.database import init_database
    from gbdb.store.library import Library

    lib = Library(init_database(db_dir))
    if lib.count() == 0:
        src = DATA / "tud" / "tud-arms.json"
        if not src.is_file():
            sys.exit(f"bench_match: the TUD data is not at {src.resolve()}")
        t = time.perf_counter()
        report = import_coco(lib, src)
        print(
            f"imported {len(report.added)} exemplars of tud-arms.json in "
            f"{time.perf_counter() - t:.1f} s ({len(report.refused)} refused)"
        )
    return lib


def protocol_draws(lib, n: int):
    """The first ``n`` labelled exemplars as queries, each with the protocol's exemplar ids."""
    from gbdb.evaluate import EvalConfig, select_exemplars

    cfg = EvalConfig()
    infos = [i for i in lib.list() if i.labelled]
    out = []
    for q in infos[:n]:
        # The same draw as gbdb.evaluate.evaluate makes for this query.
        rng = np.random.default_rng([cfg.seed, q.id])
        out.append((q, select_exemplars(q, infos, cfg, rng)))
    return out


def _ms(values) -> str:
    return f"{1000 * statistics.median(values):7.1f}"


def bench_pair(lib, n_pairs: int, params, mirrored: bool) -> None:
    """Median stage times of match_exemplar over ``n_pairs`` query-exemplar pairs."""
    from gbdb.matching.match import match_exemplar
    from gbdb.matching.retrieve import refinement
    from gbdb.pipeline import ExemplarSource, prepare_query

    refine = params.match.refine.mode
    refine_fn = refinement(params)
    prep, load, cpu, stages = [], [], [], {s: [] for s in STAGES}
    failures = 0
    for k, (q, ex_ids) in enumerate(protocol_draws(lib, n_pairs)):
        # A fresh source (no cache) so the load is timed cold, and a different exemplar of the
        # draw for each query so that the pairs are not all alike.
        source = ExemplarSource(lib)
        t = time.perf_counter()
        query = prepare_query(lib.load_image(q), mask=lib.load_mask(q), params=params)
        prep.append(time.perf_counter() - t)
        t = time.perf_counter()
        exemplar = source.get(ex_ids[k % len(ex_ids)], mirrored)
        load.append(time.perf_counter() - t)
        c = time.process_time()
        res = match_exemplar(query, exemplar, params, rng=0, refine=refine_fn)
        cpu.append(time.process_time() - c)
        if not res.ok:
            failures += 1
            continue
        for s in STAGES:
            stages[s].append(res.timings.get(s, 0.0))
    side = "mirrored" if mirrored else "as stored"
    print(f"\none query against one exemplar ({side}), refinement: {refine}")
    print(f"  pairs: {len(stages['total'])} (failed: {failures})")
    print(f"  query features (prepare_query, not in the total): {_ms(prep)} ms median")
    print(f"  exemplar load (catalog + HDF5{', mirror' if mirrored else ''}): {_ms(load)} ms")
    for s in STAGES:
        if any(stages[s]):
            lo, hi = (1000 * np.percentile(stages[s], p) for p in (10, 90))
            print(f"  {s:<15} {_ms(stages[s])} ms median  (10-90 %: {lo:.1f}-{hi:.1f})")
    # CPU time of this (single-threaded) process: what the wall time would be on an idle
    # core, nearly, when other jobs share the machine.
    print(f"  {'total, CPU time':<15} {_ms(cpu)} ms median")


def _cpu_of(pid: int) -> float:
    """CPU seconds (user + system) a process has used so far, from /proc (Linux)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _worker_cpu(matcher) -> dict[int, float]:
    # The pool's processes are private to concurrent.futures; a benchmark may peek, the
    # library must not. Empty when there is no pool (one worker).
    pool = getattr(matcher, "_pool", None)
    procs = getattr(pool, "_processes", None) or {}
    return {pid: _cpu_of(pid) for pid in procs}


def bench_query(lib, n_queries: int, params, workers: int, foreground: str = "mask") -> None:
    """Wall time of prepare_query + rank against the protocol's exemplars, pool kept.

    ``foreground="box"``: the query comes with a box only (its silhouette's, 10 % larger on
    each side) and GrabCut, guided by the library's shape prior (``gbdb.segmentation``), estimates
    the silhouette, as ``gbdb match --bbox`` does.
    """

    from gbdb.pipeline import Matcher, prepare_query
    from gbdb.segmentation.prior import drawn_box
    from gbdb.silhouette import mask_bbox

    draws = protocol_draws(lib, n_queries + 1)
    walls, counts, matched, idle = [], [], [], []
    print(
        f"\none query against the protocol's exemplars: {workers} worker(s), "
        f"refinement: {params.match.refine.mode}, "
        f"prefilter K: {params.match.ranking.prefilter_top_k}, "
        f"query foreground: {foreground}"
    )
    skel = lib.skeleton(lib.list()[0].template)
    with Matcher(lib, params, workers=workers) as matcher:
        for k, (q, ex_ids) in enumerate(draws):
            image, mask = lib.load_image(q), lib.load_mask(q)
            before = _worker_cpu(matcher)
            c0 = time.process_time()
            t0 = time.perf_counter()
            if foreground == "box":
                box = drawn_box(mask_bbox(mask))
                query = prepare_query(
                    image, bbox=box, prior=pipeline.shape_prior(lib), params=params
                )
            else:
                query = prepare_query(image, mask=mask, params=params)
            t1 = time.perf_counter()
            ranking = matcher.rank(query, ex_ids, skel)
            t2 = time.perf_counter()
            main_cpu = time.process_time() - c0
            after = _worker_cpu(matcher)
            # Other jobs may share the two cores, so wall times swing with the load.
            # The critical path on an idle machine: this process's CPU (features, prefilter,
            # sending the query) plus the busier worker's CPU (they run side by side).
            busiest = max((after[p] - before.get(p, 0.0) for p in after), default=0.0)
            critical = main_cpu + busiest
            if k == 0:
                print(
                    f"  first query (pool start and cold caches): {t2 - t0:.2f} s "
                    f"({len(ex_ids)} exemplars, {len(ranking.fully_matched)} fully matched)"
                )
                continue
            walls.append(t2 - t0)
            idle.append(critical)
            counts.append(len(ex_ids))
            matched.append(len(ranking.fully_matched))
            print(
                f"  query {q.id:>3}: {t2 - t0:5.2f} s wall, CPU critical path {critical:.2f} s "
                f"(main {main_cpu:.2f}, busier worker {busiest:.2f}; features "
                f"{1000 * (t1 - t0):.0f} ms), {len(ex_ids)} exemplars, "
                f"{len(ranking.fully_matched)} fully matched"
            )
    if walls:
        print(
            f"  median {statistics.median(walls):.2f} s wall (max {max(walls):.2f}), CPU critical "
            f"path median {statistics.median(idle):.2f} s, over {len(walls)} queries "
            f"(mean {np.mean(counts):.1f} exemplars, {np.mean(matched):.1f} fully matched; "
            f"load average now {os.getloadavg()[0]:.1f})"
        )


def main(argv: list[str] | None = None) -> None:
    from gbdb.params import override
    from gbdb.pipeline import settings_for

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default="pair,query", help="pair, query or both")
    ap.add_argument("--pairs", type=int, default=30)
    ap.add_argument("--queries", type=int, default=6, help="timed queries after the first")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--top-k", type=int, default=None, help="prefilter K (default: the settings')")
    ap.add_argument("--refine", default="chains", choices=["chains", "none"], help="refinement")
    ap.add_argument("--mirrored", action="store_true", help="pairs: the mirrored exemplar")
    ap.add_argument("--db", type=Path, help="database folder to reuse (imported if empty)")
    ap.add_argument(
        "--foreground", default="mask", choices=["mask", "box"], help="query: silhouette or box"
    )
    args = ap.parse_args(argv)
    changes = {"match__refine__mode": args.refine}
    if args.top_k is not None:
        changes["match__ranking__prefilter_top_k"] = args.top_k
    params = override(settings_for("match"), **changes)
    load = os.getloadavg()[0]
    print(f"load average {load:.1f} on {os.cpu_count()} cores")
    with tempfile.TemporaryDirectory(prefix="bench-match-") as tmp:
        lib = open_tud(args.db or Path(tmp) / "db")
        parts = set(args.only.split(","))
        if "pair" in parts:
            bench_pair(lib, args.pairs, params, args.mirrored)
        if "query" in parts:
            bench_query(lib, args.queries, params, args.workers, args.foreground)
        lib.db.dispose()


if __name__ == "__main__":  # the pool spawns interpreters that import this file
    main()
