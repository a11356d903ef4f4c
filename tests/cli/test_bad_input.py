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
    # a mask bomb: its declared size is compared with the image's before anything is decoded
    lf.write_text(
        json.dumps({"part_masks": {"torso": {"size": [100000, 100000], "counts": [10**10]}}})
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
        match="100000 x 100000 does not match the image's 240 x 320",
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


@pytest.mark.parametrize(
    ("box", "match"),
    [
        ("1000,10,50,100", "box 1000,10,50,100 lies outside the 240 x 320 image"),
        ("10,-500,50,100", "box 10,-500,50,100 lies outside the 240 x 320 image"),
        ("238,10,50,100", "lies mostly outside the 240 x 320 image: only 2 x 100 pixels"),
    ],
    ids=["right", "above", "mostly"],
)
def test_box_outside_the_image(populated, capsys, walker_files, box, match):
    img, _, _ = walker_files[1]
    refused(capsys, populated, "add-exemplar", str(img), "--bbox", box, match=match)


def _jpeg(path, mask):
    ok, buf = cv2.imencode(".jpg", mask.astype(np.uint8) * 255, [cv2.IMWRITE_JPEG_QUALITY, 80])
    path.write_bytes(buf.tobytes())
    return path


def _noisy_rgb(path, mask):
    """The mask as RGB with a few coloured and grey specks, as some annotation tools save it."""
    rgb = np.repeat(mask[..., None].astype(np.uint8) * 255, 3, axis=2)
    rng = np.random.default_rng(0)
    specks = rng.random(mask.shape) < 0.002
    rgb[specks & ~mask] = (60, 10, 10)
    rgb[specks & mask] = (230, 230, 230)
    return write_png(path, rgb)


@pytest.mark.parametrize(
    ("make", "match"), [(_jpeg, "not binary"), (_noisy_rgb, "colour mask")], ids=["jpeg", "noise"]
)
def test_mask_not_strictly_binary_is_refused_with_a_hint_and_read_with_a_threshold(
    populated, capsys, tmp_path, walker_files, make, match
):
    img, _, fig = walker_files[1]
    m = make(tmp_path / "mask.jpg", fig.mask)
    line = refused(capsys, populated, "add-exemplar", str(img), "--mask", str(m), match=match)
    assert "--mask-threshold LEVEL" in line
    code = main(["add-exemplar", str(img), "--mask", str(m), "--mask-threshold", "128",
                 "--db", str(populated)])  # fmt: skip
    _, err = capsys.readouterr()
    assert code == 0, err
    from gbdb.store.database import open_database
    from gbdb.store.library import Library

    lib = Library(open_database(populated))
    stored = lib.load_mask(lib.get(2))
    lib.db.dispose()
    iou = (stored & fig.mask).sum() / (stored | fig.mask).sum()
    assert iou > 0.97


def test_mask_threshold_is_a_grey_level_and_needs_a_mask(populated, capsys, walker_files):
    img, mask, _ = walker_files[1]
    args = ["add-exemplar", str(img), "--db", str(populated)]
    assert main([*args, "--mask", str(mask), "--mask-threshold", "256"]) == 2
    assert main([*args, "--bbox", "10,10,50,100", "--mask-threshold", "128"]) == 2


def test_import_reads_jpeg_masks_with_a_threshold(capsys, tmp_path, walker_files):
    img, _, fig = walker_files[0]
    _jpeg(tmp_path / "m.jpg", fig.mask)
    (tmp_path / "w.png").write_bytes(img.read_bytes())
    coco = {
        "images": [{"id": 1, "file_name": "w.png", "width": 240, "height": 320}],
        "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "mask_file": "m.jpg"}],
        "categories": [{"id": 1, "name": "person", "keypoints": ["head"]}],
    }
    f = tmp_path / "c.json"
    f.write_text(json.dumps(coco))
    db = str(tmp_path / "db")
    main(["init", "--db", db])
    capsys.readouterr()
    assert main(["import", "coco", str(f), "--db", db]) == 1
    _, err = capsys.readouterr()
    assert "not binary" in err and "--mask-threshold" in err
    assert main(["import", "coco", str(f), "--db", db, "--mask-threshold", "100"]) == 0
    out, _ = capsys.readouterr()
    assert "imported 1 exemplar" in out
