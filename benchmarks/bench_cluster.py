"""Figures for batches on a Dask cluster (``gbdb match --scheduler``): throughput of one and two
single-threaded workers against the local pool, the scheduler's cost per query, and what a
16-worker cluster over a 100,000-exemplar library would need.

Run from the repository root, on an otherwise idle machine::

    python benchmarks/bench_cluster.py                         # 48 exemplars, 32 queries
    python benchmarks/bench_cluster.py --exemplars 24 --queries 16 --refine none

Library and queries: synthetic walkers (``gbdb.synth``), the exemplars in a temporary SQLite
database (``gbdb.demo.build_demo_database``), the queries given with their masks. Each setting
runs the same batch through ``gbdb.batch.driver.match_batch``, as ``gbdb match --coco`` does:

- ``local``: this process with the command's default pool of two forked workers;
- ``dask 1`` / ``dask 2``: a ``LocalCluster`` of one / two worker processes of one thread each.
  Each cluster first runs the batch once to start its workers and fill their caches (reported
  as "cold"), then again ("warm"), which is what a long batch is made of.

Targets (issue 17): two workers at least 1.8 x one; two workers within 10 % of the local pool;
the scheduler's cost per query at most 5 % of the match time. The cost is the batch's wall time
on the cluster times its workers, less the time the tasks spent matching (timed inside each
task), per query; a round trip of an empty task with the same payload is printed beside it.

The projection for 16 workers and 100,000 exemplars scales what is measured here: each worker's
resident set after start-up and the arrays of each exemplar side and channel stack it caches, the
index snapshot (``vectors.npy``: one float16 histogram of ``DEFAULT_WORDS`` words per exemplar,
memory-mapped, so shared by the workers of one machine through the page cache), the catalog
summaries a worker reads once per run, and the bytes each task sends and returns.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import logging  # noqa: E402
import pickle  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

MiB = 1024 * 1024


def timed_chunk(job, chunk):
    """``match_chunk`` timed inside the task: its records, the wall and the CPU seconds it
    matched (their ratio falls below 1 when other processes take the cores)."""
    from gbdb.batch.worker import match_chunk

    t, c = time.perf_counter(), time.process_time()
    records = match_chunk(job, chunk)
    return records, (time.perf_counter() - t, time.process_time() - c)


def cache_bytes() -> tuple[int, int, int, int]:
    """(array bytes, sides) of the exemplars this worker's matchers hold in their caches, and
    (array bytes, count) of the channel stacks the refinement keeps."""
    import dataclasses

    import numpy as np

    from gbdb.batch.worker import _STATE

    def size(value, seen) -> int:
        if id(value) in seen:
            return 0
        seen.add(id(value))
        if isinstance(value, np.ndarray):
            return value.nbytes
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            return sum(size(getattr(value, f.name), seen) for f in dataclasses.fields(value))
        if isinstance(value, tuple | list):
            return sum(size(v, seen) for v in value)
        return 0

    total, sides, stacks, n_stacks, seen = 0, 0, 0, 0, set()
    for state in _STATE.values():
        for ex in state.matcher.source._cache.values():
            total += size(ex, seen)
            sides += 1
        for stack in state.matcher.source._stacks.values():
            stacks += size(stack, seen)
            n_stacks += 1
    return total, sides, stacks, n_stacks


def preload() -> None:
    """Start-up of a worker: gbdb's modules imported, nothing loaded."""
    import gbdb.batch.worker  # noqa: F401
    import gbdb.pipeline  # noqa: F401


def empty_task(job, chunk):
    return [], (0.0, 0.0)


def rss() -> int:
    import psutil

    return psutil.Process().memory_info().rss


def write_queries(root: Path, n: int) -> list:
    from gbdb import synth
    from gbdb.formats.coco import BatchQuery
    from gbdb.imageio import encode_png

    root.mkdir(parents=True, exist_ok=True)
    out = []
    for k, fig in enumerate(synth.make_walkers(n, rng=21)):
        img, mask = root / f"q{k}.png", root / f"q{k}-mask.png"
        img.write_bytes(encode_png(fig.image))
        mask.write_bytes(encode_png(fig.mask))
        out.append(BatchQuery(f"q{k}.png", img, k, mask_file=mask, uses_plate=False))
    return out


