"""Figures for the chain-wise refinement with per-part rotation (Chen et al. 3.3.2).

Run from the repository root (one core: OpenCV and BLAS are pinned to one thread)::

    python benchmarks/bench_refine.py                      # pairs: time and error
    python benchmarks/bench_refine.py --pairs 60 --set match.refine.rotation_window_deg=60
    python benchmarks/bench_refine.py --eval 100 --workers 2   # the protocol, both ways

``--pairs``: random (query, exemplar) pairs of people from different sequences of
``tud/tud-arms.json`` (TUD Pedestrians, Andriluka, Roth, Schiele, CVPR 2008; arms relabelled by a
third party), each exemplar matched plain and mirrored and the lower cost kept, as the ranking
would; every pair is matched with ``refine=None``, with ``refine=refine_chains``, and with the
refinement not given the global IQP's labels ("no-global", what it would do if match_exemplar
skipped that IQP when refining). It prints
the mean joint error per joint group (side-swap invariant: TUD's ``_a``/``_b`` are arbitrary),
the median time per match in total and of the refinement with its parts, and the angles found.

``--eval``: the evaluation protocol (``gbdb.evaluate``) on that many queries, without and with
refinement (``match.refine.mode`` "none", then "chains"). ``--data tud-dev`` uses the tud-dev
images of sequences outside tud-arms (the tuning split). The database is imported into a temporary
folder unless ``--db`` names one.

``--set`` changes one setting by its dotted path in :class:`gbdb.params.Params`, the value read as
a Python literal (``--set match.refine.keep_trials=None --set match.iqp.alpha=0.4``).
"""

from __future__ import annotations

import os

# Pin every thread pool before numpy and OpenCV load their libraries.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import math  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from gbdb.errors import InputError  # noqa: E402
from gbdb.evaluate import EvalConfig, evaluate, format_table, joint_groups, score_joints  # noqa: E402
from gbdb.formats.coco import import_coco  # noqa: E402
from gbdb.joints import joints_array  # noqa: E402
from gbdb.matching import refine as R  # noqa: E402
from gbdb.matching.match import match_exemplar  # noqa: E402
from gbdb.params import DEFAULT, Params, override  # noqa: E402
from gbdb.pipeline import ExemplarSource, prepare_query  # noqa: E402
from gbdb.store.database import init_database  # noqa: E402
from gbdb.store.library import Library  # noqa: E402

cv2.setNumThreads(1)

TUD = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "tud"


def with_settings(settings: list[str]) -> Params:
    """Params with ``dotted.path=value`` overrides (``match.refine.rotation_window_deg=60``;
    values parsed as Python literals, else kept as text)."""
    import ast

    changes = {}
    for item in settings:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise SystemExit(f"bench_refine: --set {item!r} is not path=value")
        try:
            value = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            value = text
        changes[key.strip().replace(".", "__")] = value
    try:
        return override(DEFAULT, **changes)
    except InputError as exc:
        raise SystemExit(f"bench_refine: --set: {exc}") from exc


def open_library(data: str, db: str | None) -> Library:
    root = Path(db) if db else Path(tempfile.mkdtemp(prefix="gbdb-bench-refine-")) / "db"
    fresh = not (root.exists() and any(root.iterdir()))
    library = Library(init_database(root))
    if fresh:
        t = time.perf_counter()
        import_coco(library, TUD / f"{data}.json")
        print(f"imported {data} into {root} in {time.perf_counter() - t:.0f} s")
    return library


def tuning_ids(library: Library) -> list[int]:
    """tud-dev images whose sequences are not in tud-arms (the split to tune on)."""
    import json

    meta = json.loads((TUD / "tud-arms.json").read_text())
    arms = {im.get("sequence") for im in meta["images"]}
    return [i.id for i in library.list() if i.labelled and i.sequence not in arms]


