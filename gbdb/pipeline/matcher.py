"""Matching a query against a library: exemplars loaded once, full matches in this process or a
pool of worker processes, the ranking and its estimate.

:class:`Matcher` owns the exemplar loader (``gbdb.pipeline.exemplars``) and the pool; the matching
itself is ``gbdb.matching.retrieve``'s, on the exemplars the loader hands it.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gbdb.errors import InputError
from gbdb.matching.consensus import PoseEstimate
from gbdb.matching.match import MatchResult, Query
from gbdb.matching.retrieve import (
    INDEX_RERANK,
    Ranking,
    best_scored,
    index_shortlist,
    index_top_k,
    match_items,
    query_coarse_shapes,
    rank_results,
    score_items,
    sides,
    word_costs,
)
from gbdb.params import Params
from gbdb.pipeline.appearance import appearance_members
from gbdb.pipeline.exemplars import ExemplarSource
from gbdb.pipeline.library import shape_prior
from gbdb.pipeline.looks import joint_looks
from gbdb.pipeline.query import prepare_query
from gbdb.skeleton import Skeleton

#: Fewer full matches than this run in this process: starting a pool costs more than they do.
POOL_MIN_ITEMS = 4
#: From this many shortlisted exemplars the pool's workers also prefilter them, each reading
#: and scoring its share (reading them is most of the prefilter's time).
POOL_MIN_PREFILTER = 32

# -- the worker pool -----------------------------------------------------------------------------
_WORKER: dict = {}


def _pin_threads(opencv: bool = True) -> None:
    # One thread per worker: two workers on two cores, no oversubscription.
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    from threadpoolctl import threadpool_limits

    if opencv:
        import cv2

        cv2.setNumThreads(1)
    threadpool_limits(1)


def _init_worker(db_root: str, url: str | None, params: Params) -> None:
    """A spawned or fork-server worker: its own catalog connection and exemplar cache."""
    _pin_threads()
    from gbdb.store.database import Database
    from gbdb.store.library import Library

    _WORKER["source"] = ExemplarSource(Library(Database(Path(db_root), url), params))
    _WORKER["params"] = params


def _init_forked(params: Params) -> None:
    """A forked worker: it starts with the parent's modules and exemplar cache (what the
    prefilter just read), so the first full matches read nothing again. The catalog's pooled
    connections belong to the parent; the worker opens its own when it needs one."""
    # OpenCV is already on one thread: the parent forked with its thread pool stopped (a pool's
    # threads do not survive a fork, and asking a forked copy to resize it waits forever).
    _pin_threads(opencv=False)
    _WORKER["source"] = _WORKER.pop("fork_source")
    _WORKER["source"].library.db.engine.dispose(close=False)
    _WORKER["params"] = params


def _match_chunk(
    query: Query, items: list[tuple[int, bool]], seed: int, infos: list
) -> list[MatchResult]:
    # The parent's catalog entries: a worker that outlives a save of labels (the label
    # page's) reloads what changed instead of matching stale joints, and reads no entry itself.
    _WORKER["source"].adopt(infos)
    return match_items(_WORKER["source"], query, items, _WORKER["params"], seed)


def _score_chunk(query: Query, items: list[tuple[int, bool]], files: dict) -> list:
    # The parent's reading of the current descriptor files: the worker reads no catalog.
    _WORKER["source"].know_files(files)
    return score_items(query, _WORKER["source"], items)


class Matcher:
    """Matches queries against a library's exemplars, in this process or a pool of workers.

    Parameters
    ----------
    library : gbdb.store.library.Library
    params : Params (the refinement, prefilter and mirroring among them)
    workers : processes for the full matches (1: in this process)
    source : the exemplar loader of this process; a fresh :class:`ExemplarSource` by default
    start_method : how the pool's workers start: "fork" (the default where there is one:
        they inherit this process's modules and loaded exemplars), or "forkserver" for a
        process with threads of its own (the label server), where forking is unsafe
    """

    def __init__(
        self,
        library,
        params: Params,
        workers: int = 1,
        source: ExemplarSource | None = None,
        start_method: str | None = None,
    ):
        if workers < 1:
            raise InputError(f"workers must be at least 1, got {workers}")
        self.library = library
        self.params = params
        self.workers = int(workers)
        self.source = source if source is not None else ExemplarSource(library)
        self.start_method = start_method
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

            method = self.start_method
            if method is None:
                method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
            if method == "fork":
                # Forking skips a second second of imports per worker and hands each worker
                # the exemplars already loaded. The pool forks all its workers at the first
                # submit, from this single-threaded moment of the matching.
                _WORKER["fork_source"] = self.source
                self._pool = ProcessPoolExecutor(
                    max_workers=self.workers,
                    mp_context=mp.get_context("fork"),
                    initializer=_init_forked,
                    initargs=(self.params,),
                )
            else:
                db = self.library.db
                ctx = mp.get_context(method)
                if method == "forkserver":
                    # Workers fork from a server that has imported the matcher once.
                    ctx.set_forkserver_preload(["gbdb.pipeline.matcher"])
                self._pool = ProcessPoolExecutor(
                    max_workers=self.workers,
                    mp_context=ctx,
                    initializer=_init_worker,
                    initargs=(str(db.root), db.url, self.params),
                )
        return self._pool

    def rank(
        self,
        query: Query,
        exemplar_ids: list[int],
        skeleton: Skeleton,
        *,
        seed: int = 0,
        progress: Callable[[int, int], None] | None = None,
        index_rows: np.ndarray | None = None,
        looks_from: list[int] | None = None,
    ) -> Ranking:
        """Prefilter, fully match the best sides, rank them and combine the head.

        Parameters
        ----------
        query : Query
        exemplar_ids : the candidates (labelled exemplars of ``skeleton``'s template)
        skeleton : their template
        seed : base seed of the per-(exemplar, side) seeds
        progress : called as ``progress(done, total)`` while the prefilter scores the
            shortlisted sides (a step each) and as the full matches finish (a step each);
            ``total`` is their sum, first as expected and then, once the prefilter is done, as
            it turned out
        index_rows : (M,) int, each candidate's current descriptor set row (-1 for none) as
            read with the candidates (``ExemplarSummary.descriptor_row``), so the index needs
            no catalog query of its own (0.1-0.2 s at 100,000); read here when None
        looks_from : the exemplars a box query's joint models learn from
            (``gbdb.pipeline.looks``): by default the candidates; an evaluation gives those
            outside the query's fold
        """
        if index_rows is None and self._wants_appearance(query, exemplar_ids):
            # Read once for both the index's shortlist and the appearance neighbours.
            index_rows = self.library.descriptor_rows_of(np.asarray(list(exemplar_ids), np.int64))
        items = self.shortlist(query, exemplar_ids, index_rows)
        # The prefilter reads only descriptors, from the files the catalog names now; the
        # catalog entries are read for the few sides matched in full.
        self.source.know_files(self.library.descriptor_files_of(eid for eid, _ in items))
        top_k = self.params.match.ranking.prefilter_top_k
        n_pre = len({eid for eid, _ in items})
        expected = n_pre + (len(items) if top_k is None else min(top_k, len(items)))
        step = None if progress is None else (lambda n: progress(n, expected))
        pre = best_scored(self._score(query, items, n_pre, step), self.params)
        items = [(eid, mir) for eid, mir, _ in pre]
        self.source.preload(eid for eid, _ in items)
        total = n_pre + len(items)
        if progress is not None:
            progress(n_pre, total)
        step = None if progress is None else (lambda k: progress(n_pre + k, total))
        results = self._match(query, items, seed, step)
        extra = self._appearance(query, exemplar_ids, skeleton, index_rows)
        looks = None
        if query.foreground == "box" and self.params.match.consensus.look_scale > 0:
            teachers = exemplar_ids if looks_from is None else looks_from
            looks = joint_looks(self.library, teachers, skeleton)
        return rank_results(
            query,
            results,
            skeleton,
            self.params,
            considered=len(exemplar_ids),
            prefiltered=pre,
            extra=None if extra is None else (extra.members, extra.joints),
            looks=looks,
        )

    def _wants_appearance(self, query: Query, exemplar_ids) -> bool:
        """Whether the query's estimate takes appearance neighbours: a box query, with a vote."""
        cp = self.params.match.consensus
        return query.foreground == "box" and cp.appearance_weight > 0 and len(exemplar_ids) > 0

    def _appearance(self, query: Query, exemplar_ids, skeleton: Skeleton, index_rows):
        """A box query's appearance neighbours (``gbdb.pipeline.appearance``), or None for
        other queries or when they have no vote."""
        if not self._wants_appearance(query, exemplar_ids):
            return None
        return appearance_members(
            self.library,
            query,
            np.asarray(list(exemplar_ids), np.int64),
            np.asarray(index_rows, np.int64),
            skeleton,
            self.params.match.consensus.appearance_k,
            self.params.segmentation.box_margin,
        )

    def _score(self, query: Query, items, n_exemplars: int, step) -> list:
        """The prefilter's distance of every shortlisted side, here or shared by the workers
        (each reads and scores its share of the exemplars); ``step(n)`` per exemplar scored."""
        if self.workers == 1 or n_exemplars < POOL_MIN_PREFILTER:
            return score_items(query, self.source, items, step)
        by_id: dict[int, list] = {}
        for item in items:
            by_id.setdefault(item[0], []).append(item)
        ids = list(by_id)
        n_chunks = self.workers * 2
        chunks = [[it for e in ids[k::n_chunks] for it in by_id[e]] for k in range(n_chunks)]
        scored, done = [], 0
        for chunk, got in self._in_pool(_score_chunk, query, chunks, handover=self.source.files):
            scored += got
            done += len({e for e, _ in chunk})
            if step is not None:
                step(done)
        return scored

    def _match(self, query: Query, items, seed: int, step) -> list[MatchResult]:
        """The full match of each side, in order, here or in the workers; ``step(k)`` after
        the k-th."""
        if self.workers == 1 or len(items) < POOL_MIN_ITEMS:
            return match_items(self.source, query, items, self.params, seed, step)
        n_chunks = min(len(items), self.workers * 3)
        chunks = [items[k::n_chunks] for k in range(n_chunks)]
        got = {}
        for chunk, results in self._in_pool(_match_chunk, query, chunks, seed):
            got.update(zip(chunk, results, strict=True))
            if step is not None:
                step(len(got))
        return [got[it] for it in items]

    def _in_pool(self, task, query: Query, chunks: list[list], *extra, handover=None):
        """``task(query, chunk, *extra, handed)`` for each chunk in the pool, ``handed`` being
        ``handover(exemplar ids)`` (by default the catalog entries of the chunk's exemplars);
        yields (chunk, result) in chunk order."""
        handover = handover or self.source.infos
        args = [(query, c, *extra, handover({e for e, _ in c})) for c in chunks]
        futures = self._submit(self._get_pool(), args, task)
        for chunk, fut in zip(chunks, futures, strict=True):
            yield chunk, fut.result()

    def _submit(self, pool: ProcessPoolExecutor, args: list[tuple], task) -> list:
        """Submit the chunks; a fork pool forks its workers at the first submit, with OpenCV's
        thread pool stopped for the moment (its threads would not exist in the children)."""
        if pool._mp_context.get_start_method() != "fork":
            return [pool.submit(task, *a) for a in args]
        import cv2

        threads = cv2.getNumThreads()
        cv2.setNumThreads(1)
        try:
            return [pool.submit(task, *a) for a in args]
        finally:
            cv2.setNumThreads(threads)

    def shortlist(
        self, query: Query, exemplar_ids: list[int], index_rows: np.ndarray | None = None
    ) -> list[tuple[int, bool]]:
        """The exemplar sides the prefilter scores: every side when there are no more than
        K (``matching.retrieve.index_top_k``: the query's silhouette given or estimated), else
        the index's best K (scored exactly among the ``INDEX_RERANK`` times as many its
        projection ranks best) plus every side of the
        candidates the index does not hold yet (so an index behind the catalog costs time,
        never an answer).

        Returns
        -------
        list of (exemplar id, mirrored)
        """
        ranking = self.params.match.ranking
        mirrored = sides(self.params)
        k = index_top_k(self.params, query)
        vocab = (
            None
            if k is None or len(exemplar_ids) * len(mirrored) <= k
            else self.library.index.vocabulary()
        )
        if vocab is None:
            return [(eid, m) for eid in exemplar_ids for m in mirrored]
        ids = np.asarray(exemplar_ids, np.int64)
        rows = (
            self.library.descriptor_rows_of(ids)
            if index_rows is None
            else np.asarray(index_rows, np.int64)
        )
        found, scores = self.library.index.scores(
            rows,
            word_costs(query, vocab.words),
            query_coarse_shapes(query),
            ranking.index_shape_weight,
            best=INDEX_RERANK * k,
        )
        short = index_shortlist(ids[found], scores, self.params, k)
        missing = [(int(e), m) for e in ids[~found] for m in mirrored]
        return short + missing


@dataclass
class MatchRun:
    """One query matched against a set of exemplars.

    Attributes
    ----------
    name : str, what the query is called in reports (usually its file name)
    query : Query
    ranking : Ranking
    skeleton : Skeleton, the template of every exemplar considered
    timings : dict of str to float, seconds: ``query`` (foreground and features), ``ranking``
        (prefilter and full matches), ``total``
    """

    name: str
    query: Query
    ranking: Ranking
    skeleton: Skeleton
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def best(self) -> MatchResult | None:
        return self.ranking.best

    @property
    def estimate(self) -> PoseEstimate | None:
        """The pose combined from the best matches (``gbdb.matching.consensus``)."""
        return self.ranking.estimate


def estimate_pose(
    matcher: Matcher,
    image: np.ndarray,
    exemplar_ids: list[int],
    skeleton: Skeleton,
    *,
    name: str = "query",
    mask: np.ndarray | None = None,
    background: np.ndarray | None = None,
    bbox: tuple[float, float, float, float] | None = None,
    prior=None,
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
    index_rows: np.ndarray | None = None,
    box_detected: bool = False,
) -> MatchRun:
    """A person's pose in an image: the query prepared, the exemplars ranked, the estimate.

    Parameters
    ----------
    matcher : Matcher (its library, settings and pool)
    image : (H, W, 3) uint8 RGB
    exemplar_ids : the candidates
    skeleton : their template
    name : what the query is called in reports
    mask, background, bbox : the query's foreground, as in :func:`prepare_query`
    prior : ShapePrior that guides GrabCut for a box; by default the library's
        (:func:`gbdb.pipeline.shape_prior`) when only a box is given
    seed : seed of the sampling and the per-exemplar RANSAC seeds
    progress : called with (done, total) as full matches finish
    index_rows : as in :meth:`Matcher.rank`
    box_detected : ``bbox`` came from the person detector (:func:`prepare_query`)

    Returns
    -------
    MatchRun

    Raises
    ------
    InputError
        The foreground is empty or the image has no edges.
    """
    t0 = time.perf_counter()
    if prior is None and bbox is not None and mask is None and background is None:
        prior = shape_prior(matcher.library)
    query = prepare_query(
        image,
        params=matcher.params,
        mask=mask,
        background=background,
        bbox=bbox,
        prior=prior,
        rng=seed,
        box_detected=box_detected,
    )
    t1 = time.perf_counter()
    ranking = matcher.rank(
        query, exemplar_ids, skeleton, seed=seed, progress=progress, index_rows=index_rows
    )
    t2 = time.perf_counter()
    return MatchRun(
        name=name,
        query=query,
        ranking=ranking,
        skeleton=skeleton,
        timings={"query": t1 - t0, "ranking": t2 - t1, "total": t2 - t0},
    )
