"""The tasks a Dask worker runs, and the state each worker keeps warm between them.

A worker process keeps, per database, settings and thread, one library (its catalog connections)
and one :class:`~gbdb.pipeline.Matcher` matching in that thread (its exemplar cache): the first
chunk of a batch reads the exemplars it needs, the next chunks find them loaded. At the first
chunk of each run the cache forgets every exemplar whose catalog entry changed since it was
loaded (a label saved between two batches), as the label page's workers do.

Every task is a pure function of its inputs and the catalog: the seeds are the query's, never
the worker's, so a chunk rerun elsewhere after its worker died gives the same records.
"""

from __future__ import annotations

import ctypes
import sys
import threading

from gbdb.errors import GbdbError

_STATE: dict = {}
_LOCK = threading.Lock()


class _Warm:
    """One thread's library and matcher for one database and settings."""

    def __init__(self, db_root: str, db_url: str, params) -> None:
        from gbdb.pipeline import Matcher
        from gbdb.store.database import Database
        from gbdb.store.library import Library

        _one_thread()
        _heap_for_arrays()
        self.library = Library(Database(_path(db_root), db_url), params)
        # Matches run in this thread: the worker process is the unit of parallelism.
        self.matcher = Matcher(self.library, params, workers=1)
        self.run: str | None = None
        self.memo: dict = {}  # per run: skeletons, plates, the evaluation's caches

    def start(self, run: str) -> None:
        """The first chunk of a run: forget exemplars changed since they were cached."""
        if self.run != run:
            self.matcher.source.sync(self.library.summaries())
            self.run = run
            self.memo = {}


def _path(root: str):
    from pathlib import Path

    return Path(root)


#: glibc's ``mallopt`` parameters, and the values its heap grows to by itself on 64 bits.
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_MMAP_THRESHOLD = 32 * 1024 * 1024
_TRIM_THRESHOLD = 2 * _MMAP_THRESHOLD


def _heap_for_arrays() -> None:
    """Undo the heap setting Dask's nanny starts its workers with.

    The nanny sets ``MALLOC_TRIM_THRESHOLD_=65536`` so that workers hand memory back to the
    system. With it glibc also stops raising its mmap threshold above 128 kB, so every
    temporary array larger than that is mapped afresh and faulted in page by page: the matcher,
    which makes many such arrays per match, ran at half speed in a Dask worker (6 queries against
    12 exemplars: 30.9 s, and 16.0 s with the setting left out). The thresholds are set here to
    what glibc reaches on its own; elsewhere than glibc this does nothing.
    """
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD)
        libc.mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD)
    except (OSError, AttributeError):
        return


def _one_thread() -> None:
    # One BLAS and OpenCV thread, as the local pool's workers run: products summed in another
    # order differ in the last bits, and results must not depend on where a query ran.
    import cv2
    from threadpoolctl import threadpool_limits

    cv2.setNumThreads(1)
    threadpool_limits(1)


def warm(db_root: str, db_url: str, params) -> _Warm:
    """This thread's state for the database and settings, made at the first call."""
    key = (db_root, db_url, params, threading.get_ident())
    with _LOCK:
        state = _STATE.get(key)
    if state is None:
        state = _Warm(db_root, db_url, params)
        with _LOCK:
            _STATE[key] = state
    return state


def match_chunk(job, chunk: list[tuple[int, object]]) -> list[dict]:
    """Match a chunk of a batch's queries (:func:`gbdb.batch.records.match_query`).

    Parameters
    ----------
    job : gbdb.batch.records.MatchJob
    chunk : (index in the batch, BatchQuery) pairs

    Returns
    -------
    list of records, in the chunk's order
    """
    from gbdb import imageio
    from gbdb.batch.records import match_query

    state = warm(job.db_root, job.db_url, job.params)
    state.start(job.run)
    memo = state.memo
    if "skeleton" not in memo:
        memo["skeleton"] = state.library.skeleton(job.template)
        memo["plate"] = None if job.background is None else imageio.load_image(job.background)
    return [
        match_query(state.matcher, memo["skeleton"], job, index, query, memo["plate"])
        for index, query in chunk
    ]


def eval_chunk(task, chunk: list[int]) -> list:
    """Evaluate a chunk of an evaluation's queries (:func:`gbdb.evaluate.evaluate_query`).

    Parameters
    ----------
    task : gbdb.batch.records.EvalTask (the database, settings and plan)
    chunk : places in ``task.plan.queries``

    Returns
    -------
    list of QueryOutcome, in the chunk's order
    """
    from gbdb.evaluate import evaluate_query

    state = warm(task.db_root, task.db_url, task.params)
    state.start(task.run)
    # Kept for the run (one exemplar draw), as the local evaluation keeps them for its loop.
    caches = state.memo.setdefault("eval", {})
    return [
        evaluate_query(state.library, state.matcher, task.plan, k, caches, params=task.params)
        for k in chunk
    ]


def prepare_one(db: tuple[str, str, object], inputs: dict):
    """Prepare one exemplar for the store (:func:`gbdb.pipeline.prepare_exemplar`: decoding,
    silhouette, features, points' parts), nothing written.

    Parameters
    ----------
    db : (database folder, catalog URL, Params)
    inputs : prepare_exemplar's keyword arguments (the image's bytes among them)

    Returns
    -------
    PreparedExemplar, or the GbdbError that refused it (a value: a refused person is a result
    of the import, not a failed task to rerun)
    """
    from gbdb.pipeline import prepare_exemplar

    state = warm(*db)
    try:
        kw = dict(inputs)  # the worker keeps its inputs for a rerun: leave them as they came
        return prepare_exemplar(state.library, kw.pop("image"), **kw)
    except GbdbError as exc:
        return exc
