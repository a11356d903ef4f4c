"""Bad input gets one clear line on stderr, a non-zero exit, and leaves the database as it was."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from conftest import snapshot, write_png
from gbdb.cli.app import main


@pytest.fixture
def populated(tmp_path, walker_files, capsys):
    db = tmp_path / "db"
    assert main(["init", "--db", str(db)]) == 0
    img, mask, _ = walker_files[0]
    assert main(["add-exemplar", str(img), "--mask", str(mask), "--db", str(db)]) == 0
    capsys.readouterr()
    return db


def refused(capsys, db, *args, match: str):
    before = snapshot(db)
    code = main([*args, "--db", str(db)])
    _, err = capsys.readouterr()
    assert code != 0
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert match in lines[0], lines[0]
    assert snapshot(db) == before, "the database changed"
    return lines[0]


def test_missing_file(populated, capsys, tmp_path):
    refused(capsys, populated, "add-exemplar", str(tmp_path / "nope.png"), match="no such file")


@pytest.mark.parametrize("fmt", [".png", ".jpg"])
def test_truncated_image(populated, capsys, tmp_path, walkers, fmt):
    ok, buf = cv2.imencode(fmt, cv2.cvtColor(walkers[1].image, cv2.COLOR_RGB2BGR))
    data = buf.tobytes()
    bad = tmp_path / f"truncated{fmt}"
    bad.write_bytes(data[: len(data) * 2 // 3])
    # (some OpenCV builds decode a truncated JPEG without complaint; our decoder must not)
    mask = write_png(tmp_path / "m.png", walkers[1].mask)
    refused(
        capsys,
        populated,
        "add-exemplar",
        str(bad),
        "--mask",
        str(mask),
        match="not a readable image",
    )


def test_unreadable_bytes(populated, capsys, tmp_path):
    bad = tmp_path / "text.png"
    bad.write_text("this is not an image")
    refused(
        capsys,
        populated,
        "add-exemplar",
        str(bad),
        "--bbox",
        "1,1,5,5",
        match="not a readable image",
    )


def test_decompression_bomb(populated, capsys, tmp_path):
    big = np.zeros((9000, 9000), np.uint8)
    ok, buf = cv2.imencode(".png", big)
    bomb = tmp_path / "bomb.png"
    bomb.write_bytes(buf.tobytes())
    assert bomb.stat().st_size < 1_000_000
    refused(
        capsys, populated, "add-exemplar", str(bomb), "--bbox", "1,1,5,5", match="over the limit"
    )


def test_mask_of_another_size(populated, capsys, tmp_path, walker_files):
    img, _, fig = walker_files[1]
    small = write_png(tmp_path / "small.png", fig.mask[:-3, :-3])
    refused(
        capsys, populated, "add-exemplar", str(img), "--mask", str(small), match="does not match"
    )


def test_mask_not_binary(populated, capsys, tmp_path, walker_files):
    img, _, fig = walker_files[1]
    grey = (np.arange(fig.mask.size).reshape(fig.mask.shape) % 200).astype(np.uint8)
    m = write_png(tmp_path / "grey.png", grey)
    refused(capsys, populated, "add-exemplar", str(img), "--mask", str(m), match="not binary")


def test_labels_with_unknown_joint_or_outside_the_image(populated, capsys, tmp_path, walker_files):
    img, mask, _ = walker_files[1]
    lf = tmp_path / "l.json"
    lf.write_text(
        json.dumps({"joints": [{"name": "tail", "visibility": "visible", "x": 1, "y": 1}]})
    )
    refused(
        capsys,
        populated,
        "add-exemplar",
        str(img),
        "--mask",
        str(mask),
        "--labels",
        str(lf),
        match="unknown joint 'tail'",
    )
    lf.write_text(
        json.dumps({"joints": [{"name": "head", "visibility": "visible", "x": -5, "y": 1}]})
    )
    refused(
        capsys,
        populated,
        "add-exemplar",
        str(img),
        "--mask",
        str(mask),
        "--labels",
        str(lf),
        match="outside",
    )
    lf.write_text("{not json")
    refused(
        capsys,
        populated,
        "add-exemplar",
        str(img),
        "--mask",
        str(mask),
        "--labels",
        str(lf),
        match="not valid JSON",
    )


def test_coco_not_json_or_missing_fields(populated, capsys, tmp_path):
    f = tmp_path / "c.json"
    f.write_text("[1, 2")
    refused(capsys, populated, "import", "coco", str(f), match="not valid JSON")
    f.write_text(json.dumps({"images": [], "annotations": []}))
    refused(capsys, populated, "import", "coco", str(f), match="missing the list 'categories'")
    f.write_text(
        json.dumps(
            {
                "images": [{"file_name": "x.png"}],
                "annotations": [],
                "categories": [{"id": 1, "name": "person", "keypoints": ["a", "b"]}],
            }
        )
    )
    refused(capsys, populated, "import", "coco", str(f), match="lacks 'id'")


def test_folder_that_is_not_a_database(capsys, tmp_path):
    other = tmp_path / "photos"
    other.mkdir()
    (other / "cat.txt").write_text("meow")
    code = main(["list", "--db", str(other)])
    _, err = capsys.readouterr()
    assert code == 1 and "not a gbdb database" in err
    code = main(["init", "--db", str(other)])
    _, err = capsys.readouterr()
    assert code == 1 and "not empty" in err
    assert sorted(p.name for p in other.iterdir()) == ["cat.txt"]


def test_catalog_from_a_newer_schema(populated, capsys):
    import sqlite3

    con = sqlite3.connect(populated / "catalog.sqlite")
    con.execute("UPDATE alembic_version SET version_num = '9999'")
    con.execute("UPDATE gbdb_meta SET value = '7.0.0' WHERE key = 'gbdb_version'")
    con.commit()
    con.close()
    line = refused(capsys, populated, "list", match="newer")
    assert "7.0.0" in line
    # upgrading is refused as well, and changes nothing
    refused(capsys, populated, "db", "upgrade", match="newer")
