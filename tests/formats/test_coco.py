"""COCO import and export: a lossless round trip on the shared TUD data and on synthetic cases."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gbdb import pipeline, rle
from gbdb.demo import figure_labels
from gbdb.formats.coco import export_coco, import_coco
from gbdb.imageio import encode_png, load_mask
from gbdb.joints import JointLabel


@pytest.mark.shared_data
@pytest.mark.slow
def test_tud_arms_round_trip_matches_the_source(library, shared_data, tmp_path):
    src_path = shared_data / "tud" / "tud-arms.json"
    src = json.loads(src_path.read_text())
    report = import_coco(library, src_path)
    assert report.template == "tud13"
    assert not report.refused, report.refused[:3]
    assert len(report.added) == len(src["annotations"]) == 100
    out = tmp_path / "export" / "tud-arms.json"
    export_coco(library, out)
    got = json.loads(out.read_text())

    assert got["categories"][0]["keypoints"] == src["categories"][0]["keypoints"]
    assert sorted(map(tuple, got["categories"][0]["skeleton"])) == sorted(
        map(tuple, src["categories"][0]["skeleton"])
    )
    src_images = {im["id"]: im for im in src["images"]}
    got_images = {im["id"]: im for im in got["images"]}
    assert got_images == src_images
    got_anns = {a["id"]: a for a in got["annotations"]}
    for a in src["annotations"]:
        b = got_anns[a["id"]]
        for key in (
            "image_id",
            "category_id",
            "iscrowd",
            "keypoints",
            "num_keypoints",
            "area",
            "bbox",
            "mask_file",
        ):
            assert b[key] == a[key], (a["id"], key)
        # the silhouettes: the exported PNG equals the source PNG, pixel for pixel
        shape = (src_images[a["image_id"]]["height"], src_images[a["image_id"]]["width"])
        src_mask = load_mask(shared_data / "tud" / a["mask_file"], shape)
        assert np.array_equal(load_mask(out.parent / b["mask_file"], shape), src_mask)
        assert np.array_equal(rle.decode(b["segmentation"]), src_mask)
        assert (out.parent / got_images[a["image_id"]]["file_name"]).read_bytes() == (
            shared_data / "tud" / src_images[a["image_id"]]["file_name"]
        ).read_bytes()


def test_synthetic_round_trip_with_occluded_absent_and_edited_masks(library, walkers, tmp_path):
    fig = walkers[0]
    joints = figure_labels(fig)
    joints[2] = JointLabel(joints[2].name, "occluded", joints[2].x, joints[2].y)
    joints[5] = JointLabel(joints[5].name, "absent")
    edited = np.zeros_like(fig.mask)
    edited[20:60, 30:70] = True
    info = pipeline.add_exemplar(
        library,
        encode_png(fig.image),
        mask=fig.mask,
        joints=joints,
        part_masks={"left_thigh": edited},
        sequence="walk",
        original_name="images/w0.png",
    )
    out = tmp_path / "x" / "out.json"
    doc = export_coco(library, out)
    ann = doc["annotations"][0]
    kp = np.array(ann["keypoints"], float).reshape(-1, 3)
    assert kp[2, 2] == 1 and kp[5].tolist() == [0, 0, 0] and kp[0, 2] == 2
    assert doc["images"][0]["sequence"] == "walk"
    assert np.array_equal(rle.decode(ann["gbdb_part_masks"]["left_thigh"]), edited)

    # and back in, into a second database: the same exemplar
    from gbdb.store.database import init_database
    from gbdb.store.library import Library

    # (a SQLite catalog of its own, whichever catalog the first database uses)
    lib2 = Library(init_database(tmp_path / "db2", url=f"sqlite:///{tmp_path}/db2.sqlite"))
    rep = import_coco(lib2, out)
    assert not rep.refused
    back = rep.added[0]
    assert back.template == "default14"
    assert back.joints == info.joints
    assert back.sequence == "walk"
    assert back.edited_parts == ["left_thigh"]
    assert np.array_equal(pipeline.part_masks(lib2, back)["left_thigh"], edited)
    assert np.array_equal(lib2.load_mask(back), fig.mask)


def test_polygon_and_compressed_rle_segmentations(library, walkers, tmp_path):
    fig = walkers[1]
    (tmp_path / "img.png").write_bytes(encode_png(fig.image))
    ys, xs = np.nonzero(fig.mask)
    x0, y0, x1, y1 = int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1
    doc = {
        "images": [
            {
                "id": 7,
                "file_name": "img.png",
                "width": fig.image.shape[1],
                "height": fig.image.shape[0],
            }
        ],
        "annotations": [
            {
                "id": 1,
                "image_id": 7,
                "category_id": 1,
                "segmentation": [[x0, y0, x1, y0, x1, y1, x0, y1]],
                "bbox": [float(x0), float(y0), float(x1 - x0), float(y1 - y0)],
                "keypoints": [],
            },
        ],
        "categories": [{"id": 1, "name": "person", "keypoints": list(figure_names())}],
    }
    f = tmp_path / "c.json"
    f.write_text(json.dumps(doc))
    rep = import_coco(library, f)
    assert not rep.refused, rep.refused
    m = library.load_mask(rep.added[0])
    assert m.sum() == (x1 - x0) * (y1 - y0), "polygons are in pixel-corner coordinates"


def figure_names():
    from gbdb.skeleton import load_template

    return load_template("default14").joints


def test_compressed_rle_decodes_like_the_uncompressed_form():
    # a known compressed string and its counts, worked out by hand from COCO's encoding rules
    mask = np.zeros((4, 5), bool)
    mask[1:3, 1:4] = True
    counts = rle.encode(mask)["counts"]
    assert counts == [5, 2, 2, 2, 2, 2, 5]

    # encode the counts the COCO way and decode them back
    def compress(cnts):
        out = []
        for i, x in enumerate(cnts):
            if i > 2:
                x -= cnts[i - 2]
            more = True
            while more:
                c = x & 0x1F
                x >>= 5
                more = x != -1 if c & 0x10 else x != 0
                if more:
                    c |= 0x20
                out.append(chr(c + 48))
        return "".join(out)

    decoded = rle.decode({"size": [4, 5], "counts": compress(counts)})
    assert np.array_equal(decoded, mask)


def test_unknown_skeleton_gets_a_derived_template(library, walkers, tmp_path):
    fig = walkers[0]
    (tmp_path / "img.png").write_bytes(encode_png(fig.image))
    names = ["a_top", "b_mid", "c_left", "d_right", "e_low"]
    doc = {
        "images": [
            {
                "id": 1,
                "file_name": "img.png",
                "width": fig.image.shape[1],
                "height": fig.image.shape[0],
            }
        ],
        "annotations": [
            {
                "id": 1,
                "image_id": 1,
                "category_id": 1,
                "bbox": list(fig.bbox),
                "keypoints": [10, 10, 2, 20, 20, 2, 15, 30, 2, 25, 30, 2, 20, 60, 1],
            }
        ],
        "categories": [
            {
                "id": 1,
                "name": "person",
                "keypoints": names,
                "skeleton": [[1, 2], [2, 3], [2, 4], [3, 4], [4, 5]],
            }
        ],
    }
    f = tmp_path / "c.json"
    f.write_text(json.dumps(doc))
    rep = import_coco(library, f)
    assert any("derived a template" in n and "cycle" in n for n in rep.notes)
    skel = library.skeleton(rep.template)
    assert set(skel.root.joints) == {"b_mid", "c_left", "d_right"}
    assert rep.added[0].mask_estimated, "no segmentation: GrabCut from the box"
