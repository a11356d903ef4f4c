"""Malformed COCO annotations are refused one by one, each with one line naming its field, and
leave nothing behind; the rest of the file imports."""

from __future__ import annotations

import json
import math

import pytest

from gbdb import rle
from gbdb.demo import figure_labels
from gbdb.errors import InputError
from gbdb.formats.coco import V_OF, coco_queries, import_coco
from gbdb.imageio import encode_png
from gbdb.skeleton import load_template

NAMES = list(load_template("default14").joints)


def keypoints(fig) -> list:
    by_name = {j.name: j for j in figure_labels(fig)}
    out = []
    for name in NAMES:
        j = by_name[name]
        out += [j.x, j.y, V_OF[j.visibility]]
    return out


def base_doc(fig) -> dict:
    """One image and one good person in it; the tests add bad annotations beside it."""
    h, w = fig.image.shape[:2]
    return {
        "images": [{"id": 1, "file_name": "img.png", "width": w, "height": h}],
        "annotations": [
            {
                "id": 1,
                "image_id": 1,
                "category_id": 1,
                "bbox": list(fig.bbox),
                "keypoints": keypoints(fig),
                "segmentation": rle.encode(fig.mask),
            }
        ],
        "categories": [{"id": 1, "name": "person", "keypoints": NAMES}],
    }


def bad(fig, ann_id, **fields) -> dict:
    """The good annotation with some fields replaced."""
    ann = dict(base_doc(fig)["annotations"][0], id=ann_id)
    ann.update(fields)
    return ann


def with_v(kp, value):
    kp = list(kp)
    kp[2] = value
    return kp


def descriptor_files(db_path):
    return sorted(p.name for p in db_path.rglob("*.h5"))


def test_each_malformed_field_is_refused_with_its_name(library, db_path, walkers, tmp_path):
    fig = walkers[0]
    (tmp_path / "img.png").write_bytes(encode_png(fig.image))
    h, w = fig.image.shape[:2]
    doc = base_doc(fig)
    kp = keypoints(fig)
    doc["images"] += [
        {"id": 2, "file_name": 7, "width": w, "height": h},
        {"id": 3, "file_name": "img.png", "width": w, "height": h, "sequence": {"a": 1}},
        {"id": 4, "file_name": "img.png", "width": w, "height": h},
        {"id": 4, "file_name": "img.png", "width": w, "height": h},
    ]
    x, y, bw, bh = fig.bbox
    cases = {
        21: (dict(keypoints=5), "keypoints 5 is not a list"),
        22: (dict(keypoints="12 40 2"), "keypoints '12 40 2' is not a list"),
        23: (dict(keypoints=with_v(kp, None)), f"keypoints[2] ({NAMES[0]} v) None is not 0, 1"),
        24: (dict(bbox=[x, "12", bw, bh]), "bbox[1] '12' is not a number"),
        25: (dict(segmentation={"size": [h, w], "counts": {"a": 1}}), "segmentation counts"),
        26: (dict(segmentation=[[{"x": 1}, {"y": 2}]]), "segmentation[0][0] {'x': 1} is not"),
        27: (dict(image_id=2), "image 2 file_name is int 7, not a file name"),
        28: (dict(image_id=3, bbox=[x + 1, y, bw, bh]), "image 3 sequence {'a': 1} is not a str"),
        29: (dict(bbox=[math.nan, y, bw, bh]), "bbox[0] nan is not finite"),
        30: (dict(bbox=[x, y, math.inf, bh]), "bbox[2] inf is not finite"),
        31: (dict(keypoints=[math.inf, *kp[1:]]), f"keypoints[0] ({NAMES[0]} x) inf is not finite"),
        32: (dict(image_id=4), "image id 4 appears more than once"),
        33: (dict(image_id=4, bbox=[x + 2, y, bw, bh]), "image id 4 appears more than once"),
        34: (dict(segmentation={"size": [100000, 100000], "counts": [10**10]}), "does not match"),
        35: (dict(image_id=[1]), "image_id [1] is not an integer or string"),
        36: (dict(gbdb_part_masks={"tail": {"size": [h, w], "counts": "x"}}), "has no part 'tail'"),
        37: (dict(gbdb_part_masks={"left_thigh": {"size": [h, w], "counts": 3}}), "counts 3"),
        38: (dict(keypoints=[True, *kp[1:]]), f"keypoints[0] ({NAMES[0]} x) True is not a number"),
        39: (dict(segmentation=[[1, 2, 3]]), "segmentation[0] [1, 2, 3] is not a polygon"),
        40: (dict(segmentation="mask.png"), "segmentation 'mask.png' is neither polygons"),
        41: (dict(keypoints=[10**400, *kp[1:]]), "is not finite"),
    }
    doc["annotations"] += [bad(fig, i, **fields) for i, (fields, _) in cases.items()]
    f = tmp_path / "c.json"
    f.write_text(json.dumps(doc))
    rep = import_coco(library, f)

    assert [i.external_id for i in rep.added] == ["1"]
    assert not rep.existing
    refused = dict(rep.refused)
    # each bad annotation, and the image id given twice on its own
    assert len(refused) == len(rep.refused) == len(cases) + 1
    assert refused["image 4"] == (
        "image id 4 appears more than once in images; its annotations are refused"
    )
    for i, (_, reason) in cases.items():
        [(what, got)] = [
            (w, r) for w, r in rep.refused if w.rstrip(")").endswith(f"annotation {i}")
        ]
        assert reason.lower() in got.lower(), (i, got)
        assert "\n" not in got and len(f"{what}: {got}") < 200, (i, got)
    # nothing of the refused ones was written: the descriptors of one exemplar, no orphans
    assert len(descriptor_files(db_path)) == 1
    assert library.check().ok


