"""COCO names stay in their folder: import reads under one root, export writes under its own
folder, each file under its own name."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from gbdb import pipeline
from gbdb.demo import figure_labels
from gbdb.errors import InputError
from gbdb.formats.coco import coco_queries, export_coco, import_coco, safe_relative_name
from gbdb.imageio import encode_png
from gbdb.skeleton import load_template


def coco_doc(fig, file_name, **ann) -> dict:
    """A one-person COCO document for a synthetic figure."""
    h, w = fig.image.shape[:2]
    return {
        "images": [{"id": 1, "file_name": file_name, "width": w, "height": h}],
        "annotations": [{"id": 10, "image_id": 1, "category_id": 1, "bbox": list(fig.bbox), **ann}],
        "categories": [
            {"id": 1, "name": "person", "keypoints": list(load_template("default14").joints)}
        ],
    }


def write(path: Path, doc: dict) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc))
    return path


@pytest.fixture
def outside(tmp_path, walkers):
    """A readable image and mask outside the COCO file's folder, beside a folder holding it."""
    fig = walkers[0]
    (tmp_path / "outside").mkdir()
    (tmp_path / "outside" / "secret.png").write_bytes(encode_png(fig.image))
    (tmp_path / "outside" / "secret-map.png").write_bytes(encode_png(fig.mask))
    (tmp_path / "coco").mkdir()
    (tmp_path / "coco" / "img.png").write_bytes(encode_png(fig.image))
    return tmp_path


@pytest.mark.parametrize(
    "name, why",
    [
        ("../outside/secret.png", "'..' component"),
        ("sub/../../outside/secret.png", "'..' component"),
        ("ABSOLUTE", "absolute path"),
        ("link/secret.png", "through a symlink"),
        (7, "is int 7, not a file name"),
    ],
)
def test_image_names_leaving_the_folder_are_refused(library, walkers, outside, name, why):
    (outside / "coco" / "link").symlink_to(outside / "outside")
    if name == "ABSOLUTE":
        name = str(outside / "outside" / "secret.png")
    f = write(outside / "coco" / "c.json", coco_doc(walkers[0], name))
    rep = import_coco(library, f)
    assert not rep.added
    [(what, reason)] = rep.refused
    assert "annotation 10" in what
    assert "image 1 file_name" in reason and why in reason and "\n" not in reason
    assert library.list() == []


def test_mask_file_leaving_the_folder_is_refused(library, walkers, outside):
    f = write(
        outside / "coco" / "c.json",
        coco_doc(walkers[0], "img.png", mask_file="../outside/secret-map.png"),
    )
    [(what, reason)] = import_coco(library, f).refused
    assert "annotation 10" in what and "mask_file" in reason and "'..'" in reason
    # the same name inside the folder is read
    (outside / "coco" / "secret-map.png").write_bytes(encode_png(walkers[0].mask))
    f = write(
        outside / "coco" / "c.json", coco_doc(walkers[0], "img.png", mask_file="secret-map.png")
    )
    rep = import_coco(library, f)
    assert not rep.refused and len(rep.added) == 1


def test_images_dir_is_the_root(library, walkers, tmp_path):
    # COCO's own layout: annotations/ beside val2017/
    fig = walkers[0]
    (tmp_path / "val2017").mkdir()
    (tmp_path / "val2017" / "000001.png").write_bytes(encode_png(fig.image))
    f = write(tmp_path / "annotations" / "keypoints.json", coco_doc(fig, "000001.png"))
    assert not import_coco(library, f).added
    rep = import_coco(library, f, images_dir=tmp_path / "val2017")
    assert not rep.refused and len(rep.added) == 1
    # and the root bounds the names as the COCO file's folder did
    f = write(tmp_path / "annotations" / "up.json", coco_doc(fig, "../annotations/up.json"))
    [(_, reason)] = import_coco(library, f, images_dir=tmp_path / "val2017").refused
    assert "'..'" in reason
    with pytest.raises(InputError, match="no such folder"):
        import_coco(library, f, images_dir=tmp_path / "nowhere")


def test_match_queries_refuse_names_leaving_the_folder(walkers, outside):
    f = write(outside / "coco" / "q.json", coco_doc(walkers[0], "../outside/secret.png"))
    with pytest.raises(InputError, match=r"image 1 file_name .*'\.\.' component"):
        coco_queries(f)
    doc = coco_doc(walkers[0], "img.png", mask_file=str(outside / "outside" / "secret-map.png"))
    with pytest.raises(InputError, match="annotation 10 mask_file .*absolute path"):
        coco_queries(write(outside / "coco" / "q.json", doc))
    [q] = coco_queries(write(outside / "coco" / "q.json", coco_doc(walkers[0], "img.png")))
    assert q.image_file == outside / "coco" / "img.png"


