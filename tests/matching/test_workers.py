"""Ranking gives the same results in one process and in a pool of two workers."""

from __future__ import annotations

import numpy as np
import pytest

from gbdb.demo import build_demo_database
from gbdb.params import DEFAULT, override
from gbdb.pipeline import Matcher, prepare_query

#: A pool of two spawned interpreters: 4-7 s for the module's first test, more on a busy machine.
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def small_db(tmp_path_factory):
    lib, _, held_out = build_demo_database(tmp_path_factory.mktemp("workers") / "db", n=4)
    query = prepare_query(held_out.image, mask=held_out.mask, params=DEFAULT, rng=0)
    yield lib, query
    lib.db.dispose()


def _rank(lib, query, top_k, refine):
    ids = [i.id for i in lib.list()]
    skel = lib.skeleton(lib.list()[0].template)
    params = override(DEFAULT, match__ranking__prefilter_top_k=top_k, match__refine__mode=refine)
    with Matcher(lib, params, workers=1) as matcher:
        one = matcher.rank(query, ids, skel, seed=5)
    with Matcher(lib, params, workers=2) as pool:
        two = pool.rank(query, ids, skel, seed=5)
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
    lib, query = small_db
    # Six of the 8 (exemplar, side) pairs: more than the pool's minimum, over several chunks.
    one, two = _rank(lib, query, 6, "none")
    assert len(one.results) == 6
    _assert_same(one, two)


def test_one_and_two_workers_agree_with_refinement(small_db):
    lib, query = small_db
    # Four pairs, the fewest the pool takes: the refinement is the slow part.
    one, two = _rank(lib, query, 4, "chains")
    assert len(one.results) == 4
    _assert_same(one, two)


def test_progress_counts_the_prefilter_then_the_full_matches(small_db):
    lib, query = small_db
    ids = [i.id for i in lib.list()]
    skel = lib.skeleton(lib.list()[0].template)
    params = override(DEFAULT, match__ranking__prefilter_top_k=6, match__refine__mode="none")
    with Matcher(lib, params, workers=1) as plain_matcher:
        plain = plain_matcher.rank(query, ids, skel, seed=5)
    for workers in (1, 2):
        calls: list[tuple[int, int]] = []
        with Matcher(lib, params, workers=workers) as matcher:
            ranked = matcher.rank(
                query, ids, skel, seed=5, progress=lambda *a, c=calls: c.append(a)
            )
        # 4 exemplars read by the prefilter, then 6 full matches; the same ranking as without.
        assert calls[0] == (0, 10) and calls[-1] == (10, 10)
        assert [d for d, _ in calls] == sorted(d for d, _ in calls)
        assert ranked.fully_matched == plain.fully_matched
        assert [r.cost for r in ranked.results] == pytest.approx([r.cost for r in plain.results])


def test_a_prefilter_shared_by_the_workers_ranks_the_same(small_db, monkeypatch):
    import gbdb.pipeline.matcher as matcher_module

    lib, query = small_db
    # Every library prefiltered by the pool (the default needs 32 shortlisted exemplars).
    monkeypatch.setattr(matcher_module, "POOL_MIN_PREFILTER", 2)
    one, two = _rank(lib, query, 6, "none")
    assert one.prefilter == two.prefilter
    _assert_same(one, two)
