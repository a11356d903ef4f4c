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
from gbdb.matching.retrieve import Ranking, match_items, prefilter, rank_results
from gbdb.params import Params
from gbdb.pipeline.exemplars import ExemplarSource
from gbdb.pipeline.library import shape_prior
from gbdb.pipeline.query import prepare_query
from gbdb.skeleton import Skeleton

#: Fewer full matches than this run in this process: starting a pool costs more than they do.
POOL_MIN_ITEMS = 4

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

    _WORKER["source"] = ExemplarSource(Library(Database(Path(db_root), url), params))
    _WORKER["params"] = params


def _match_chunk(query: Query, items: list[tuple[int, bool]], seed: int) -> list[MatchResult]:
    return match_items(_WORKER["source"], query, items, _WORKER["params"], seed)


class Matcher:
    """Matches queries against a library's exemplars, in this process or a pool of workers.

    Parameters
    ----------
    library : gbdb.store.library.Library
    params : Params (the refinement, prefilter and mirroring among them)
    workers : processes for the full matches (1: in this process)
    source : the exemplar loader of this process; a fresh :class:`ExemplarSource` by default
    """

    def __init__(
        self, library, params: Params, workers: int = 1, source: ExemplarSource | None = None
    ):
        if workers < 1:
            raise InputError(f"workers must be at least 1, got {workers}")
        self.library = library
        self.params = params
        self.workers = int(workers)
        self.source = source if source is not None else ExemplarSource(library)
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

    def rank(
        self,
        query: Query,
        exemplar_ids: list[int],
        skeleton: Skeleton,
        *,
        seed: int = 0,
        progress: Callable[[int, int], None] | None = None,
    ) -> Ranking:
        """Prefilter, fully match the best sides, rank them and combine the head.

        Parameters
        ----------
        query : Query
        exemplar_ids : the candidates (labelled exemplars of ``skeleton``'s template)
        skeleton : their template
        seed : base seed of the per-(exemplar, side) seeds
        progress : called as ``progress(done, total)`` while the prefilter reads the exemplars
            (a step each) and as the full matches finish (a step each); ``total`` is their sum,
            first as expected and then, once the prefilter is done, as it turned out
        """
        top_k = self.params.match.ranking.prefilter_top_k
        n_ids = len(exemplar_ids)
        n_sides = n_ids * (2 if self.params.match.ranking.mirror else 1)
        expected = n_ids + (n_sides if top_k is None else min(top_k, n_sides))
        step = None if progress is None else (lambda n: progress(n, expected))
        pre = prefilter(query, self.source, exemplar_ids, self.params, step)
        items = [(eid, mir) for eid, mir, _ in pre]
        total = n_ids + len(items)
        if progress is not None:
            progress(n_ids, total)
        if self.workers == 1 or len(items) < POOL_MIN_ITEMS:
            step = None if progress is None else (lambda k: progress(n_ids + k, total))
            results = match_items(self.source, query, items, self.params, seed, step)
        else:
            pool = self._get_pool()
            n_chunks = min(len(items), self.workers * 3)
            chunks = [items[k::n_chunks] for k in range(n_chunks)]
            futures = [pool.submit(_match_chunk, query, c, seed) for c in chunks]
            got = {}
            for chunk, fut in zip(chunks, futures, strict=True):
                for item, r in zip(chunk, fut.result(), strict=True):
                    got[item] = r
                if progress is not None:
                    progress(n_ids + len(got), total)
            results = [got[it] for it in items]
        return rank_results(
            query, results, skeleton, self.params, considered=len(exemplar_ids), prefiltered=pre
        )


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
    )
    t1 = time.perf_counter()
    ranking = matcher.rank(query, exemplar_ids, skeleton, seed=seed, progress=progress)
    t2 = time.perf_counter()
    return MatchRun(
        name=name,
        query=query,
        ranking=ranking,
        skeleton=skeleton,
        timings={"query": t1 - t0, "ranking": t2 - t1, "total": t2 - t0},
    )