def add(library, fig, original_name, **kw):
    return pipeline.add_exemplar(
        library,
        encode_png(fig.image),
        mask=fig.mask,
        joints=figure_labels(fig),
        original_name=original_name,
        **kw,
    )


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_export_never_follows_a_stored_name_out_of_its_folder(library, walkers, tmp_path):
    victim = tmp_path / "home" / "victim.png"
    victim.parent.mkdir()
    victim.write_bytes(b"the user's own file")
    a = add(library, walkers[0], str(victim))
    b = add(library, walkers[1], "../../escape.png")
    out = tmp_path / "export" / "deep" / "people.json"
    doc = export_coco(library, out)
    assert victim.read_bytes() == b"the user's own file"
    assert (
        not (tmp_path / "escape.png").exists() and not (tmp_path / "export" / "escape.png").exists()
    )
    written = sorted(p for p in tmp_path.rglob("*") if p.is_file() and "export" in p.parts)
    assert all(p.resolve().is_relative_to(out.parent) for p in written)
    # names that are not safe give way to the content-hash name, inside the folder
    names = [im["file_name"] for im in doc["images"]]
    assert names == [f"images/{i.image_sha256[:16]}.png" for i in (a, b)]


def test_export_does_not_write_through_a_symlink_out_of_its_folder(library, walkers, tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    out = tmp_path / "export" / "people.json"
    out.parent.mkdir()
    (out.parent / "cam").symlink_to(elsewhere)
    add(library, walkers[0], "cam/frame.png")
    doc = export_coco(library, out)
    assert list(elsewhere.iterdir()) == []
    name = doc["images"][0]["file_name"]
    assert not name.startswith("cam/")
    assert (out.parent / name).read_bytes() == encode_png(walkers[0].image)


def test_same_named_images_export_to_different_files(library, walkers, tmp_path):
    a = add(library, walkers[0], "frame.png")
    b = add(library, walkers[1], "frame.png")
    c = add(library, walkers[2], "camA/frame.png")
    d = add(library, walkers[3], "camB/frame.png")
    out = tmp_path / "export" / "people.json"
    doc = export_coco(library, out)
    names = {im["id"]: im["file_name"] for im in doc["images"]}
    assert len(set(names.values())) == len(names) == 4
    # annotations follow the library's order
    got = [names[ann["image_id"]] for ann in doc["annotations"]]
    assert got == [
        "frame.png",
        f"frame-{b.image_sha256[:8]}.png",
        "camA/frame.png",
        "camB/frame.png",
    ]
    for info, name in zip([a, b, c, d], got, strict=True):
        assert sha(out.parent / name) == info.image_sha256
    masks = [ann["mask_file"] for ann in doc["annotations"]]
    assert len(set(masks)) == len(masks)


def test_an_image_shared_by_several_people_is_one_record(library, walkers, tmp_path):
    fig = walkers[0]
    add(library, fig, "pair.png")
    x, y, w, h = fig.bbox
    add(library, fig, "pair.png", bbox=(x + 1, y + 1, w - 2, h - 2))
    doc = export_coco(library, tmp_path / "export" / "people.json")
    assert [im["file_name"] for im in doc["images"]] == ["pair.png"]
    assert {ann["image_id"] for ann in doc["annotations"]} == {doc["images"][0]["id"]}
    assert len(doc["annotations"]) == 2


@pytest.mark.parametrize("name", [".", "", "sub/", "sub\\"])
def test_a_folder_is_not_a_file_name(name):
    assert "is not a file name" in safe_relative_name(name)


def test_export_does_not_write_over_a_folder(library, walkers, tmp_path):
    out = tmp_path / "export" / "people.json"
    (out.parent / "frame.png").mkdir(parents=True)  # left by something else
    add(library, walkers[0], "frame.png")
    add(library, walkers[1], ".")
    doc = export_coco(library, out)
    names = [im["file_name"] for im in doc["images"]]
    assert names[0] != "frame.png" and names[0].startswith("frame-")
    assert names[1].startswith("images/")
    assert all((out.parent / n).is_file() for n in names)
