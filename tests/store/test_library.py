"""The library keeps catalog, descriptor files and images consistent."""

from __future__ import annotations

import numpy as np
import pytest

from gbdb import pipeline
from gbdb.demo import figure_labels
from gbdb.errors import DuplicateError, InputError, NotFoundError
from gbdb.imageio import encode_png
from gbdb.joints import JointLabel
from gbdb.store.library import ConflictError

pytestmark = []


def test_add_exemplar_stores_files_rows_and_descriptors(library, walkers):
    fig = walkers[0]
    info = pipeline.add_exemplar(
        library, encode_png(fig.image), mask=fig.mask, joints=figure_labels(fig), sequence="s1"
    )
    assert info.image_file.is_file() and info.mask_file.is_file()
    assert info.width == fig.image.shape[1] and info.height == fig.image.shape[0]
    assert info.n_points and 150 <= info.n_points <= 300
    assert [j.name for j in info.joints] == list(library.skeleton("default14").joints)
    assert np.array_equal(library.load_mask(info), fig.mask)
    feats, parts = library.load_features(info)
    assert feats.xy.shape == (info.n_points, 2)
    assert parts.shape == (info.n_points,)
    # the points fall on the figure's parts; most of them get a part label
    assert np.mean(parts >= 0) > 0.9
    assert info.sequence == "s1" and not info.mask_estimated


def test_same_person_twice_is_reported_and_not_added(library, walkers, db_path):
    from conftest import snapshot

    fig = walkers[0]
    pipeline.add_exemplar(library, encode_png(fig.image), mask=fig.mask)
    before = snapshot(db_path)
    with pytest.raises(DuplicateError, match="already exemplar 1"):
        pipeline.add_exemplar(library, encode_png(fig.image), mask=fig.mask)
    assert snapshot(db_path) == before
    assert library.count() == 1


def test_two_people_in_one_image_share_the_stored_image(library, walkers):
    a, b = walkers[0], walkers[1]
    # put two figures side by side in one image
    img = np.concatenate([a.image, b.image], axis=1)
    ma = np.concatenate([a.mask, np.zeros_like(b.mask)], axis=1)
    mb = np.concatenate([np.zeros_like(a.mask), b.mask], axis=1)
    data = encode_png(img)
    e1 = pipeline.add_exemplar(library, data, mask=ma)
    e2 = pipeline.add_exemplar(library, data, mask=mb)
    assert e1.id != e2.id
    assert e1.image_file == e2.image_file
    assert e1.bbox != e2.bbox
    library.remove_exemplar(e1.id)
    assert e2.image_file.is_file(), "the image is still used by the second person"
    library.remove_exemplar(e2.id)
    assert not e2.image_file.exists()
    assert pipeline.check(library).ok


def test_silhouette_estimated_by_grabcut_from_joints(library):
    from gbdb import synth

    # a plain background: GrabCut cannot tell clutter blobs inside the box from the person
    fig = synth.render_figure(synth.walking_pose(0.3), background="plain", rng=2)
    info = pipeline.add_exemplar(library, encode_png(fig.image), joints=figure_labels(fig))
    assert info.mask_estimated
    est = library.load_mask(info)
    inter = np.logical_and(est, fig.mask).sum()
    union = np.logical_or(est, fig.mask).sum()
    assert inter / union > 0.75, "GrabCut should find most of the figure on its background"


def test_no_silhouette_source_is_refused(library, walkers):
    with pytest.raises(InputError, match="no silhouette"):
        pipeline.add_exemplar(library, encode_png(walkers[0].image))


def test_set_joints_bumps_version_and_refuses_stale_saves(library, walkers):
    fig = walkers[0]
    info = pipeline.add_exemplar(library, encode_png(fig.image), mask=fig.mask)
    assert info.joints == [] and info.version == 1
    joints = figure_labels(fig)
    joints[3] = JointLabel(joints[3].name, "occluded", joints[3].x, joints[3].y)
    joints[4] = JointLabel(joints[4].name, "absent")
    after = pipeline.set_joints(library, info.id, joints, expected_version=1)
    assert after.version == 2
    got = {j.name: j for j in after.joints}
    assert got[joints[3].name].visibility == "occluded"
    assert got[joints[4].name].visibility == "absent" and got[joints[4].name].x is None
    _, parts = library.load_features(after)
    assert np.mean(parts >= 0) > 0.9, "labelling re-labels the points by part"
    with pytest.raises(ConflictError) as err:
        pipeline.set_joints(library, info.id, joints[:2], expected_version=1)
    assert err.value.current_version == 2
    assert len(library.get(info.id).joints) == len(joints)


