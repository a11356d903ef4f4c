"""The retrieval index: vectors that agree with the descriptors, a shortlist that is the index's
own ranking, a snapshot kept up to date by appends (never a rewrite per add), removals that
never come back, and check / repair / upgrade that find and mend what is wrong."""

from __future__ import annotations

import dataclasses
import shutil

import numpy as np
import pytest
from sqlalchemy import update

from gbdb import pipeline
from gbdb.codebook import encode, train_vocabulary
from gbdb.imageio import encode_png
from gbdb.matching.retrieve import index_shortlist, word_costs
from gbdb.params import override
from gbdb.pipeline.matcher import Matcher
from gbdb.silhouette import coarse_shape
from gbdb.store import index as index_module
from gbdb.store.models import DescriptorSet


@pytest.fixture
def small_index(monkeypatch):
    """Index thresholds scaled down so a dozen synthetic exemplars get a vocabulary and
    snapshots."""
    monkeypatch.setattr(index_module, "MIN_TRAIN_EXEMPLARS", 6)
    monkeypatch.setattr(index_module, "VOCAB_EXEMPLARS", 8)
    monkeypatch.setattr(index_module, "DEFAULT_WORDS", 24)
    monkeypatch.setattr(index_module, "SNAPSHOT_MIN_NEW", 3)


@pytest.fixture(scope="module")
def figures():
    from gbdb import synth

    return synth.make_walkers(12, rng=11)


def _add_all(lib, figs):
    from gbdb.demo import figure_labels

    return [
        pipeline.add_exemplar(
            lib,
            encode_png(f.image),
            mask=f.mask,
            joints=figure_labels(f),
            template=f.skeleton,
            original_name=f"w{k}.png",
        )
        for k, f in enumerate(figs)
    ]


def _query(lib, fig):
    return pipeline.prepare_query(fig.image, mask=fig.mask, params=lib.params)


def test_vectors_are_the_word_histograms_of_the_stored_descriptors(library, small_index, figures):
    infos = _add_all(library, figures)
    vocab = library.index.vocabulary()
    assert vocab is not None and vocab.words.shape[0] == 24
    assert library.index.snapshot() is not None
    rows = library.descriptor_rows()
    found, vectors = library.index.vectors(np.array([rows[i.id] for i in infos]))
    assert found.all()
    for info, vec in zip(infos, vectors, strict=True):
        desc = library.load_features(library.get(info.id))[0].descriptors
        # float16 in the catalog: equal to a few parts in a thousand
        np.testing.assert_allclose(vec, encode(desc, vocab.words), atol=2e-3)
        assert vec.sum() == pytest.approx(1.0, abs=1e-2)


def test_shortlist_is_the_index_ranking_and_keeps_unindexed_exemplars(
    library, small_index, figures
):
    infos = _add_all(library, figures)
    params = override(library.params, match__ranking__index_top_k=6)
    query = _query(library, figures[0])
    ids = [i.id for i in infos]
    matcher = Matcher(library, params)
    short = matcher.shortlist(query, ids)
    assert len(short) == 6
    # The same ranking computed by hand from fresh encodings.
    vocab = library.index.vocabulary()
    hists = np.stack(
        [encode(library.load_features(library.get(i))[0].descriptors, vocab.words) for i in ids]
    )
    scores = hists @ word_costs(query, vocab.words)
    # Less the weighted overlap of the 24 x 12 coarse shapes, counted here bit by bit.
    weight = params.match.ranking.index_shape_weight
    assert weight > 0
    for r, e in enumerate(ids):
        code = library.load_ready(library.get(e))[2].code
        for m, (ex, q) in enumerate([(code, query.shape_code), (code[:, ::-1], query.shape_code)]):
            a = np.unpackbits(coarse_shape(ex)).astype(bool)
            b = np.unpackbits(coarse_shape(q)).astype(bool)
            scores[r, m] -= weight * (a & b).sum() / max((a | b).sum(), 1)
    flat = sorted((scores[r, m], ids[r], bool(m)) for r in range(len(ids)) for m in (0, 1))
    assert [(e, m) for _, e, m in flat[:6]] == short
    # An exemplar the index does not hold yet is prefiltered in full (both sides), never lost.
    with library.db.write() as s:
        s.execute(
            update(DescriptorSet).where(DescriptorSet.exemplar_id == ids[-1]).values(code=None)
        )
    library.index._snapshot = None
    shutil.rmtree(library.db.root / "index" / library.index._meta("snapshot")["name"])
    short = matcher.shortlist(query, ids)
    assert short[-2:] == [(ids[-1], False), (ids[-1], True)]
    assert len(short) == 8


