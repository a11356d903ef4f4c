"""Two processes adding exemplars at the same moment both succeed; a reader is never blocked."""

from __future__ import annotations

import multiprocessing as mp
import traceback

import pytest

from gbdb import pipeline

pytestmark = pytest.mark.slow


def _writer(root, figures, barrier, offset, results):
    try:
        from gbdb.imageio import encode_png
        from gbdb.store import library as libmod
        from gbdb.store.database import open_database

        lib = libmod.Library(open_database(root))
        # Both writers reach the catalog transaction at the same instant, every time.
        libmod.HOOKS["descriptors_written"] = [lambda: barrier.wait(timeout=60)]
        ids = []
        for fig in figures:
            ids.append(pipeline.add_exemplar(lib, encode_png(fig.image), mask=fig.mask).id)
        results.put(("ok", offset, ids))
    except Exception:
        results.put(("error", offset, traceback.format_exc()))


def _reader(root, stop, results):
    try:
        from gbdb.store.database import open_database
        from gbdb.store.library import Library

        lib = Library(open_database(root))
        reads = 0
        while not stop.is_set():
            lib.list()
            reads += 1
        results.put(("reads", reads, None))
    except Exception:
        results.put(("error", -1, traceback.format_exc()))


def test_two_writers_and_a_reader(db_path, catalog):
    from gbdb import synth
    from gbdb.store.database import init_database
    from gbdb.store.library import Library

    init_database(db_path).dispose()
    figs = synth.make_walkers(8, rng=11)
    ctx = mp.get_context("spawn")
    barrier = ctx.Barrier(2)
    results = ctx.Queue()
    stop = ctx.Event()
    reader = ctx.Process(target=_reader, args=(db_path, stop, results))
    writers = [
        ctx.Process(target=_writer, args=(db_path, figs[k::2], barrier, k, results))
        for k in range(2)
    ]
    reader.start()
    for w in writers:
        w.start()
    got = [results.get(timeout=180) for _ in writers]
    stop.set()
    got.append(results.get(timeout=60))
    for p in [*writers, reader]:
        p.join(timeout=30)
    errors = [g[2] for g in got if g[0] == "error"]
    assert not errors, errors[0]
    ids = sorted(i for g in got if g[0] == "ok" for i in g[2])
    assert len(ids) == 8 and len(set(ids)) == 8
    reads = [g[1] for g in got if g[0] == "reads"][0]
    assert reads > 0
    lib = Library(init_database(db_path))
    assert [e.id for e in lib.list()] == ids
    assert pipeline.check(lib).ok
    lib.db.dispose()