def test_unknown_joint_and_outside_image_are_refused(library, walkers):
    fig = walkers[0]
    info = pipeline.add_exemplar(library, encode_png(fig.image), mask=fig.mask)
    with pytest.raises(InputError, match="unknown joint 'nose'"):
        pipeline.set_joints(library, info.id, [JointLabel("nose", "visible", 1, 1)])
    with pytest.raises(InputError, match="outside"):
        pipeline.set_joints(library, info.id, [JointLabel("head", "visible", 1e4, 1)])
    h, w = fig.image.shape[:2]
    with pytest.raises(InputError, match="outside"):
        pipeline.set_joints(library, info.id, [JointLabel("head", "visible", 10, h + 2.5)])
    assert library.get(info.id).version == 1
    # a foot clicked on the frame's very edge, a fraction outside, is kept as given
    edge = pipeline.set_joints(library, info.id, [JointLabel("left_ankle", "visible", 10, h + 0.6)])
    assert edge.joints[0].y == h + 0.6


def test_part_masks_edit_replace_and_reset(library, walkers):
    fig = walkers[1]
    info = pipeline.add_exemplar(
        library, encode_png(fig.image), mask=fig.mask, joints=figure_labels(fig)
    )
    defaults = pipeline.part_masks(library, info)
    assert set(defaults) == set(library.skeleton("default14").part_names)
    union = np.zeros_like(fig.mask)
    for m in defaults.values():
        assert not np.any(m & ~fig.mask), "default part masks stay inside the silhouette"
        union |= m
    assert np.array_equal(union, fig.mask), "every foreground pixel has a part"
    edited = np.zeros_like(fig.mask)
    edited[10:40, 10:40] = True
    info2 = pipeline.set_part_masks(library, info.id, {"torso": edited})
    assert info2.edited_parts == ["torso"]
    assert np.array_equal(pipeline.part_masks(library, info2)["torso"], edited)
    with pytest.raises(InputError, match="does not match"):
        pipeline.set_part_masks(library, info.id, {"torso": edited[:-1]})
    with pytest.raises(NotFoundError):
        pipeline.set_part_masks(library, info.id, {"tail": edited})
    info3 = pipeline.set_part_masks(library, info.id, {"torso": None})
    assert info3.edited_parts == []
    assert np.array_equal(pipeline.part_masks(library, info3)["torso"], defaults["torso"])


def test_check_finds_orphans_and_repair_quarantines_them(library, walkers, db_path):
    fig = walkers[0]
    info = pipeline.add_exemplar(library, encode_png(fig.image), mask=fig.mask)
    assert pipeline.check(library).ok
    orphan = db_path / "images" / "ab" / "abandoned.png.tmp-1-x"
    orphan.parent.mkdir(parents=True, exist_ok=True)
    orphan.write_bytes(b"half a file")
    report = pipeline.check(library)
    assert not report.ok and orphan in report.orphans
    fixed = pipeline.check(library, repair=True)
    assert fixed.repaired and not orphan.exists()
    assert list((db_path / "quarantine").rglob("abandoned.png.tmp-1-x"))
    assert pipeline.check(library).ok
    assert library.get(info.id).image_file.is_file()


def test_repair_recomputes_a_lost_descriptor_file(library, walkers, db_path):
    fig = walkers[0]
    info = pipeline.add_exemplar(library, encode_png(fig.image), mask=fig.mask)
    for f in (db_path / "descriptors").glob("*.h5"):
        f.unlink()
    report = pipeline.check(library)
    assert report.missing_descriptors == [info.id]
    pipeline.check(library, repair=True)
    assert pipeline.check(library).ok
    feats, _ = library.load_features(library.get(info.id))
    assert len(feats.xy) == info.n_points


def test_reindex_after_a_parameter_change(library, walkers, db_path):
    import dataclasses

    from gbdb.errors import ParameterMismatchError
    from gbdb.params import DEFAULT
    from gbdb.store.library import Library

    fig = walkers[0]
    info = pipeline.add_exemplar(library, encode_png(fig.image), mask=fig.mask)
    changed = dataclasses.replace(
        DEFAULT, sampling=dataclasses.replace(DEFAULT.sampling, n_exemplar_points=120)
    )
    lib2 = Library(library.db, changed)
    with pytest.raises(ParameterMismatchError, match="reindex"):
        lib2.load_features(lib2.get(info.id))
    assert pipeline.reindex(lib2) == 1
    feats, _ = lib2.load_features(lib2.get(info.id))
    assert 80 <= len(feats.xy) <= 130
    assert pipeline.reindex(lib2) == 0, "resumable: nothing left to do"
    assert pipeline.check(lib2).ok
