"""Rank a database's exemplars against a query: a cheap prefilter, then the full match of the
top K in a process pool.

The prefilter scores each exemplar by how well its descriptors find any counterpart in the
query (the mean best-match cost), from the stored descriptors without opening an image. Results are independent of the number of workers: every
exemplar's match has its own seed.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gbdb import imageio
from gbdb.formats.labels import joints_array
from gbdb.matching.centres import row_centres
from gbdb.matching.consensus import PoseEstimate, combine, keep_inside
from gbdb.matching.match import Exemplar, MatchResult, Query, match_exemplar, unit_rows
from gbdb.params import DEFAULT, Params
from gbdb.prior import shape_code


@dataclass
class Ranking:
    """Matched exemplars, best (lowest cost) first.

    Attributes
    ----------
    results : list of MatchResult, ok ones sorted by cost, then the failed ones
    considered : int, exemplars in the database that could be matched (labelled)
    prefilter : list of (exemplar id, mirrored, descriptor distance) in prefilter order
    fully_matched : list of (exemplar id, mirrored) that got the full match
    estimate : PoseEstimate or None, the pose combined from the best matches
        (``params.match.consensus_k`` of them)
    """

    results: list[MatchResult]
    considered: int
    prefilter: list[tuple[int, bool, float]] = field(default_factory=list)
    fully_matched: list[tuple[int, bool]] = field(default_factory=list)
    estimate: PoseEstimate | None = None

    @property
    def best(self) -> MatchResult | None:
        return self.results[0] if self.results and self.results[0].ok else None


def mirror_exemplar(ex: Exemplar, width: int) -> Exemplar:
    """The exemplar flipped left-right: points, descriptors, joints and parts (sides swapped).

    Mirroring x maps a channel at orientation phi to pi - phi and a sampling direction a to
    pi - a, so the mirrored image's descriptors are a permutation of the stored ones.
    """
    from gbdb.features.mirror import mirror_descriptors

    f = ex.features
    xy = f.xy.copy()
    xy[:, 0] = width - xy[:, 0]
    feats = type(f)(xy, mirror_descriptors(f.descriptors), f.initial, f.scale, f.param_hash)
    skel = ex.skeleton
    joints = ex.joints.copy()
    joints[:, 0] = width - joints[:, 0]
    joints = joints[skel.mirror_permutation()]
    part_index = {p.name: k for k, p in enumerate(skel.parts)}
    perm = np.array([part_index[skel.mirror_part(p.name)] for p in skel.parts], np.int64)
    parts = np.where(ex.point_parts >= 0, perm[np.maximum(ex.point_parts, 0)], -1)
    return Exemplar(
        id=ex.id,
        skeleton=skel,
        joints=joints,
        features=feats,
        point_parts=parts.astype(np.int8),
        height=ex.height,
        mirrored=True,
        uid=ex.uid,
        sequence=ex.sequence,
        image_file=ex.image_file,
        mask_file=ex.mask_file,
        image_size=ex.image_size,
        box=None if ex.box is None else (width - ex.box[0] - ex.box[2], *ex.box[1:]),
        shape=None if ex.shape is None else ex.shape[:, ::-1].copy(),
        centres=None if ex.centres is None else width - ex.centres,
    )


class ExemplarSource:
    """Loads exemplars from a library for matching, with a cache (a worker keeps its own)."""

    def __init__(self, library) -> None:
        self.library = library
        self._cache: dict[tuple[int, bool], Exemplar] = {}
        self._skeletons: dict = {}

    def get(self, exemplar_id: int, mirrored: bool = False) -> Exemplar:
        key = (exemplar_id, mirrored)
        if key in self._cache:
            return self._cache[key]
        if mirrored:
            plain = self.get(exemplar_id, False)
            ex = mirror_exemplar(plain, plain.image_size[1])
        else:
            info = self.library.get(exemplar_id)
            skel = self._skeletons.get(info.template) or self.library.skeleton(info.template)
            self._skeletons[info.template] = skel
            feats, parts = self.library.load_features(info)
            mask = self.library.load_mask(info)
            box = imageio.mask_bbox(mask)
            jxy, _ = joints_array(info.joints, skel)
            ex = Exemplar(
                id=info.id,
                skeleton=skel,
                joints=jxy,
                features=feats,
                point_parts=parts,
                height=info.bbox[3],
                uid=info.uid,
                sequence=info.sequence,
                image_file=str(info.image_file),
                mask_file=str(info.mask_file),
                image_size=(info.height, info.width),
                box=box,
                shape=shape_code(mask),
                centres=None if box is None else row_centres(mask, box[3]),
            )
        if len(self._cache) > 4096:
            self._cache.clear()
        self._cache[key] = ex
        return ex


def pair_seed(base: int, exemplar_id: int, mirrored: bool) -> int:
    """A seed of its own for every (exemplar, side): results do not depend on the worker."""
    return (int(base) * 1_000_003 + exemplar_id * 2 + int(mirrored)) % (2**32)


# -- the worker pool -----------------------------------------------------------------------------
_WORKER: dict = {}


def _pin_threads() -> None:
    # One thread per worker: two workers on two cores, no oversubscription.
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    import cv2
    from threadpoolctl import threadpool_limits

    cv2.setNumThreads(1)
    threadpool_limits(1)


def _init_worker(db_root: str, url: str | None, params: Params) -> None:
    _pin_threads()
    from gbdb.store.database import Database
    from gbdb.store.library import Library

    lib = Library(Database(Path(db_root), url), params)
    _WORKER["source"] = ExemplarSource(lib)
    _WORKER["params"] = params


def _match_chunk(query: Query, items: list[tuple[int, bool]], seed: int, refine_name: str | None):
    source: ExemplarSource = _WORKER["source"]
    params: Params = _WORKER["params"]
    return _match_items(source, query, items, params, seed, refine_name)


def _refiner(name: str | None):
    if name is None:
        return None
    from gbdb.matching import refine

    return refine.refine_chains


def _one_blas_thread():
    """One BLAS thread while matching: a multi-threaded matrix product sums in another order,
    and the same match must give the same numbers in this process and in a worker."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1)