def test_small_library_is_prefiltered_in_full(library, figures):
    infos = _add_all(library, figures[:4])
    query = _query(library, figures[0])
    short = Matcher(library, library.params).shortlist(query, [i.id for i in infos])
    assert short == [(i.id, m) for i in infos for m in (False, True)]


def test_removed_exemplars_never_come_back_and_compact_the_snapshot(library, small_index, figures):
    infos = _add_all(library, figures)
    rows = library.descriptor_rows()
    held = set(library.index.snapshot().row_ids.tolist())
    gone = [i.id for i in infos[:4]]
    for e in gone:
        library.remove_exemplar(e)
    ids = [i.id for i in infos[4:]]
    params = override(library.params, match__ranking__index_top_k=4)
    short = Matcher(library, params).shortlist(_query(library, figures[0]), ids)
    assert not set(gone) & {e for e, _ in short}
    assert library.index.check() == []
    # Three dead rows (SNAPSHOT_MIN_NEW) were enough to rewrite the snapshot without them.
    dead = set(library.index.snapshot().row_ids.tolist()) & {rows[e] for e in gone}
    assert {rows[e] for e in gone} <= held and len(dead) < index_module.SNAPSHOT_MIN_NEW


def test_import_rewrites_the_snapshot_a_bounded_number_of_times(
    library, small_index, figures, monkeypatch
):
    writes = []
    real = index_module.RetrievalIndex._write_snapshot

    def counting(self):
        writes.append(1)
        return real(self)

    monkeypatch.setattr(index_module.RetrievalIndex, "_write_snapshot", counting)
    _add_all(library, figures)
    # 12 adds: a vocabulary at 6 (snapshot), then a snapshot per 3 new rows at most.
    assert 1 <= len(writes) <= 4
    assert not library.index.needs_refresh() or len(figures) % 3


def test_check_finds_a_damaged_index_and_repair_rebuilds_it(library, small_index, figures):
    _add_all(library, figures)
    assert pipeline.check(library).ok
    snap = library.index._meta("snapshot")["name"]
    shutil.rmtree(library.db.root / "index" / snap)
    library.index._snapshot = None
    report = pipeline.check(library)
    assert any("snapshot" in line for line in report.index)
    assert not report.ok
    with library.db.write() as s:
        s.execute(update(DescriptorSet).values(code=None))
    report = pipeline.check(library)
    assert any("not in the index" in line for line in report.index)
    report = pipeline.check(library, repair=True)
    assert any("rebuilt the retrieval index" in line for line in report.repaired)
    assert report.index == [] and pipeline.check(library).ok


def test_refresh_gives_way_to_a_writer_and_the_next_one_catches_up(library, small_index, figures):
    _add_all(library, figures[:5])
    assert library.index.vocabulary() is None and library.index.needs_refresh() is False
    _add_all(library, figures[5:6])  # the sixth: a vocabulary is due
    # Trained at once (no other writer held the lock).
    assert library.index.vocabulary() is not None
    with library.db.write() as s:
        s.execute(update(DescriptorSet).values(code=None, code_vocab=None))
    from gbdb.store.models import Meta

    with library.db.write() as s:
        s.query(Meta).filter(Meta.key.like("index.%")).delete(synchronize_session=False)
    library.index._vocab = None
    assert library.index.needs_refresh()
    with library.db.files_lock.shared():
        assert library.index.refresh() is False  # a writer is in flight: not now
    assert library.index.refresh() is True
    assert library.index.check() == []


