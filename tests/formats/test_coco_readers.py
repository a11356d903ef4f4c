"""The COCO export read by other tools: pycocotools (COCO's own API) and datumaro (the dataset
framework under CVAT) load it and see the library's joints, visibility and silhouettes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import skip_or_fail

from gbdb import pipeline
from gbdb.demo import figure_labels
from gbdb.formats.coco import V_OF, export_coco
from gbdb.imageio import encode_png
from gbdb.joints import JointLabel

#: pycocotools' decode (2.0.11 under numpy 2) warns from its compiled part; pytest makes it an error.
COCO_DECODE_WARNING = (
    "ignore:__array__ implementation doesn't accept a copy keyword:DeprecationWarning"
)

REQUIRED_ANN = {
    "id",
    "image_id",
    "category_id",
    "iscrowd",
    "area",
    "bbox",
    "segmentation",
    "keypoints",
    "num_keypoints",
}


@pytest.fixture
def exported(library, walkers, tmp_path):
    """An export of exemplars added without COCO (no fields a source file carried): occluded,
    absent and never-placed joints, two people in one image, two images of one name."""
    infos = []
    for k, fig in enumerate(walkers[:3]):
        joints = figure_labels(fig)
        joints[2] = JointLabel(joints[2].name, "occluded", joints[2].x, joints[2].y)
        joints[4] = JointLabel(joints[4].name, "absent")
        if k == 1:
            joints = joints[:9]  # the rest never placed
        infos.append(
            pipeline.add_exemplar(
                library, encode_png(fig.image), mask=fig.mask, joints=joints, original_name="f.png"
            )
        )
    fig = walkers[0]
    x, y, w, h = fig.bbox
    infos.append(
        pipeline.add_exemplar(
            library,
            encode_png(fig.image),
            mask=fig.mask,
            bbox=(x + 1, y + 1, w - 2, h - 2),
            joints=[],
            original_name="f.png",
        )
    )
    # datumaro finds a COCO dataset's root by the annotations/ folder the file is in
    out = tmp_path / "export" / "annotations" / "person_keypoints_default.json"
    doc = export_coco(library, out)
    return library, infos, out, doc


def expected_keypoints(info, names) -> list:
    by_name = {j.name: j for j in info.joints}
    out = []
    for name in names:
        j = by_name.get(name)
        out += (
            [0, 0, 0] if j is None or j.visibility == "absent" else [j.x, j.y, V_OF[j.visibility]]
        )
    return out


def test_every_required_field_is_written(exported):
    _, _, _, doc = exported
    for ann in doc["annotations"]:
        assert REQUIRED_ANN <= ann.keys()
        assert ann["iscrowd"] == 0
    for im in doc["images"]:
        assert {"id", "file_name", "width", "height"} <= im.keys()
    [cat] = doc["categories"]
    assert {"id", "name", "supercategory", "keypoints", "skeleton"} <= cat.keys()
    assert all(1 <= a <= len(cat["keypoints"]) for e in cat["skeleton"] for a in e)


@pytest.mark.filterwarnings(COCO_DECODE_WARNING)
def test_pycocotools_reads_the_export(exported):
    try:
        from pycocotools import coco as coco_api
    except ImportError:
        skip_or_fail("pycocotools is not installed (pip install '.[test]')")
    library, infos, out, doc = exported
    coco = coco_api.COCO(str(out))
    [cat] = coco.loadCats(coco.getCatIds())
    names = cat["keypoints"]
    anns = coco.loadAnns(coco.getAnnIds())
    assert len(anns) == len(infos)
    # three images: two same-named files apart, and the pair of people in one image
    assert len(coco.getImgIds()) == 3
    for ann, info in zip(anns, infos, strict=True):
        img = coco.loadImgs(ann["image_id"])[0]
        assert (out.parent / img["file_name"]).is_file()
        assert np.allclose(ann["keypoints"], expected_keypoints(info, names))
        mask = coco.annToMask(ann).astype(bool)
        assert np.array_equal(mask, library.load_mask(info))
        assert ann["area"] == int(mask.sum())


def test_datumaro_reads_the_export(exported):
    # Not a test extra: installing it replaces the OpenCV build gbdb is tested with.
    pytest.importorskip(
        "datumaro",
        reason="datumaro is not installed: it is not a test extra, as it replaces OpenCV",
    )
    from datumaro.components.annotation import AnnotationType
    from datumaro.components.dataset import Dataset

    library, infos, out, doc = exported
    # datumaro reads images from images/ beside annotations/; the export keeps them beside the
    # file, so images/ points there
    (out.parent.parent / "images").symlink_to(out.parent)
    ds = Dataset.import_from(str(out), "coco_person_keypoints")
    items = list(ds)
    # one item per image: the same-named images are two items, the shared image one
    assert len(items) == 3
    assert all(Path(item.media.path).is_file() for item in items)
    label_names = [c.name for c in ds.categories()[AnnotationType.label]]
    points_cat = ds.categories()[AnnotationType.points]
    names = points_cat.items[label_names.index("person")].labels
    got = {}
    for item in items:
        for a in item.annotations:
            if a.type == AnnotationType.points:
                got[a.attributes.get("id", a.id)] = a
    assert len(got) == len(infos)
    for ann, info in zip(doc["annotations"], infos, strict=True):
        pts = got[ann["id"]]
        exp = np.array(expected_keypoints(info, names), float).reshape(-1, 3)
        xy = np.array(pts.points, float).reshape(-1, 2)
        vis = [int(v) for v in pts.visibility]
        assert vis == exp[:, 2].astype(int).tolist()
        shown = exp[:, 2] > 0
        # datumaro keeps coordinates to a hundredth of a pixel
        assert np.allclose(xy[shown], exp[shown, :2], atol=0.01)
