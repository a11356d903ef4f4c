"""suggest_joints: an exemplar matched against the other labelled exemplars of its template."""

from __future__ import annotations

import numpy as np
import pytest

from gbdb import pipeline
from gbdb.demo import build_demo_database
from gbdb.errors import NotFoundError
from gbdb.imageio import encode_png
from gbdb.params import override
from gbdb.pipeline import settings_for, suggest_joints
from gbdb.skeleton import load_template


def suggest(lib, exemplar_id, top_k):
    """A suggestion from the best ``top_k`` exemplar sides of the prefilter."""
    params = override(settings_for("suggest"), match__ranking__prefilter_top_k=top_k)
    return suggest_joints(lib, exemplar_id, params=params)


@pytest.fixture(scope="module")
def walker_db(tmp_path_factory):
    lib, figures, held_out = build_demo_database(tmp_path_factory.mktemp("suggest") / "db", n=6)
    # The held-out walker goes in unlabelled: the case the label page asks about.
    info = pipeline.add_exemplar(
        lib, encode_png(held_out.image), mask=held_out.mask, decoded=held_out.image, sequence="new"
    )
    return lib, figures, held_out, info.id


def test_suggests_joints_of_an_unlabelled_exemplar_near_the_truth(walker_db):
    lib, _, held_out, new_id = walker_db
    s = suggest(lib, new_id, 6)
    assert s is not None
    skel = load_template("default14")
    assert list(s["joints"]) == list(skel.joints)
    assert s["exemplar"] != new_id and lib.get(s["exemplar"]).labelled
    assert isinstance(s["mirrored"], bool) and np.isfinite(s["cost"])
    conf = [j["confidence"] for j in s["joints"].values()]
    assert 0 <= min(conf) and max(conf) <= 1
    assert s["confidence"] == pytest.approx(np.mean(conf))
    xy = np.array([[j["x"], j["y"]] for j in s["joints"].values()])
    err = np.linalg.norm(xy - held_out.joints, axis=1)
    # Either side assignment: a side view does not show which leg is in front.
    alt = np.linalg.norm(xy[skel.mirror_permutation()] - held_out.joints, axis=1)
    height = held_out.bbox[3]
    assert min(err.mean(), alt.mean()) < 0.12 * height, (err.round(1), alt.round(1))


def test_a_labelled_exemplar_never_matches_itself(walker_db):
    lib, _, _, _ = walker_db
    first = lib.list()[0]
    s = suggest(lib, first.id, 3)
    assert s is not None and s["exemplar"] != first.id


def test_same_seed_same_suggestion(walker_db):
    lib, _, _, new_id = walker_db
    assert suggest(lib, new_id, 4) == suggest(lib, new_id, 4)


def test_none_without_another_labelled_exemplar(tmp_path, walkers):
    from gbdb.demo import figure_labels
    from gbdb.store.database import init_database
    from gbdb.store.library import Library

    lib = Library(init_database(tmp_path / "db"))
    fig = walkers[0]
    only = pipeline.add_exemplar(
        lib, encode_png(fig.image), mask=fig.mask, joints=figure_labels(fig), decoded=fig.image
    )
    assert suggest_joints(lib, only.id) is None
    other = walkers[1]
    bare = pipeline.add_exemplar(lib, encode_png(other.image), mask=other.mask, decoded=other.image)
    # The unlabelled one can borrow from the labelled one, not the other way round.
    assert suggest_joints(lib, bare.id)["exemplar"] == only.id
    assert suggest_joints(lib, only.id) is None
    with pytest.raises(NotFoundError):
        suggest_joints(lib, 999)


def test_a_saved_edit_is_seen_by_the_next_suggestion(tmp_path):
    from gbdb.joints import JointLabel
    from gbdb.store.database import open_database
    from gbdb.store.library import Library

    lib, _, held_out = build_demo_database(tmp_path / "db", n=3)
    bare = pipeline.add_exemplar(
        lib, encode_png(held_out.image), mask=held_out.mask, decoded=held_out.image
    )
    first = suggest(lib, bare.id, 2)
    # Move every joint of the exemplar it borrowed from by 6 px to the right and save.
    donor = lib.get(first["exemplar"])
    moved = [JointLabel(j.name, j.visibility, j.x + 6, j.y) for j in donor.joints]
    pipeline.set_joints(lib, donor.id, moved)
    again = suggest(lib, bare.id, 2)
    # The kept exemplars were refreshed: the same answer as a library opened afresh.
    fresh = suggest(Library(open_database(tmp_path / "db")), bare.id, 2)
    assert again == fresh
    assert again != first


@pytest.mark.slow
def test_a_saved_edit_is_seen_by_the_kept_pool_of_workers(tmp_path, monkeypatch):
    """The kept matcher's workers hold exemplars of their own; a save reaches them too."""
    import gbdb.pipeline.suggest as suggest_module
    from gbdb.joints import JointLabel
    from gbdb.store.database import open_database
    from gbdb.store.library import Library

    monkeypatch.setattr(suggest_module, "POOL_MIN_CANDIDATES", 2)
    lib, _, held_out = build_demo_database(tmp_path / "db", n=4)
    bare = pipeline.add_exemplar(
        lib, encode_png(held_out.image), mask=held_out.mask, decoded=held_out.image
    )
    first = suggest(lib, bare.id, 6)
    (matcher,) = suggest_module._MATCHERS[lib].values()
    assert matcher.workers == 2 and matcher._pool is not None
    donor = lib.get(first["exemplar"])
    moved = [JointLabel(j.name, j.visibility, j.x + 6, j.y) for j in donor.joints]
    pipeline.set_joints(lib, donor.id, moved)
    again = suggest(lib, bare.id, 6)
    monkeypatch.setattr(suggest_module, "POOL_MIN_CANDIDATES", 1000)
    fresh = suggest(Library(open_database(tmp_path / "db")), bare.id, 6)
    assert again == fresh
    assert again != first
    matcher.close()