def test_vocabulary_is_deterministic_and_unit_length():
    rng = np.random.default_rng(0)
    x = rng.random((600, 16)).astype(np.float32)
    a, b = train_vocabulary(x, 20, seed=3), train_vocabulary(x, 20, seed=3)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(np.linalg.norm(a, axis=1), 1.0, atol=1e-5)
    hist = encode(x[:50], a)
    assert hist.shape == (20,) and hist.sum() == pytest.approx(1.0)


def test_matching_decodes_no_exemplar_mask(library, small_index, figures, monkeypatch):
    infos = _add_all(library, figures[:8])
    params = override(library.params, match__refine__mode="none")

    def refuse(*a, **k):
        raise AssertionError("an exemplar mask was decoded")

    monkeypatch.setattr(type(library), "load_mask", refuse)
    query = _query(library, figures[0])
    with Matcher(library, params) as m:
        ranking = m.rank(query, [i.id for i in infos], library.skeleton(infos[0].template))
    assert ranking.best is not None


def test_prefilter_reads_descriptors_alone_and_full_entries_only_for_matched_sides(
    library, small_index, figures, monkeypatch
):
    from gbdb.store.library import Library

    infos = _add_all(library, figures[:8])
    params = override(library.params, match__refine__mode="none", match__ranking__prefilter_top_k=3)
    full_reads, listed = [], []
    read_ready, list_entries = Library.load_ready, Library.list

    def counting_ready(self, info):
        full_reads.append(info.id)
        return read_ready(self, info)

    def counting_list(self, ids=None, **kw):
        listed.append(sorted(ids) if ids is not None else None)
        return list_entries(self, ids=ids, **kw)

    monkeypatch.setattr(Library, "load_ready", counting_ready)
    monkeypatch.setattr(Library, "list", counting_list)
    query = _query(library, figures[0])
    ids = [i.id for i in infos]
    with Matcher(library, params) as m:
        ranking = m.rank(query, ids, library.skeleton(infos[0].template))
        matched = {e for e, _ in ranking.fully_matched}
        # Every side was prefiltered (a library this small is not shortlisted by the
        # index), but only the exemplars of the 3 best sides were read in full.
        assert len(ranking.prefilter) == 3
        assert set(full_reads) == matched and len(matched) <= 3
        assert listed == [sorted(matched)]
        # The prefilter's arrays are those of the files, kept by path.
        for e in ids:
            stored = library.load_ready(library.get(e))[0].descriptors
            np.testing.assert_array_equal(m.source.descriptors(e), stored)
        # New descriptors are a new file: a source told of it reads the new file.
        fresh = library.get(ids[0])
        feats, parts, shape = library.load_ready(fresh)
        flipped = dataclasses.replace(feats, descriptors=feats.descriptors[::-1].copy())
        library.replace_descriptors(fresh, flipped, parts, shape)
        m.source.forget(ids[0])
        m.source.know_files(library.descriptor_files_of([ids[0]]))
        np.testing.assert_array_equal(
            m.source.descriptors(ids[0]),
            library.load_ready(library.get(ids[0]))[0].descriptors,
        )


def test_coarse_shapes_pool_and_overlap():
    from gbdb.silhouette import coarse_overlaps

    code = np.zeros((96, 48), bool)
    code[:48, :24] = True  # the top-left quarter
    bits = coarse_shape(code)
    assert bits.shape == (36,) and bits.dtype == np.uint8
    cells = np.unpackbits(bits).reshape(24, 12).astype(bool)
    assert cells[:12, :6].all() and cells.sum() == 72
    mirrored = coarse_shape(code[:, ::-1])
    full = coarse_shape(np.ones((96, 48), bool))
    empty = np.zeros(36, np.uint8)
    got = coarse_overlaps(np.stack([bits, mirrored, full, empty]), bits)
    np.testing.assert_allclose(got, [1.0, 0.0, 0.25, 0.0])
    assert coarse_overlaps(empty[None], empty)[0] == 0.0
    with pytest.raises(ValueError, match="96 x 48"):
        coarse_shape(np.zeros((10, 10), bool))


