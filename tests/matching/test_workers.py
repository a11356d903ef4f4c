"""Ranking gives the same results in one process and in a pool of two workers."""

from __future__ import annotations

import numpy as np
import pytest

from gbdb.demo import build_demo_database
from gbdb.matching.query import prepare_query
from gbdb.matching.retrieve import Matcher

#: A pool of two spawned interpreters: 4-7 s for the module's first test, more on a busy machine.
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def small_db(tmp_path_factory):
    lib, _, held_out = build_demo_database(tmp_path_factory.mktemp("workers") / "db", n=4)
    query = prepare_query(held_out.image, mask=held_out.mask, rng=0)
    # One pool for the module: its start-up (spawned interpreters) is most of the time.
    with Matcher(lib, workers=2) as pool:
        yield lib, query, pool
    lib.db.dispose()


def _rank(lib, query, pool, top_k, refine):
    ids = [i.id for i in lib.list()]
    with Matcher(lib, workers=1, refine=refine) as matcher:
        one = matcher.rank(query, ids, top_k=top_k, seed=5)
    pool.refine = refine  # read at every rank, sent with each chunk of work
    two = pool.rank(query, ids, top_k=top_k, seed=5)
    return one, two


def _assert_same(one, two):
    assert one.fully_matched == two.fully_matched
    assert one.best is not None and two.best is not None
    assert (one.best.exemplar_id, one.best.mirrored) == (two.best.exemplar_id, two.best.mirrored)
    assert len(one.results) == len(two.results)
    for a, b in zip(one.results, two.results, strict=True):
        assert (a.exemplar_id, a.mirrored, a.ok) == (b.exemplar_id, b.mirrored, b.ok)
        assert a.cost == pytest.approx(b.cost, abs=1e-12)
        np.testing.assert_allclose(a.joints, b.joints, rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.confidence, b.confidence, rtol=0, atol=1e-9)
        assert a.part_rotations == b.part_rotations


def test_one_and_two_workers_agree(small_db):
    lib, query, pool = small_db
    # Six of the 8 (exemplar, side) pairs: more than the pool's minimum, over several chunks.
    one, two = _rank(lib, query, pool, 6, None)
    assert len(one.results) == 6
    _assert_same(one, two)


def test_one_and_two_workers_agree_with_refinement(small_db):
    from gbdb.matching import refine  # noqa: F401  (what refine="chains" runs)

    lib, query, pool = small_db
    # Four pairs, the fewest the pool takes: the refinement is the slow part.
    one, two = _rank(lib, query, pool, 4, "chains")
    assert len(one.results) == 4
    _assert_same(one, two)