def _match_items(source, query, items, params, seed, refine_name):
    with _one_blas_thread():
        return _match_items_unlimited(source, query, items, params, seed, refine_name)


def _match_items_unlimited(source, query, items, params, seed, refine_name):
    refine = _refiner(refine_name)
    out = []
    for exemplar_id, mirrored in items:
        ex = source.get(exemplar_id, mirrored)
        out.append(
            match_exemplar(
                query, ex, params, rng=pair_seed(seed, exemplar_id, mirrored), refine=refine
            )
        )
    return out


class Matcher:
    """Matches queries against a library's exemplars, in this process or a pool of workers.

    Parameters
    ----------
    library : gbdb.store.library.Library
    params : Params
    workers : processes for the full matches (1: in this process)
    refine : name of the refinement to run ("chains") or None
    """

    def __init__(
        self, library, params: Params = DEFAULT, workers: int = 1, refine: str | None = None
    ):
        self.library = library
        self.params = params
        self.workers = max(1, int(workers))
        self.refine = refine
        self.source = ExemplarSource(library)
        self._pool: ProcessPoolExecutor | None = None

    def __enter__(self) -> Matcher:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def _get_pool(self) -> ProcessPoolExecutor:
        if self._pool is None:
            import multiprocessing as mp

            db = self.library.db
            self._pool = ProcessPoolExecutor(
                max_workers=self.workers,
                mp_context=mp.get_context("spawn"),
                initializer=_init_worker,
                initargs=(str(db.root), db.url, self.params),
            )
        return self._pool

    def prefilter(
        self,
        query: Query,
        exemplar_ids: list[int],
        top_k: int | None,
        progress: Callable[[int], None] | None = None,
    ) -> list[tuple[int, bool, float]]:
        """Exemplar (and mirrored) candidates by a coarse descriptor distance, closest first.

        The distance is the mean, over the exemplar's points, of the cost of its best query
        point: one matrix product per exemplar, about a fiftieth of a full match. (A histogram
        of point positions was tried first and ranked far worse: it cannot tell which way a
        person faces.)

        ``progress(n)`` is called before the n-th exemplar (0-based) is scored: reading the
        exemplars from the library, the first time, is most of a cold prefilter's time.
        """
        q_unit = unit_rows(query.features.descriptors)
        scored = []
        for n, eid in enumerate(exemplar_ids):
            if progress is not None:
                progress(n)
            sides = (False, True) if self.params.match.mirror else (False,)
            for mirrored in sides:
                ex = self.source.get(eid, mirrored)
                if ex.features.empty:
                    continue
                sim = unit_rows(ex.features.descriptors) @ q_unit.T
                best = np.sqrt(np.maximum(2.0 - 2.0 * sim.max(axis=1), 0.0))
                scored.append((eid, mirrored, float(best.mean())))
        scored.sort(key=lambda s: (s[2], s[0], s[1]))
        if top_k is not None:
            scored = scored[: max(1, top_k)]
        return scored

    def rank(
        self,
        query: Query,
        exemplar_ids: list[int],
        *,
        top_k: int | None = -1,
        seed: int = 0,
        progress: Callable[[int, int], None] | None = None,
    ) -> Ranking:
        """Prefilter, fully match the top K, and rank by cost.

        Parameters
        ----------
        exemplar_ids : the exemplars to consider (labelled ones)
        top_k : how many pass the prefilter; -1 for ``params.match.prefilter_top_k``, None for
            all.
        progress : called as ``progress(done, total)`` while the prefilter reads the exemplars
            (a step each) and as the full matches finish (a step each); ``total`` is their sum,
            first as expected and then, once the prefilter is done, as it turned out.
        """
        if top_k == -1:
            top_k = self.params.match.prefilter_top_k
        n_ids = len(exemplar_ids)
        sides = 2 if self.params.match.mirror else 1
        expected = n_ids + (n_ids * sides if top_k is None else min(max(1, top_k), n_ids * sides))
        step = None if progress is None else (lambda n: progress(n, expected))
        pre = self.prefilter(query, exemplar_ids, top_k, step)
        items = [(eid, mir) for eid, mir, _ in pre]
        total = n_ids + len(items)
        if progress is not None:
            progress(n_ids, total)
        in_process = self.workers == 1 or len(items) < 4
        if in_process and progress is None:
            results = _match_items(self.source, query, items, self.params, seed, self.refine)
        elif in_process:
            results = []
            with _one_blas_thread():
                for k, item in enumerate(items):
                    results += _match_items_unlimited(
                        self.source, query, [item], self.params, seed, self.refine
                    )
                    progress(n_ids + k + 1, total)
        else:
            pool = self._get_pool()
            n_chunks = min(len(items), self.workers * 3)
            chunks = [items[k::n_chunks] for k in range(n_chunks)]
            futures = [pool.submit(_match_chunk, query, c, seed, self.refine) for c in chunks]
            got = {}
            for chunk, fut in zip(chunks, futures, strict=True):
                for item, r in zip(chunk, fut.result(), strict=True):
                    got[item] = r
                if progress is not None:
                    progress(n_ids + len(got), total)
            results = [got[it] for it in items]
        results.sort(key=lambda r: (not r.ok, r.score, r.exemplar_id, r.mirrored))
        estimate = None
        if results and results[0].ok:
            skeleton = self.source.get(results[0].exemplar_id, results[0].mirrored).skeleton
            mp = self.params.match
            estimate = combine(
                results, skeleton, mp.consensus_k, query.height, decay=mp.consensus_decay
            )
            if estimate is not None and query.foreground == "mask":
                # Only a given silhouette bounds the joints: an estimated one (GrabCut,
                # background subtraction) may cut off the very limb (tud-arms with GrabCut
                # silhouettes: 9.06 -> 9.10 px when bounded by them).
                estimate.joints, estimate.moved_inside = keep_inside(estimate.joints, query.mask)
        return Ranking(
            results=results,
            considered=len(exemplar_ids),
            prefilter=pre,
            fully_matched=items,
            estimate=estimate,
        )