def test_snapshot_without_shapes_is_not_used_and_is_rewritten(library, small_index, figures):
    infos = _add_all(library, figures)
    params = override(library.params, match__ranking__index_top_k=6)
    query = _query(library, figures[0])
    ids = [i.id for i in infos]
    before = Matcher(library, params).shortlist(query, ids)
    name = library.index._meta("snapshot")["name"]
    (library.db.root / "index" / name / "shapes.npy").unlink()
    library.index._snapshot = None
    assert library.index.snapshot() is None
    # Read from the catalog instead: the same shortlist, and the next refresh writes anew.
    assert Matcher(library, params).shortlist(query, ids) == before
    assert library.index.needs_refresh() and library.index.refresh() is True
    assert library.index.snapshot().shapes.shape == (len(ids), 36)
    assert library.index.check() == []


def test_check_finds_a_snapshot_shape_the_catalog_disagrees_with(library, small_index, figures):
    infos = _add_all(library, figures)
    assert library.index.check() == []
    row = library.descriptor_rows()[infos[2].id]
    with library.db.write() as s:
        s.execute(update(DescriptorSet).where(DescriptorSet.id == row).values(shape_bits=bytes(36)))
    assert library.index.check() == ["the index snapshot disagrees with 1 catalog rows"]


def test_upgrade_from_vectors_without_shapes_completes_them(tmp_path, small_index, figures, capsys):
    from alembic import command
    from conftest import run_cli

    from gbdb.store.database import SCHEMA_HEAD, Database, _migrations_config, init_database
    from gbdb.store.library import Library

    db = init_database(tmp_path / "db")
    lib = Library(db)
    infos = _add_all(lib, figures[:9])
    query = _query(lib, figures[0])
    params = override(lib.params, match__ranking__index_top_k=6)
    ids = [i.id for i in infos]
    before = Matcher(lib, params).shortlist(query, ids)
    # As the previous schema left it: vectors, no shapes, a snapshot without them.
    with db.engine.begin() as conn:
        command.downgrade(_migrations_config(conn), "0003")
    for snap in (tmp_path / "db" / "index").glob("snapshot-*"):
        (snap / "shapes.npy").unlink()
    db.dispose()
    code, out, _ = run_cli(capsys, "db", "upgrade", "--db", tmp_path / "db")
    assert code == 0, out
    assert (
        f"upgraded the catalog from 0003 to {SCHEMA_HEAD}" in out
        and "built the retrieval index" in out
    )
    lib = Library(Database(tmp_path / "db"))
    assert lib.index.check() == []
    assert lib.index.snapshot().shapes.any(axis=1).all()
    assert Matcher(lib, params).shortlist(query, ids) == before