def bench_pairs(library: Library, params: Params, n_pairs: int, seed: int, ids) -> None:
    infos = [i for i in library.list() if i.labelled and (ids is None or i.id in ids)]
    everyone = [i for i in library.list() if i.labelled]
    skel = library.skeleton(infos[0].template)
    source = ExemplarSource(library)
    rng = np.random.default_rng(seed)
    variants = ("none", "chains", "no-global")
    errors: dict[str, list[np.ndarray]] = {v: [] for v in variants}
    totals: dict[str, list[float]] = {v: [] for v in variants}
    cpu: dict[str, list[float]] = {v: [] for v in variants}
    corr: list[float] = []
    parts: dict[str, list[float]] = {}
    angles: dict[str, list[float]] = {}
    queries = {}
    for k in range(n_pairs):
        while True:
            q = infos[rng.integers(len(infos))]
            e = everyone[rng.integers(len(everyone))]
            if q.sequence != e.sequence:
                break
        if q.id not in queries:
            queries[q.id] = prepare_query(
                library.load_image(q), mask=library.load_mask(q), params=params
            )
        query = queries[q.id]
        truth, vis = joints_array(q.joints, skel)
        truth = np.where((vis > 0)[:, None], truth, np.nan)
        for name in variants:
            results = []
            for mirrored in (False, True):
                ex = source.get(e.id, mirrored)
                timings: dict[str, float] = {}

                def hook(ctx, timings=timings, name=name):
                    if name == "no-global":
                        # What the refinement gives when the global IQP's labels are not
                        # there (the proposed hook change: skip that IQP when refining).
                        ctx = {**ctx, "labels": None}
                    labels, cand, rot, res, _ = R.refine_details(ctx, timings)
                    return labels, cand, rot, res

                c0 = time.process_time()
                r = match_exemplar(
                    query, ex, params, rng=k, refine=None if name == "none" else hook
                )
                cpu[name].append(time.process_time() - c0)
                if name == "chains":
                    for key, v in timings.items():
                        parts.setdefault(key, []).append(v)
                    parts.setdefault("refinement", []).append(r.timings["refinement"])
                if name == "none":
                    corr.append(r.timings["correspondence"])
                totals[name].append(r.timings["total"])
                results.append(r)
            best = min(results, key=lambda r: r.cost)
            errors[name].append(score_joints(best.joints, truth, skel, not skel.true_sides)[0])
            if name == "chains":
                for part, theta in best.part_rotations.items():
                    angles.setdefault(part, []).append(math.degrees(theta))
    groups = joint_groups(skel)
    print(f"{n_pairs} pairs, {len(queries)} queries; px, side-swap invariant")
    print(f"{'refine':<8}" + "".join(f"{g:>9}" for g in groups) + f"{'mean':>9}")
    for name, errs in errors.items():
        e = np.array(errs)
        cells = "".join(f"{np.nanmean(e[:, cols]):>9.2f}" for cols in groups.values())
        print(f"{name:<8}{cells}{np.nanmean(e):>9.2f}")
    diff = np.nanmean(np.array(errors["chains"]) - np.array(errors["none"]), axis=1)
    # Pairs with no scorable joint give all-NaN rows; count only the others.
    diff = diff[np.isfinite(diff)]
    print(
        f"per pair: chains better by > 0.5 px in {(diff < -0.5).sum()}, worse in "
        f"{(diff > 0.5).sum()} of {len(diff)}"
    )
    print("median ms per match (each side), wall and CPU:")
    for name, t in totals.items():
        print(
            f"  total, {name:<18} {1e3 * statistics.median(t):7.1f} "
            f"{1e3 * statistics.median(cpu[name]):7.1f}"
        )
    print(f"  global IQP step (none)    {1e3 * statistics.median(corr):7.1f}")
    print("  of the refinement (chains):")
    for key, t in parts.items():
        print(f"  {key:<22} {1e3 * statistics.median(t):7.1f}")
    print("angles found (best side), mean |deg| and share non-zero:")
    for part, a in angles.items():
        a = np.abs(a)
        print(f"  {part:<14} {a.mean():6.1f} {np.mean(a > 0):6.2f}")


def bench_eval(library, params, n_queries, workers, ids) -> None:
    if ids is not None:
        ids = ids[:: max(1, len(ids) // n_queries)][:n_queries]
    for refine in ("none", "chains"):
        cfg = EvalConfig(
            workers=workers,
            max_queries=None if ids else n_queries,
            query_ids=ids,
        )
        t = time.perf_counter()
        report = evaluate(library, cfg, override(params, match__refine__mode=refine))
        seconds = [o.seconds for o in report.outcomes]
        print(
            f"\nrefine={refine}: {len(report.outcomes)} queries in {time.perf_counter() - t:.0f} s, "
            f"median {statistics.median(seconds):.2f} s per query ({workers} workers)"
        )
        print(format_table(report))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=40, help="pairs to match (0: none)")
    ap.add_argument("--eval", type=int, default=0, help="queries of the protocol (0: none)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--data", default="tud-arms", choices=("tud-arms", "tud-dev"))
    ap.add_argument("--db", default=None, help="database folder (imported if empty)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--set", action="append", default=[], help="e.g. match.refine.keep_trials=2")
    args = ap.parse_args()
    params = with_settings(args.set)
    library = open_library(args.data, args.db)
    ids = tuning_ids(library) if args.data == "tud-dev" else None
    print(f"load average at start: {os.getloadavg()[0]:.1f}")
    if args.pairs:
        bench_pairs(library, params, args.pairs, args.seed, ids)
    if args.eval:
        bench_eval(library, params, args.eval, args.workers, ids)
    print(f"load average at end: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