def test_a_refused_sequence_leaves_no_descriptor_file(library, db_path, walkers, tmp_path):
    fig = walkers[0]
    (tmp_path / "img.png").write_bytes(encode_png(fig.image))
    doc = base_doc(fig)
    doc["images"][0]["sequence"] = {"name": "walk"}
    f = tmp_path / "c.json"
    f.write_text(json.dumps(doc))
    [(_, reason)] = import_coco(library, f).refused
    assert "sequence" in reason
    assert descriptor_files(db_path) == []
    assert library.list() == [] and library.check().ok


@pytest.mark.parametrize(
    "categories",
    [
        [{"id": 1, "name": "person", "keypoints": [{"a": 1}]}],
        [{"id": 1, "name": "person", "keypoints": ["a", "a"]}],
    ],
)
def test_unusable_keypoint_names_refuse_the_file(library, walkers, tmp_path, categories):
    doc = base_doc(walkers[0])
    doc["categories"] = categories
    f = tmp_path / "c.json"
    f.write_text(json.dumps(doc))
    with pytest.raises(InputError, match="not distinct joint names"):
        import_coco(library, f)


def test_malformed_keypoints_do_not_stop_a_derived_template(library, walkers, tmp_path):
    # the template is derived from the file's good annotations; the bad ones are refused after
    fig = walkers[0]
    (tmp_path / "img.png").write_bytes(encode_png(fig.image))
    doc = base_doc(fig)
    names = [f"j{i}" for i in range(14)]
    doc["categories"] = [
        {"id": 1, "name": "person", "keypoints": names, "skeleton": [[1, 2], [2, 3]]}
    ]
    doc["annotations"] += [
        bad(fig, 2, keypoints="x"),
        bad(fig, 3, keypoints=[None] * 42),
        bad(fig, 4, keypoints=[10**400] * 42),
    ]
    f = tmp_path / "c.json"
    f.write_text(json.dumps(doc))
    rep = import_coco(library, f)
    assert len(rep.added) == 1 and len(rep.refused) == 3


def test_match_queries_refuse_malformed_fields_with_their_name(walkers, tmp_path):
    doc = base_doc(walkers[0])
    f = tmp_path / "q.json"
    doc["annotations"][0]["bbox"] = [1, 2, "w", 4]
    f.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"annotation 1 bbox\[2\] 'w' is not a number"):
        coco_queries(f)
    doc["annotations"][0]["bbox"] = None
    doc["annotations"][0]["segmentation"] = [[{"x": 1}]]
    f.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"annotation 1 segmentation\[0\] .* is not a polygon"):
        coco_queries(f)