def test_upgrade_stores_shapes_and_builds_the_index(tmp_path, small_index, figures, capsys):
    from alembic import command
    from conftest import run_cli

    from gbdb.store import descriptors as descriptor_store
    from gbdb.store.database import Database, _migrations_config, init_database
    from gbdb.store.library import Library

    db = init_database(tmp_path / "db")
    lib = Library(db)
    infos = _add_all(lib, figures[:7])
    # As an older gbdb left it: descriptor files without shapes, rows without vectors.
    for info in infos:
        feats = descriptor_store.read_features(info.descriptor_file)
        descriptor_store.write_features(info.descriptor_file, feats)
    with db.write() as s:
        s.execute(update(DescriptorSet).values(code=None, code_vocab=None))
    shutil.rmtree(tmp_path / "db" / "index")
    with db.engine.begin() as conn:
        from sqlalchemy import text

        conn.execute(text("DELETE FROM gbdb_meta WHERE key LIKE 'index.%'"))
        command.downgrade(_migrations_config(conn), "0002")
    db.dispose()
    code, out, _ = run_cli(capsys, "db", "upgrade", "--db", tmp_path / "db")
    assert code == 0, out
    assert "stored the silhouette shapes of 7 exemplars" in out
    lib = Library(Database(tmp_path / "db"))
    for info in lib.list():
        assert lib.load_ready(info)[2] is not None
    assert lib.index.vocabulary() is not None and lib.index.check() == []
    code, out, _ = run_cli(capsys, "reindex", "--index", "--db", tmp_path / "db")
    assert code == 0 and "rebuilt the retrieval index: 7 exemplars" in out


def test_float16_descriptors_are_read_back_as_float32(tmp_path):
    from gbdb.featureset import Features
    from gbdb.store import descriptors as descriptor_store

    rng = np.random.default_rng(1)
    f = Features(
        rng.random((5, 2), dtype=np.float32),
        rng.random((5, 192), dtype=np.float32),
        np.arange(3),
        8.0,
        "abc",
    )
    p = descriptor_store.write_features(tmp_path / "a.h5", f, dtype="float16")
    got = descriptor_store.read_features(p)
    assert got.descriptors.dtype == np.float32
    np.testing.assert_allclose(got.descriptors, f.descriptors, atol=1e-3)
    assert p.stat().st_size < descriptor_store.write_features(tmp_path / "b.h5", f).stat().st_size


def test_index_shortlist_breaks_ties_by_id_then_side():
    vectors = np.ones((3, 2), np.float32)
    costs = np.ones((2, 2), np.float32)
    params = pipeline.settings_for("match")
    assert index_shortlist(np.array([7, 3, 5]), vectors @ costs, params, 6) == [
        (3, False),
        (3, True),
        (5, False),
        (5, True),
        (7, False),
        (7, True),
    ]


def test_projection_fits_the_principal_directions():
    rng = np.random.default_rng(3)
    # Rank-3 data about a mean: three directions reproduce it exactly.
    directions = np.linalg.qr(rng.normal(size=(16, 3)))[0]
    mean = rng.uniform(size=16)
    vectors = (mean + rng.normal(size=(200, 3)) @ directions.T).astype(np.float32)
    got_mean, basis = index_module.fit_projection(vectors, dims=3)
    np.testing.assert_allclose(basis.T @ basis, np.eye(3), atol=1e-5)
    coords = index_module.project(vectors, got_mean, basis)
    np.testing.assert_allclose(got_mean + coords @ basis.T, vectors, atol=1e-4)
    # The first direction holds the most variance.
    assert coords[:, 0].var() >= coords[:, 1].var() >= coords[:, 2].var()


def test_two_step_scores_are_exact_where_kept_and_give_the_exact_shortlist():
    rng = np.random.default_rng(5)
    n, width, cols = 3000, 64, 2
    # Histogram-like vectors: a few topics plus noise, as word histograms are.
    topics = rng.dirichlet(np.full(width, 0.3), size=6)
    vectors = (rng.dirichlet(np.ones(6), size=n) @ topics) * rng.lognormal(0, 0.1, (n, width))
    vectors = (vectors / vectors.sum(axis=1, keepdims=True)).astype(np.float32)
    mean, basis = index_module.fit_projection(vectors, dims=8)
    snap = index_module.Snapshot(
        "s",
        "v",
        n,
        np.arange(n),
        vectors,
        np.zeros((n, 36), np.uint8),
        mean,
        basis,
        index_module.project(vectors, mean, basis),
    )
    costs = rng.uniform(0.1, 0.3, (width, cols)).astype(np.float32)
    at = rng.permutation(n)[:2500]
    terms = rng.uniform(0, 0.01, (n, cols)).astype(np.float32)
    exact = (vectors @ costs - terms)[at]
    got = index_module.RetrievalIndex._snapshot_scores(snap, at, costs, terms, best=400)
    kept = np.isfinite(got)
    assert 400 <= kept.sum() < 1000
    np.testing.assert_allclose(got[kept], exact[kept], rtol=1e-5)
    # The best 40 (a tenth of what is kept) are the exact ones.
    top = np.argsort(exact.ravel(), kind="stable")[:40]
    assert set(np.argsort(got.ravel(), kind="stable")[:40]) == set(top)
    # Without ``best`` (or with more than there are), every entry is exact.
    full = index_module.RetrievalIndex._snapshot_scores(snap, at, costs, terms, best=None)
    np.testing.assert_allclose(full, exact, rtol=1e-5)
    many = index_module.RetrievalIndex._snapshot_scores(snap, at, costs, terms, best=10**6)
    np.testing.assert_allclose(many, exact, rtol=1e-5)


