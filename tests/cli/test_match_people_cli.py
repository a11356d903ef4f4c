"""``gbdb match PHOTO`` with no mask, plate or box: everyone found is posed, nobody is exit 1."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import run_cli as run
from PIL import Image

from gbdb.demo import build_demo_database
from gbdb.imageio import encode_png
from gbdb.segmentation.detect import box_iou

FAST = ["--workers", "1", "--refine", "none", "--top-k", "4"]


@pytest.fixture(scope="module")
def photos(tmp_path_factory):
    """24 labelled walkers, a photo of two others side by side and an empty photo."""
    from test_detect import N_TRAIN, empty_photo, two_walkers

    root = tmp_path_factory.mktemp("people-cli")
    lib, _, _ = build_demo_database(root / "db", n=N_TRAIN)
    lib.db.dispose()
    photo, truth = two_walkers()
    (root / "two.png").write_bytes(encode_png(photo))
    (root / "empty.png").write_bytes(encode_png(empty_photo()))
    return root, truth


def test_two_people_in_the_json_each_with_box_score_and_joints(capsys, photos):
    root, truth = photos
    code, out, err = run(capsys, "match", root / "two.png", "--db", root / "db", "--json", *FAST)
    assert code == 0, err
    doc = json.loads(out)
    assert doc["version"] == 5 and doc["foreground"] == "detect"
    assert len(doc["people"]) == 2 and doc["people_found"] == 2
    assert doc["boxes_proposed"] >= 2
    for person in doc["people"]:
        assert isinstance(person["score"], float)
        # Confirmed by its match: the person score passed the threshold.
        assert person["person_score"] > 0.0
        assert person["foreground"] == "box"
        assert set(person["joints"]) == set(doc["best"]["joints"])
        assert max(box_iou(person["box"], t) for t in truth) >= 0.5
    # The single-person fields are the best detection's.
    assert doc["people"][0]["joints"] == doc["best"]["joints"]
    assert doc["people"][0]["score"] >= doc["people"][1]["score"]


def test_text_out_picture_and_max_people(capsys, photos, tmp_path):
    root, _ = photos
    pic = tmp_path / "people.png"
    code, out, err = run(
        capsys, "match", root / "two.png", "--db", root / "db", "--out", pic, *FAST
    )  # fmt: skip
    assert code == 0, err
    assert "2 people confirmed of" in out and "person 1: box" in out and "person 2: box" in out
    assert "found by the person detector" in out
    assert "the library holds no empty photos; if it finds people" in err
    with Image.open(pic) as im:
        assert im.size[0] == 2 * 480 and im.size[1] > 2 * 320  # enlarged, with a legend below
        rgb = np.asarray(im.convert("RGB"))
    from gbdb.draw import BOX_COLOUR, OUTLINE_COLOUR

    for colour in (BOX_COLOUR, OUTLINE_COLOUR):
        assert (rgb[: 2 * 320] == colour).all(axis=2).sum() > 100  # boxes and outlines drawn
    code, out, err = run(
        capsys, "match", root / "two.png", "--db", root / "db", "--max-people", "1", *FAST
    )  # fmt: skip
    assert code == 0, err
    assert "person found: box" in out and "person 2" not in out
    assert run(capsys, "match", root / "two.png", "--db", root / "db", "--max-people", "0")[0] == 2


def test_explain_draws_the_box_and_silhouette(capsys, photos, tmp_path):
    root, _ = photos
    pic = tmp_path / "why.png"
    code, out, err = run(
        capsys, "match", root / "two.png", "--db", root / "db", "--explain", pic, *FAST
    )  # fmt: skip
    assert code == 0, err
    from gbdb.draw import BOX_COLOUR

    rgb = np.asarray(Image.open(pic).convert("RGB"))
    assert (rgb == BOX_COLOUR).all(axis=2).sum() > 100


def test_an_empty_photo_is_no_person_and_exit_1(capsys, photos):
    root, _ = photos
    code, out, err = run(capsys, "match", root / "empty.png", "--db", root / "db", *FAST)
    assert code == 1
    assert err.strip() == f"gbdb: error: {root / 'empty.png'}: no person found"
    assert out == ""
    code, out, _ = run(
        capsys, "match", root / "empty.png", "--db", root / "db", "--json", *FAST
    )  # fmt: skip
    doc = json.loads(out)
    assert code == 1 and doc["people"] == [] and doc["people_found"] == 0
    assert doc["boxes_proposed"] == 0  # the detector proposed nothing in this one


def test_batch_results_one_per_person_and_none_for_an_empty_photo(capsys, photos, tmp_path):
    root, _ = photos
    results = tmp_path / "r.json"
    code, out, err = run(
        capsys, "match", root / "two.png", root / "empty.png", "--results", results,
        "--db", root / "db", *FAST,
    )  # fmt: skip
    assert code == 0, err
    got = json.loads(results.read_text())
    assert [r["image_id"] for r in got] == ["two.png", "two.png"]
    for r in got:
        assert len(r["bbox"]) == 4 and isinstance(r["detection_score"], float)
        assert 0 <= r["score"] <= 1
    assert f"skipped {root / 'empty.png'}: no person found" in out
