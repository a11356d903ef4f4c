"""A box query's appearance neighbours: the HOG vectors of boxes, the table kept with the
database, and the poses placed in the query's box."""

from __future__ import annotations

import numpy as np
import pytest

from gbdb.demo import build_demo_database, figure_labels
from gbdb.joints import joints_array
from gbdb.matching.match import Query
from gbdb.pipeline import add_exemplar
from gbdb.pipeline import appearance as table_module
from gbdb.pipeline.appearance import KIND, TABLE_KEY, AppearanceTable, appearance_members
from gbdb.segmentation import appearance as features
from gbdb.silhouette import mask_bbox
from gbdb.skeleton import load_template

MARGIN = 0.1


def test_the_mirrored_vector_is_the_plain_vector_of_the_flipped_image():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (90, 70, 3), dtype=np.uint8)
    box = (12.0, 8.0, 30.0, 60.0)
    vec = features.box_appearance(image, box, MARGIN)
    assert vec.shape == (2, features.DIM) and vec.dtype == np.uint8
    flipped = np.ascontiguousarray(image[:, ::-1])
    x, y, w, h = box
    back = features.box_appearance(flipped, (70 - x - w, y, w, h), MARGIN)
    np.testing.assert_array_equal(back[0], vec[1])
    np.testing.assert_array_equal(back[1], vec[0])
    d = features.appearance_distances(vec[:1], vec)
    assert d[0, 0] == 0 and d[0, 1] > 0


def test_box_placement_scales_each_axis_and_mirrors_with_sides_swapped():
    skel = load_template("parse14")
    perm = skel.mirror_permutation()
    joints = np.random.default_rng(1).uniform(10, 50, (len(skel.joints), 2))
    box = (10.0, 10.0, 40.0, 40.0)
    np.testing.assert_allclose(features.box_placed(joints, box, box, False, perm), joints)
    wide = features.box_placed(joints, box, (0.0, 0.0, 80.0, 20.0), False, perm)
    np.testing.assert_allclose(wide[:, 0], (joints[:, 0] - 10) * 2)
    np.testing.assert_allclose(wide[:, 1], (joints[:, 1] - 10) / 2)
    once = features.box_placed(joints, box, box, True, perm)
    np.testing.assert_allclose(once[perm][:, 0], 60.0 - joints[:, 0])
    np.testing.assert_allclose(features.box_placed(once, box, box, True, perm), joints)


@pytest.fixture
def demo(tmp_path, monkeypatch):
    monkeypatch.setattr(table_module, "_TABLES", {})
    lib, figures, held = build_demo_database(tmp_path / "db", n=6)
    return lib, figures, held


def box_query(fig, mask) -> Query:
    """A query that carries only what the appearance neighbours read: its image and box."""
    box = tuple(float(v) for v in mask_bbox(mask))
    return Query(
        features=None, image=fig.image, mask=None, foreground="box", height=box[3], bbox=box
    )


def test_an_exemplar_own_image_and_box_finds_it_first(demo, monkeypatch):
    lib, figures, _ = demo
    infos = [i for i in lib.list() if i.labelled]
    ids = np.array([i.id for i in infos])
    rows = lib.descriptor_rows_of(ids)
    skel = lib.skeleton(infos[0].template)
    target = infos[2]
    query = box_query(figures[2], lib.load_mask(target))
    got = appearance_members(lib, query, ids, rows, skel, 3, MARGIN)
    assert got.members[0] == (target.id, False) and got.distances[0] == 0
    assert list(got.distances) == sorted(got.distances) and len(got.members) == 3
    # Its own joints come back where they are (its box is the query's).
    xy, vis = joints_array(target.joints, skel)
    np.testing.assert_allclose(got.joints[0][vis > 0], xy[vis > 0], atol=1e-6)
    # Not a candidate, it is not a member.
    others = ids != target.id
    got = appearance_members(lib, query, ids[others], rows[others], skel, 3, MARGIN)
    assert target.id not in {e for e, _ in got.members}


def test_the_table_is_kept_with_the_database_and_grows_by_the_new_rows(demo, monkeypatch):
    lib, figures, held = demo
    computed = []
    real = table_module.box_appearance

    def counting(image, box, margin, mirrored=True):
        computed.append(box)
        return real(image, box, margin, mirrored)

    monkeypatch.setattr(table_module, "box_appearance", counting)
    ids = np.array([i.id for i in lib.list()])
    query = box_query(figures[0], figures[0].mask)
    skel = lib.skeleton(lib.list()[0].template)
    appearance_members(lib, query, ids, lib.descriptor_rows_of(ids), skel, 2, MARGIN)
    assert len(computed) == 6 + 1  # every exemplar, and the query
    stored = AppearanceTable.from_bytes(lib.derived.read(KIND, TABLE_KEY))
    assert stored is not None and len(stored.keys) == 6
    # A new process (no table in memory) reads the stored one and computes only the query's.
    monkeypatch.setattr(table_module, "_TABLES", {})
    computed.clear()
    appearance_members(lib, query, ids, lib.descriptor_rows_of(ids), skel, 2, MARGIN)
    assert len(computed) == 1
    # One exemplar more: only its row is computed, and the stored table has seven.
    from conftest import write_png

    path = write_png(lib.db.root.parent / "held.png", held.image)
    add_exemplar(lib, path, mask=held.mask, joints=figure_labels(held), template=held.skeleton)
    ids = np.array([i.id for i in lib.list()])
    computed.clear()
    appearance_members(lib, query, ids, lib.descriptor_rows_of(ids), skel, 2, MARGIN)
    assert len(computed) == 1 + 1
    assert len(AppearanceTable.from_bytes(lib.derived.read(KIND, TABLE_KEY)).keys) == 7


def test_a_damaged_table_is_made_again(demo):
    lib, figures, _ = demo
    lib.derived.write(KIND, TABLE_KEY, b"not a table")
    assert AppearanceTable.from_bytes(lib.derived.read(KIND, TABLE_KEY)) is None
    ids = np.array([i.id for i in lib.list()])
    skel = lib.skeleton(lib.list()[0].template)
    query = box_query(figures[1], figures[1].mask)
    got = appearance_members(lib, query, ids, lib.descriptor_rows_of(ids), skel, 1, MARGIN)
    assert got is not None and len(got.members) == 1
    assert len(AppearanceTable.from_bytes(lib.derived.read(KIND, TABLE_KEY)).keys) == 6
    # A table cut short (a killed copy, a full disk) is made again too, never a crash.
    whole = lib.derived.read(KIND, TABLE_KEY)
    for damaged in (whole[: len(whole) // 2], b""):
        assert AppearanceTable.from_bytes(damaged) is None