def test_snapshot_projection_is_written_used_and_checked(
    library, small_index, figures, monkeypatch
):
    monkeypatch.setattr(index_module, "PROJECTION_DIMS", 4)
    infos = _add_all(library, figures)
    snap = library.index.snapshot()
    assert snap.coords is not None and snap.coords.shape == (len(snap.row_ids), 4)
    assert library.index.check() == []
    ids = [i.id for i in infos]
    query = _query(library, figures[0])
    # 24 sides, K = 1: the approximate step keeps 10 of them, and the one shortlisted is the
    # exact best.
    params = override(library.params, match__ranking__index_top_k=1)
    short = Matcher(library, params).shortlist(query, ids)
    rows = library.descriptor_rows_of(np.asarray(ids))
    vocab = library.index.vocabulary()
    from gbdb.matching.retrieve import query_coarse_shapes

    found, scores = library.index.scores(
        rows,
        word_costs(query, vocab.words),
        query_coarse_shapes(query),
        params.match.ranking.index_shape_weight,
    )
    assert found.all() and np.isfinite(scores).all()
    assert short == index_shortlist(np.asarray(ids), scores, params, 1)
    # Damaged coordinates are reported; a snapshot without a projection is scored in full.
    folder = library.db.root / "index" / snap.name
    coords = np.load(folder / "coords.npy")
    np.save(folder / "coords.npy", coords + 1.0)
    library.index._snapshot = None
    assert any("projection disagrees" in p for p in library.index.check())
    for f in ("mean.npy", "basis.npy", "coords.npy"):
        (folder / f).unlink()
    library.index._snapshot = None
    assert library.index.snapshot().coords is None
    assert Matcher(library, params).shortlist(query, ids) == short
    assert library.index.check() == []


def test_estimated_silhouettes_get_the_larger_shortlist(library, small_index, figures):
    infos = _add_all(library, figures)
    ids = [i.id for i in infos]
    params = override(
        library.params,
        match__ranking__index_top_k=4,
        match__ranking__estimated_index_top_k=10,
    )
    fig = figures[0]
    given = _query(library, fig)
    ys, xs = np.nonzero(fig.mask)
    box = (int(xs.min()), int(ys.min()), int(np.ptp(xs)) + 1, int(np.ptp(ys)) + 1)
    boxed = pipeline.prepare_query(fig.image, bbox=box, params=params)
    assert boxed.foreground != "mask"
    matcher = Matcher(library, params)
    assert len(matcher.shortlist(given, ids)) == 4
    assert len(matcher.shortlist(boxed, ids)) == 10
    # None falls back to index_top_k; the index off is off for every query.
    same = override(params, match__ranking__estimated_index_top_k=None)
    assert len(Matcher(library, same).shortlist(boxed, ids)) == 4
    off = override(params, match__ranking__index_top_k=None)
    assert len(Matcher(library, off).shortlist(boxed, ids)) == 2 * len(ids)
