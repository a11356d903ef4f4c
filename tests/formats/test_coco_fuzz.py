"""COCO import under generated input: every annotation is added, refused with one line, or found
already there, never a traceback; and a refused annotation leaves no trace, since the database
equals an import of the accepted annotations alone."""

from __future__ import annotations

import copy
import hashlib
import json
import math
import os
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from gbdb import rle
from gbdb.demo import figure_labels
from gbdb.errors import GbdbError
from gbdb.formats.coco import V_OF, import_coco
from gbdb.imageio import encode_png
from gbdb.skeleton import load_template
from gbdb.store.database import init_database
from gbdb.store.library import Library

NAMES = list(load_template("default14").joints)

#: A fixed seed and few examples: each accepted annotation computes descriptors. A longer run:
#: GBDB_FUZZ_EXAMPLES=500 (see docs/coco-export.md, "Tests").
FIXED = settings(
    max_examples=int(os.environ.get("GBDB_FUZZ_EXAMPLES", "40")),
    derandomize=True,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

#: Any JSON value, the awkward ones included (NaN, infinities, integers past float's range).
json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**20), 10**400)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=4), inner, max_size=3)
    ),
    max_leaves=8,
)

FIELDS = [
    "id",
    "image_id",
    "keypoints",
    "bbox",
    "segmentation",
    "mask_file",
    "gbdb_part_masks",
    "gbdb_unlabelled",
]


@st.composite
def mutation(draw):
    """How one annotation is spoiled: a field replaced, one number in a list replaced, an image
    field replaced, or nothing."""
    kind = draw(st.sampled_from(["none", "field", "element", "image"]))
    if kind == "field":
        return ("field", draw(st.sampled_from(FIELDS)), draw(json_values))
    if kind == "element":
        name = draw(st.sampled_from(["keypoints", "bbox"]))
        return ("element", name, draw(st.integers(0, 41)), draw(json_values))
    if kind == "image":
        return ("image", draw(st.sampled_from(["file_name", "sequence", "id"])), draw(json_values))
    return ("none",)


def keypoints(fig) -> list:
    by_name = {j.name: j for j in figure_labels(fig)}
    return [v for n in NAMES for v in (by_name[n].x, by_name[n].y, V_OF[by_name[n].visibility])]


def build(fig, mutations) -> dict:
    h, w = fig.image.shape[:2]
    x, y, bw, bh = fig.bbox
    doc = {"images": [], "annotations": [], "categories": [{"id": 1, "keypoints": NAMES}]}
    for k, m in enumerate(mutations):
        # one image record per annotation (the same picture), so an image field spoils one
        im = {"id": 100 + k, "file_name": "img.png", "width": w, "height": h, "sequence": "s"}
        ann = {
            "id": k + 1,
            "image_id": 100 + k,
            "category_id": 1,
            "bbox": [x + k, y, bw - 2 * k, bh],  # boxes apart: none is another's duplicate
            "keypoints": keypoints(fig),
            "segmentation": rle.encode(fig.mask),
        }
        if m[0] == "field":
            ann[m[1]] = m[2]
        elif m[0] == "element":
            ann[m[1]][m[2] % len(ann[m[1]])] = m[3]
        elif m[0] == "image":
            im[m[1]] = m[2]
        doc["images"].append(im)
        doc["annotations"].append(ann)
    return doc


def catalog_view(lib: Library) -> list:
    """The catalog's content without what differs from one import to another (uids, times)."""
    out = []
    for i in lib.list():
        out.append(
            (
                i.external_id,
                i.image_sha256,
                i.bbox,
                tuple(i.joints),
                i.sequence,
                i.mask_estimated,
                json.dumps(i.extra, sort_keys=True),
                hashlib.sha256(i.mask_file.read_bytes()).hexdigest(),
                tuple(i.edited_parts),
            )
        )
    return out


def files_view(root: Path) -> list:
    """Each stored file by folder and content; descriptors by folder only (their bytes hold the
    uid)."""
    out = []
    for p in sorted(root.rglob("*")):
        if p.is_file() and not p.name.startswith("catalog.sqlite"):
            folder = p.relative_to(root).parts[0]
            digest = "" if p.suffix == ".h5" else hashlib.sha256(p.read_bytes()).hexdigest()
            out.append((folder, digest))
    return sorted(out)


def fresh(root: Path) -> Library:
    return Library(init_database(root, url=f"sqlite:///{root}.sqlite"))


@pytest.mark.filterwarnings("ignore:Generating overly large repr")  # integers past 1e308
@FIXED
@given(st.lists(mutation(), min_size=1, max_size=3))
# the awkward inputs (NaN, infinity, null, huge integers, objects, names that leave the folder)
# tried on every run, whatever the generator draws
@example([("element", "bbox", 0, math.nan), ("none",)])
@example([("element", "bbox", 2, math.inf)])
@example([("element", "keypoints", 2, None), ("field", "keypoints", "12 40 2")])
@example([("element", "keypoints", 0, 10**400)])
@example([("image", "sequence", {"a": 1}), ("image", "file_name", 7)])
@example([("field", "segmentation", {"size": [2, 2], "counts": {"a": 1}})])
@example([("field", "segmentation", [[{"x": 1}]]), ("field", "keypoints", 5)])
@example([("image", "file_name", "../img.png"), ("image", "id", [1])])
def test_import_is_all_or_nothing_per_annotation(walkers, mutations):
    fig = walkers[0]
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        (d / "img.png").write_bytes(encode_png(fig.image))
        doc = build(fig, mutations)
        f = d / "c.json"
        f.write_text(json.dumps(doc))
        lib = fresh(d / "db")
        try:
            rep = import_coco(lib, f)
        except GbdbError as exc:  # only a file that cannot be used at all
            assert "\n" not in str(exc)
            lib.db.dispose()
            return
        seen = len(rep.added) + len(rep.refused) + len(rep.existing)
        assert seen >= len(doc["annotations"])  # a spoiled image id is refused on its own too
        for what, reason in rep.refused:
            assert reason and "\n" not in reason and "\n" not in what
        assert lib.check().ok

        accepted = {i.external_id for i in rep.added}
        alone = copy.deepcopy(doc)
        alone["annotations"] = [a for a in doc["annotations"] if str(a.get("id")) in accepted]
        used = [a["image_id"] for a in alone["annotations"]]
        alone["images"] = [im for im in doc["images"] if any(im["id"] == u for u in used)]
        g = d / "alone.json"
        g.write_text(json.dumps(alone))
        ref = fresh(d / "ref")
        ref_rep = import_coco(ref, g)
        assert not ref_rep.refused
        assert catalog_view(lib) == catalog_view(ref)
        assert files_view(d / "db") == files_view(d / "ref")
        lib.db.dispose()
        ref.db.dispose()