def run_batch(job, queries, tmp: Path, client=None, matcher=None, skeleton=None, task=None):
    """Wall seconds of one batch, and the wall and CPU seconds its tasks spent matching
    (cluster only)."""
    from gbdb.batch import cluster, driver
    from gbdb.batch.partial import PartialResults
    from gbdb.batch.records import absolute_query

    partial = PartialResults(tmp / "out.json", "bench")
    t = time.perf_counter()
    inside = cpu = 0.0
    if client is None:
        driver.match_batch(job, queries, partial, matcher=matcher, skeleton=skeleton)
    else:
        items = [(k, absolute_query(q)) for k, q in enumerate(queries)]
        size = driver.chunk_size(len(items), driver.cluster_workers(client))
        shared = cluster.share(client, job)
        for _, (records, (seconds, cpu_seconds)) in cluster.run_tasks(
            client, task or timed_chunk, driver.chunks_of(items, size), shared
        ):
            inside += seconds
            cpu += cpu_seconds
            for r in records:
                partial.add(r)
    wall = time.perf_counter() - t
    partial.close()
    return wall, (inside, cpu)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--exemplars", type=int, default=48)
    ap.add_argument("--queries", type=int, default=32)
    ap.add_argument("--refine", default="chains", choices=("chains", "none"))
    ap.add_argument("--top-k", type=int, default=None)
    args = ap.parse_args()

    from distributed import Client, LocalCluster

    from gbdb.batch import driver
    from gbdb.batch.records import MatchJob
    from gbdb.codebook import DEFAULT_WORDS
    from gbdb.demo import build_demo_database
    from gbdb.params import override
    from gbdb.pipeline import Matcher, settings_for
    from gbdb.pipeline.exemplars import EXEMPLAR_CACHE_SIZE, STACK_CACHE_SIZE

    tmp = Path(tempfile.mkdtemp(prefix="bench-cluster-"))
    t = time.perf_counter()
    lib, _, _ = build_demo_database(tmp / "db", n=args.exemplars)
    print(f"library: {args.exemplars} synthetic exemplars in {time.perf_counter() - t:.1f} s")
    queries = write_queries(tmp / "q", args.queries)
    changes = {"match__refine__mode": args.refine}
    if args.top_k is not None:
        changes["match__ranking__prefilter_top_k"] = args.top_k
    params = override(settings_for("batch"), **changes)
    infos = [i for i in lib.summaries() if i.labelled]
    job = MatchJob(
        db_root=str(lib.db.root),
        db_url=lib.db.url,
        params=params,
        ids=tuple(i.id for i in infos),
        template=infos[0].template,
        seed=0,
        run=driver.new_run(),
    )
    n = len(queries)
    print(f"batch: {n} queries given with masks, refinement {args.refine}")
    print(f"load average at the start: {os.getloadavg()[0]:.2f}")

    rows = {}
    with Matcher(lib, params, workers=2) as matcher:
        skel = lib.skeleton(job.template)
        cold, _ = run_batch(job, queries, tmp, matcher=matcher, skeleton=skel)
        warm, _ = run_batch(job, queries, tmp, matcher=matcher, skeleton=skel)
    rows["local pool (2 forked workers)"] = (cold, warm, None)

    memory = {}
    for workers in (1, 2):
        with (
            LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=":0",
                silence_logs=logging.ERROR,
            ) as lc,
            Client(lc, set_as_default=False) as client,
        ):
            client.run(preload)
            base = client.run(rss)
            cold, _ = run_batch(job, queries, tmp, client=client)
            warm, inside = run_batch(job, queries, tmp, client=client)
            after = client.run(rss)
            cached = client.run(cache_bytes)
            empty, _ = run_batch(job, queries, tmp, client=client, task=empty_task)
            rows[f"dask, {workers} worker{'s' if workers > 1 else ''}"] = (cold, warm, inside)
            memory[workers] = (base, after, cached)
            size = driver.chunk_size(n, workers)
            n_tasks = -(-n // size)
            per_task_empty = empty / n_tasks * workers

    print()
    print(f"{'setting':<30} {'cold s':>8} {'warm s':>8} {'queries/s':>10}")
    for name, (cold, warm, _) in rows.items():
        print(f"{name:<30} {cold:>8.1f} {warm:>8.1f} {n / warm:>10.2f}")
    one, two = rows["dask, 1 worker"][1], rows["dask, 2 workers"][1]
    local = rows["local pool (2 forked workers)"][1]
    print(f"2 workers against 1: {one / two:.2f} x (target >= 1.8)")
    print(f"2 workers against the local pool: {local / two:.2f} x (target within 10 %)")

    _, _, (inside, cpu) = rows["dask, 2 workers"]
    match_per_query = inside / n
    print(
        f"load average at the end: {os.getloadavg()[0]:.2f}; the tasks had the CPU "
        f"{100 * cpu / inside:.0f} % of their wall time (below 100: other processes' load)"
    )
    overhead = max(0.0, (two * 2 - inside) / n)
    print(
        f"match time per query inside the tasks: {match_per_query:.3f} s; scheduling and "
        f"idle time per query: {overhead * 1000:.0f} ms = {100 * overhead / match_per_query:.1f} "
        f"% (target <= 5 %); an empty task with the same payload: "
        f"{per_task_empty * 1000:.1f} ms per task of {driver.chunk_size(n, 2)} queries"
    )

    # -- what moves and what is held ------------------------------------------------------
    from distributed.protocol import serialize_bytelist

    from gbdb.batch.records import absolute_query
    from gbdb.batch.worker import match_chunk

    size2 = driver.chunk_size(n, 2)
    chunk = [(k, absolute_query(q)) for k, q in enumerate(queries[:size2])]
    sent = sum(len(b) for b in serialize_bytelist(chunk))
    records = match_chunk(job, chunk)
    back = sum(len(b) for b in serialize_bytelist(records))
    job_bytes = len(pickle.dumps(job))
    per_id = (len(pickle.dumps(tuple(range(100_000)))) - len(pickle.dumps(()))) / 100_000
    summary_bytes = len(pickle.dumps(lib.summaries())) / max(lib.count(), 1)
    print()
    print(
        f"data per task ({size2} queries): {sent / 1024:.1f} kB sent, {back / 1024:.1f} kB "
        f"returned; the job, once per worker: {job_bytes / 1024:.1f} kB for {len(job.ids)} "
        f"candidates ({per_id:.1f} B per candidate id)"
    )
    base, after, cached = memory[2]
    sides = sum(c[1] for c in cached.values())
    per_exemplar = sum(c[0] for c in cached.values()) / max(sides, 1)
    n_stacks = sum(c[3] for c in cached.values())
    per_stack = sum(c[2] for c in cached.values()) / max(n_stacks, 1)
    print(
        "worker memory (start-up -> after the batch): "
        + ", ".join(f"{base[w] / MiB:.0f} -> {after[w] / MiB:.0f} MiB" for w in base)
        + f"; the exemplar caches' arrays: {per_exemplar / 1024:.0f} kB per cached side "
        f"({sides} sides in all)"
        + (f", {per_stack / MiB:.1f} MiB per channel stack ({n_stacks})" if n_stacks else "")
    )

    big, workers16 = 100_000, 16
    snapshot = big * DEFAULT_WORDS * 2 + big * 8
    cache = min(EXEMPLAR_CACHE_SIZE, 2 * big) * per_exemplar + STACK_CACHE_SIZE * per_stack
    summaries = big * summary_bytes
    ids = big * per_id
    per_worker = max(base.values()) + cache + summaries + ids
    rate = n / two / 2  # queries per second per worker, two workers
    tasks_per_s = workers16 * rate / size2
    print()
    print(f"16 workers, a {big:,}-exemplar library (scaled from the figures above):")
    print(
        f"  per worker: {per_worker / MiB:.0f} MiB = start-up {max(base.values()) / MiB:.0f} + "
        f"exemplar cache (at most {EXEMPLAR_CACHE_SIZE} sides, {STACK_CACHE_SIZE} channel "
        f"stacks) {cache / MiB:.0f} + catalog "
        f"summaries {summaries / MiB:.0f} + candidate ids {ids / MiB:.1f}; plus the index "
        f"snapshot {snapshot / MiB:.0f} MiB memory-mapped, shared by a machine's workers"
    )
    print(
        f"  at this query cost: {workers16 * rate:.1f} queries/s, {tasks_per_s:.1f} tasks/s "
        f"for the scheduler, {tasks_per_s * (sent + back) / 1024:.0f} kB/s moved, the job "
        f"({(job_bytes + (big - len(job.ids)) * per_id) / MiB:.1f} MiB with 100,000 "
        f"candidates) sent once to each worker; each worker opens its own catalog connections"
    )
    lib.db.dispose()


if __name__ == "__main__":
    main()
