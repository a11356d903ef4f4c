"""Running a batch's queries, here or on a cluster: the queries a partial file already holds
skipped, the rest matched in chunks, each record kept as it finishes, all returned in the
input's order.

Chunks: a task of a few queries (at most :data:`MAX_CHUNK`, and small enough that every worker
gets about four) keeps the scheduler's cost per query in milliseconds against the seconds a
query takes, yet leaves enough tasks to even out slow queries and loses little work when a
worker dies.
"""

from __future__ import annotations

import math
import uuid
from collections.abc import Callable

from gbdb.batch import cluster
from gbdb.batch.partial import PartialResults
from gbdb.batch.records import EvalTask, MatchJob, absolute_query, match_query

#: Most queries in one task.
MAX_CHUNK = 4
#: Tasks per worker to aim at, so the last ones even out the workers' finishing times.
TASKS_PER_WORKER = 4


def new_run() -> str:
    """A name for one run of a command (its workers check the catalog once per run)."""
    return uuid.uuid4().hex


def cluster_workers(client) -> int:
    """The cluster's threads that run tasks (at least one, so a batch waits for a worker)."""
    return max(1, sum(client.nthreads().values()))


def chunk_size(n_items: int, n_workers: int) -> int:
    """Queries per task for ``n_items`` queries on ``n_workers`` workers (module docstring)."""
    return max(1, min(MAX_CHUNK, math.ceil(n_items / (TASKS_PER_WORKER * max(n_workers, 1)))))


def chunks_of(items: list, size: int) -> list[list]:
    return [items[k : k + size] for k in range(0, len(items), size)]


def match_batch(
    job: MatchJob,
    queries: list,
    partial: PartialResults,
    *,
    client=None,
    matcher=None,
    skeleton=None,
    plate=None,
    progress: Callable[[int, int], None] | None = None,
) -> list[dict]:
    """Every query's record (:mod:`gbdb.batch.records`), in the order of ``queries``.

    The records ``partial`` already holds are kept; every other query runs, on the cluster of
    ``client`` when one is given, else one after another with ``matcher`` (whose own pool
    shares each query's full matches). Each record is appended to ``partial`` as it finishes.

    Parameters
    ----------
    job : MatchJob
    queries : list of BatchQuery
    partial : PartialResults, open
    client : distributed.Client, or None
    matcher, skeleton, plate : the local path's Matcher, template and background plate
    progress : called as ``progress(done, total)``, first with what the partial file held
    """
    todo = [k for k in range(len(queries)) if k not in partial.done]
    total = len(queries)
    done = total - len(todo)
    if progress is not None:
        progress(done, total)
    if client is None:
        for k in todo:
            partial.add(match_query(matcher, skeleton, job, k, queries[k], plate))
            done += 1
            if progress is not None:
                progress(done, total)
    elif todo:
        items = [(k, absolute_query(queries[k])) for k in todo]
        size = chunk_size(len(items), cluster_workers(client))
        shared = cluster.share(client, job)
        from gbdb.batch.worker import match_chunk

        for _, records in cluster.run_tasks(client, match_chunk, chunks_of(items, size), shared):
            for record in records:
                partial.add(record)
            done += len(records)
            if progress is not None:
                progress(done, total)
    return [partial.done[k] for k in range(total)]


def eval_runner(client, db_root: str, db_url: str):
    """An evaluation's queries run on the cluster of ``client``: a
    :data:`gbdb.evaluate.QueryRunner`."""

    def run_queries(plan, params, progress) -> list:
        from gbdb.batch.worker import eval_chunk

        n = len(plan.queries)
        task = cluster.share(client, EvalTask(db_root, db_url, params, plan, new_run()))
        size = chunk_size(n, cluster_workers(client))
        chunks = chunks_of(list(range(n)), size)
        got: dict[int, list] = {}
        done = 0
        for c, outcomes in cluster.run_tasks(client, eval_chunk, chunks, task):
            got[c] = outcomes
            done += len(outcomes)
            if progress is not None:
                progress(done, n)
        return [o for c in range(len(chunks)) for o in got[c]]

    return run_queries


def prepare_runner(client, db_root: str, db_url: str, params):
    """Exemplars prepared on the cluster of ``client`` for an import: a function of an
    iterable of ``prepare_exemplar`` inputs that yields each one's PreparedExemplar (or the
    error that refused it) in the inputs' order (:func:`gbdb.formats.coco.import_coco`'s
    ``prepare_many``).

    At most a few tasks per worker are in flight, so the images and descriptors held here
    stay bounded however large the import.
    """

    def prepare_many(inputs):
        from gbdb.batch.worker import prepare_one

        window = TASKS_PER_WORKER * cluster_workers(client)
        ready: dict[int, object] = {}
        nxt = 0
        for k, result in cluster.run_tasks(
            client, prepare_one, inputs, (db_root, db_url, params), window=window
        ):
            ready[k] = result
            while nxt in ready:
                yield ready.pop(nxt)
                nxt += 1

    return prepare_many
