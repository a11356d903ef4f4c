"""``gbdb import coco`` run again on the same file: one summary line, and --skip-existing."""

from __future__ import annotations

import json

import pytest
from conftest import run_cli as run
from gbdb.cli.app import main

from gbdb.demo import build_demo_database


@pytest.fixture(scope="module")
def coco_file(tmp_path_factory):
    """A COCO file of four walkers (exported from a demo database), images beside it."""
    root = tmp_path_factory.mktemp("import-cli")
    lib, _, _ = build_demo_database(root / "demo", n=4)
    lib.db.dispose()
    assert (
        main(["export", "coco", str(root / "coco" / "people.json"), "--db", str(root / "demo")])
        == 0
    )
    return root / "coco" / "people.json"


def test_import_again_refuses_in_one_line_or_skips(capsys, tmp_path, coco_file):
    db = tmp_path / "db"
    run(capsys, "init", "--db", db)
    code, out, err = run(capsys, "import", "coco", coco_file, "--db", db)
    assert code == 0, err
    assert "imported 4 exemplars" in out
    # Again: refused, but in one line that says how to skip them, not one line per person.
    code, out, err = run(capsys, "import", "coco", coco_file, "--db", db)
    assert code == 1
    lines = err.splitlines()
    assert lines == ["refused 4 people already in the database (--skip-existing skips them)"]
    assert "imported 0 exemplars" in out and "refused 4" in out
    code, out, err = run(capsys, "import", "coco", coco_file, "--db", db, "--skip-existing")
    assert code == 0, err
    assert err == ""
    assert "imported 0 exemplars" in out and "skipped 4 already in the database" in out
    assert "refused 0" in out
    code, out, _ = run(capsys, "list", "--db", db, "--json")
    assert len(json.loads(out)) == 4


def test_skip_existing_adds_the_new_people_and_still_refuses_bad_ones(capsys, tmp_path, coco_file):
    db = tmp_path / "db"
    run(capsys, "init", "--db", db)
    assert run(capsys, "import", "coco", coco_file, "--db", db)[0] == 0
    doc = json.loads(coco_file.read_text())
    # The same image, a person in another box: new. A person whose image is missing: refused.
    new = dict(doc["annotations"][0], id=101, bbox=[5.0, 5.0, 60.0, 120.0])
    new.pop("segmentation")
    new.pop("mask_file")
    doc["images"].append(dict(doc["images"][0], id=900, file_name="nowhere.png"))
    bad = dict(doc["annotations"][1], id=102, image_id=900)
    doc["annotations"] += [new, bad]
    grown = coco_file.with_name("grown.json")
    grown.write_text(json.dumps(doc))
    code, out, err = run(capsys, "import", "coco", grown, "--db", db, "--skip-existing")
    assert code == 1
    assert [ln for ln in err.splitlines() if ln] == [
        f"refused: nowhere.png (annotation 102): {coco_file.parent / 'nowhere.png'}: no such file"
    ]
    assert "imported 1 exemplar (" in out and "skipped 4 already" in out and "refused 1" in out


def test_images_folder_apart_from_the_file(capsys, tmp_path, coco_file):
    # COCO's own layout: the JSON in annotations/, its images in a folder beside it
    db = tmp_path / "db"
    run(capsys, "init", "--db", db)
    moved = tmp_path / "annotations" / "people.json"
    moved.parent.mkdir()
    moved.write_text(coco_file.read_text())
    code, out, err = run(capsys, "import", "coco", moved, "--db", db)
    assert code == 1 and "imported 0 exemplars" in out
    code, out, err = run(capsys, "import", "coco", moved, "--db", db, "--images", coco_file.parent)
    assert code == 0, err
    assert "imported 4 exemplars" in out


def test_malformed_annotations_are_listed_and_the_rest_imported(capsys, tmp_path, coco_file):
    db = tmp_path / "db"
    run(capsys, "init", "--db", db)
    doc = json.loads(coco_file.read_text())
    first, second = doc["annotations"][:2]
    first["bbox"] = [1, 2, "wide", 4]
    second["keypoints"] = 12
    doc["images"][2]["file_name"] = "../../outside.png"
    f = coco_file.with_name("malformed.json")
    f.write_text(json.dumps(doc))
    code, out, err = run(capsys, "import", "coco", f, "--db", db)
    assert code == 1
    lines = err.splitlines()
    assert len(lines) == 3, err
    assert any(f"(annotation {first['id']}): bbox[2] 'wide' is not a number" in ln for ln in lines)
    assert any(f"(annotation {second['id']}): keypoints 12 is not a list" in ln for ln in lines)
    third = [a["id"] for a in doc["annotations"] if a["image_id"] == doc["images"][2]["id"]]
    assert any(f"(annotation {third[0]}): image" in ln and "'..' component" in ln for ln in lines)
    assert "imported 1 exemplar (" in out and "refused 3" in out


def test_images_without_annotations_become_empty_photos(capsys, tmp_path, coco_file):
    """With --empty-images an image no annotation refers to is stored as an empty photo
    (again: counted as stored already, not refused); without it, it is left out."""
    from test_detect import empty_photo

    from gbdb.imageio import encode_png

    doc = json.loads(coco_file.read_text())
    (coco_file.parent / "street.png").write_bytes(encode_png(empty_photo()))
    doc["images"].append({"id": 99, "file_name": "street.png", "width": 480, "height": 320})
    doc["images"].append({"id": 98, "file_name": "../outside.png", "width": 4, "height": 4})
    path = tmp_path / "with-empty.json"
    # The images' root is the original file's folder.
    path.write_text(json.dumps(doc))
    db = tmp_path / "db"
    run(capsys, "init", "--db", db)
    images = ["--images", coco_file.parent]
    code, out, err = run(capsys, "import", "coco", path, "--db", db, *images)
    assert code == 0, err
    assert run(capsys, "list-empty", "--db", db)[1].strip() == "no empty photos"
    code, out, err = run(
        capsys, "import", "coco", path, "--db", db, *images, "--empty-images", "--skip-existing"
    )
    assert code == 1  # the name leaving the folder is refused
    assert "1 empty photo," in out and "refused 1" in out
    assert "image 98: image 98 file_name" in err and "names must stay inside" in err
    code, out, _ = run(capsys, "list-empty", "--db", db, "--json")
    assert [p["original_name"] for p in json.loads(out)] == ["street.png"]
    code, out, _ = run(
        capsys, "import", "coco", path, "--db", db, *images, "--empty-images", "--skip-existing"
    )
    assert "0 empty photos (1 more stored already)" in out
