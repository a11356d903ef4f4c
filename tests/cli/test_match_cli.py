"""``gbdb match``: one query (text, JSON, pictures), bad queries, and batches (COCO results)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import run_cli as run
from PIL import Image

from gbdb.demo import build_demo_database
from gbdb.imageio import encode_png, load_image
from gbdb.skeleton import load_template

#: Commands this file's subjects add; tests/cli/test_cli_commands.py lists the others.
COMMANDS = [["match"], ["eval"]]

#: Quick settings: in this process, no refinement, few full matches.
FAST = ["--workers", "1", "--refine", "none", "--top-k", "4"]


@pytest.fixture(scope="module")
def demo_db(tmp_path_factory):
    """Six labelled walkers, and a held-out one as image and mask files."""
    root = tmp_path_factory.mktemp("match-cli")
    lib, _, held = build_demo_database(root / "db", n=6)
    lib.db.dispose()
    (root / "q.png").write_bytes(encode_png(held.image))
    (root / "q-mask.png").write_bytes(encode_png(held.mask))
    return root, held


@pytest.mark.parametrize("command", COMMANDS, ids=" ".join)
def test_help_has_an_example(capsys, command):
    code, out, _ = run(capsys, *command, "--help")
    assert code == 0, f"gbdb {' '.join(command)} is missing"
    assert "Example:" in out
    assert len(out.split("Example:")[0].strip()) > 20


def test_match_prints_foreground_best_joints_and_runners_up(capsys, demo_db):
    root, _ = demo_db
    code, out, err = run(
        capsys, "match", root / "q.png", "--mask", root / "q-mask.png", "--db", root / "db",
        "--runners-up", "2", *FAST,
    )  # fmt: skip
    assert code == 0, err
    assert "foreground: the given mask" in out
    assert "best: exemplar" in out and "cost" in out
    for joint in ("head", "left_wrist", "right_ankle"):
        assert joint in out
    assert "runners-up:" in out
    assert out.split("runners-up:")[1].count("exemplar") == 2


def test_match_json_is_documented_shape_and_near_the_truth(capsys, demo_db):
    root, held = demo_db
    code, out, err = run(
        capsys, "match", root / "q.png", "--mask", root / "q-mask.png", "--db", root / "db",
        "--json", "--runners-up", "3", *FAST,
    )  # fmt: skip
    assert code == 0, err
    doc = json.loads(out)
    assert doc["foreground"] == "mask" and doc["template"] == "default14"
    assert doc["exemplars_considered"] == 6 and doc["fully_matched"] == 4
    assert len(doc["runners_up"]) == 3
    best = doc["best"]
    assert set(best) >= {"exemplar", "score", "cost", "mirrored", "joints", "part_rotations_deg"}
    scores = [best["score"]] + [r["score"] for r in doc["runners_up"]]
    assert scores == sorted(scores)
    xy = np.array([[j["x"], j["y"]] for j in best["joints"].values()])
    assert list(best["joints"]) == [
        "head", "neck", "left_shoulder", "left_elbow", "left_wrist", "right_shoulder",
        "right_elbow", "right_wrist", "left_hip", "left_knee", "left_ankle", "right_hip",
        "right_knee", "right_ankle",
    ]  # fmt: skip
    # Near the person, not only well-formed: within a fifth of its height on average.
    assert np.linalg.norm(xy - held.joints, axis=1).mean() < 0.2 * held.bbox[3]
    assert all(0 <= j["confidence"] <= 1 for j in best["joints"].values())
    assert {"query", "ranking", "total"} <= set(doc["timings_ms"])


def test_out_and_explain_pictures(capsys, demo_db, tmp_path):
    root, held = demo_db
    out_png, explain_png = tmp_path / "result.png", tmp_path / "corr.png"
    code, out, err = run(
        capsys, "match", root / "q.png", "--mask", root / "q-mask.png", "--db", root / "db",
        "--out", out_png, "--explain", explain_png, *FAST,
    )  # fmt: skip
    assert code == 0, err
    h, w = held.image.shape[:2]
    result = load_image(out_png)
    assert result.shape == (2 * h, 2 * w, 3)
    # Red joints and green limbs drawn over the query.
    red = (result[..., 0] > 200) & (result[..., 1] < 60) & (result[..., 2] < 60)
    green = (result[..., 1] > 180) & (result[..., 0] < 80) & (result[..., 2] < 90)
    assert red.sum() > 50 and green.sum() > 50
    with Image.open(explain_png) as pic:
        assert pic.size[0] > 2 * 2 * w and pic.size[1] > 2 * h
    # The consensus' members and their votes, in a third panel as wide as the query.
    from gbdb import draw

    explained = load_image(explain_png)
    panel = explained[20 : 20 + 2 * h, -2 * w :]
    votes = np.all(np.abs(panel.astype(int) - draw.MATCH_MEMBER_COLOUR) < 40, axis=2)
    assert votes.sum() > 20
    assert f"wrote {out_png}" in out and f"wrote {explain_png}" in out


def test_empty_foreground_and_no_edges_say_so(capsys, demo_db, tmp_path):
    root, held = demo_db
    empty = tmp_path / "empty-mask.png"
    empty.write_bytes(encode_png(np.zeros(held.mask.shape, bool)))
    code, _, err = run(capsys, "match", root / "q.png", "--mask", empty, "--db", root / "db", *FAST)
    assert code == 1 and "empty" in err and err.startswith("gbdb: error:")
    flat = tmp_path / "flat.png"
    flat.write_bytes(encode_png(np.full(held.image.shape, 128, np.uint8)))
    code, _, err = run(capsys, "match", flat, "--db", root / "db", *FAST)
    assert code == 1 and "no person found" in err  # alone, a photo is searched for people
    code, _, err = run(capsys, "match", flat, "--bbox", "20,20,100,200", "--db", root / "db", *FAST)
    assert code == 1 and "no edges" in err
    # A background plate identical to the query leaves nothing in front of it.
    code, _, err = run(
        capsys, "match", root / "q.png", "--background", root / "q.png", "--db", root / "db", *FAST
    )
    assert code == 1 and "foreground (background) is empty" in err


def test_usage_errors(capsys, demo_db):
    root, _ = demo_db
    q, m = root / "q.png", root / "q-mask.png"
    db = ["--db", root / "db"]
    assert run(capsys, "match", q, "--mask", m, "--bbox", "1,2,3,4", *db)[0] == 2
    assert run(capsys, "match", q, q, *db)[0] == 2  # several images need --results
    assert run(capsys, "match", q, "--top-k", "3", "--all-exemplars", *db)[0] == 2
    assert run(capsys, "match", *db)[0] == 2


def test_empty_database_says_there_is_nothing_to_match(capsys, demo_db, tmp_path):
    root, _ = demo_db
    assert run(capsys, "init", "--db", tmp_path / "empty")[0] == 0
    code, _, err = run(capsys, "match", root / "q.png", "--db", tmp_path / "empty", *FAST)
    assert code == 1 and "no labelled exemplars" in err


def test_a_box_query_lists_its_appearance_members(capsys, demo_db):
    root, held = demo_db
    x, y, w, h = held.bbox
    code, out, err = run(
        capsys, "match", root / "q.png", "--bbox", f"{x - 5},{y - 5},{w + 10},{h + 10}",
        "--db", root / "db", "--json", *FAST,
    )  # fmt: skip
    assert code == 0, err
    members = json.loads(out)["best"]["consensus_of"]
    by = [m["by"] for m in members]
    # The matches first, then the exemplars whose boxes look most like the query's.
    assert by[0] == "match" and "appearance" in by
    assert by == sorted(by, key=lambda b: b != "match")
    # Before the photo's edges weigh them, the two kinds vote alike (appearance_weight = 1);
    # the edges' factor is at most 1, and 1 for the member they support best.
    votes = [m["edge_vote"] for m in members]
    assert max(votes) == pytest.approx(1.0) and all(0.0 < v <= 1.0 for v in votes)
    share = sum(m["weight"] / m["edge_vote"] for m in members if m["by"] == "appearance")
    total = sum(m["weight"] / m["edge_vote"] for m in members if m["by"] == "match")
    assert share == pytest.approx(total, rel=0.02)
    # A given silhouette needs no such help.
    code, out, err = run(
        capsys, "match", root / "q.png", "--mask", root / "q-mask.png", "--db", root / "db",
        "--json", *FAST,
    )  # fmt: skip
    given = json.loads(out)["best"]["consensus_of"]
    assert {m["by"] for m in given} == {"match"}
    assert {m["edge_vote"] for m in given} == {1.0}


def test_batch_of_images_writes_coco_results(capsys, demo_db, tmp_path):
    root, held = demo_db
    a, b = tmp_path / "000017.png", tmp_path / "other.png"
    a.write_bytes(encode_png(held.image))
    b.write_bytes(encode_png(np.fliplr(held.image).copy()))
    results = tmp_path / "results.json"
    x, y, w, h = held.bbox
    code, out, err = run(
        capsys, "match", a, b, "--bbox", f"{x - 5},{y - 5},{w + 10},{h + 10}",
        "--results", results, "--db", root / "db", *FAST,
    )  # fmt: skip
    assert code == 0, err
    got = json.loads(results.read_text())
    assert [r["image_id"] for r in got] == [17, "other.png"]
    for r in got:
        assert r["category_id"] == 1 and len(r["keypoints"]) == 3 * 14
        assert 0 <= r["score"] <= 1
    assert "wrote 2 keypoint results for 2 queries" in out


def test_batch_from_a_coco_file_keeps_its_image_ids(capsys, demo_db, tmp_path):
    root, held = demo_db
    (tmp_path / "img").mkdir()
    (tmp_path / "img" / "a.png").write_bytes(encode_png(held.image))
    (tmp_path / "img" / "a-mask.png").write_bytes(encode_png(held.mask))
    x, y, w, h = held.bbox
    coco = {
        "images": [
            {"id": 401, "file_name": "img/a.png", "width": 240, "height": 320},
            {"id": 402, "file_name": "img/a.png", "width": 240, "height": 320},
            {"id": 403, "file_name": "img/missing.png", "width": 240, "height": 320},
        ],
        "annotations": [
            {"id": 1, "image_id": 401, "category_id": 1, "mask_file": "img/a-mask.png"},
            {"id": 2, "image_id": 402, "category_id": 1, "bbox": [x - 8, y - 8, w + 16, h + 16]},
            {"id": 3, "image_id": 403, "category_id": 1, "bbox": [x, y, w, h]},
        ],
        "categories": [{"id": 1, "name": "person", "keypoints": ["a"]}],
    }
    coco_file = tmp_path / "people.json"
    coco_file.write_text(json.dumps(coco))
    results = tmp_path / "out" / "results.json"
    code, out, err = run(
        capsys, "match", "--coco", coco_file, "--results", results, "--db", root / "db", *FAST
    )
    assert code == 0, err
    got = json.loads(results.read_text())
    assert [r["image_id"] for r in got] == [401, 402]
    # The mask and GrabCut from the box find the same person: the joints agree roughly.
    k1 = np.array(got[0]["keypoints"], float).reshape(-1, 3)[:, :2]
    k2 = np.array(got[1]["keypoints"], float).reshape(-1, 3)[:, :2]
    assert np.linalg.norm(k1 - k2, axis=1).mean() < 0.2 * h
    assert "skipped img/missing.png (annotation 3)" in out


def _tud_subset(shared_data, sequences, per_sequence, out):
    """A COCO file of some tud-arms.json people, names relative to the data's tud/ folder (give
    it as --images)."""
    src = json.loads((shared_data / "tud" / "tud-arms.json").read_text())
    images = {im["id"]: im for im in src["images"]}
    taken: dict[str, int] = {}
    keep_images, keep_anns = [], []
    for ann in src["annotations"]:
        im = images[ann["image_id"]]
        seq = im["sequence"]
        if seq not in sequences or taken.get(seq, 0) >= per_sequence:
            continue
        taken[seq] = taken.get(seq, 0) + 1
        keep_images.append(im)
        keep_anns.append(ann)
    out.write_text(
        json.dumps(
            {"images": keep_images, "annotations": keep_anns, "categories": src["categories"]}
        )
    )
    return keep_images, keep_anns


def test_real_tud_people_match_and_batch(capsys, shared_data, tmp_path):
    """Real photographs: exemplars from three TUD sequences, queries from a fourth."""
    db = tmp_path / "db"
    _tud_subset(shared_data, {"IFWN-sequence-037", "IFWN-sequence-047", "IFWN-sequence-049"}, 4,
                tmp_path / "ex.json")  # fmt: skip
    assert run(capsys, "init", "--db", db)[0] == 0
    tud = shared_data / "tud"
    code, _, err = run(capsys, "import", "coco", tmp_path / "ex.json", "--images", tud, "--db", db)
    assert code == 0, err
    images, anns = _tud_subset(shared_data, {"IFWN-sequence-051"}, 2, tmp_path / "q.json")
    results = tmp_path / "results.json"
    code, out, err = run(
        capsys, "match", "--coco", tmp_path / "q.json", "--images", tud, "--results", results,
        "--db", db, *FAST,
    )  # fmt: skip
    assert code == 0, err
    got = json.loads(results.read_text())
    assert [r["image_id"] for r in got] == [im["id"] for im in images]
    for r, ann in zip(got, anns, strict=True):
        est = np.array(r["keypoints"], float).reshape(-1, 3)[:, :2]
        truth = np.array(ann["keypoints"], float).reshape(-1, 3)[:, :2]
        # tud13's sides are _a/_b, consistent only within the data set: the better assignment.
        swap = load_template("tud13").mirror_permutation()
        err_px = min(
            np.linalg.norm(est - truth, axis=1).mean(),
            np.linalg.norm(est[swap] - truth, axis=1).mean(),
        )
        # Loose (12 exemplars only): nonsense fails; the accuracy is measured by gbdb eval.
        assert err_px < 0.2 * ann["bbox"][3], f"image {r['image_id']}: {err_px:.1f} px"
    # One of them alone, as a user would: the mask is named and used.
    code, out, err = run(
        capsys, "match", tud / images[0]["file_name"], "--mask", tud / anns[0]["mask_file"],
        "--db", db,
        "--json", *FAST,
    )  # fmt: skip
    assert code == 0, err
    doc = json.loads(out)
    assert doc["foreground"] == "mask" and doc["template"] == "tud13"
    assert doc["exemplars_considered"] == 12


def test_a_query_that_is_an_exemplar_is_noted_and_can_be_left_out(capsys, demo_db):
    from gbdb.store.database import open_database
    from gbdb.store.library import Library

    root, _ = demo_db
    lib = Library(open_database(root / "db"))
    info = lib.get(3)  # sequence walker-0
    lib.db.dispose()
    q = ["match", info.image_file, "--mask", info.mask_file, "--db", root / "db", "--json", *FAST]
    code, out, err = run(capsys, *q)
    assert code == 0, err
    # Found by its content: one line on stderr naming the exemplar and how to leave it out.
    assert err.count("\n") == 1 and err.startswith("note:")
    assert "exemplar 3" in err and "--exclude 3" in err and "--exclude-sequence walker-0" in err
    assert json.loads(out)["best"]["exemplar"] == 3
    code, out, err = run(capsys, *q, "--exclude", "3")
    assert code == 0, err
    assert err == ""
    doc = json.loads(out)
    assert doc["exemplars_considered"] == 5 and doc["best"]["exemplar"] != 3
    code, out, err = run(capsys, *q, "--exclude-sequence", "walker-0")
    assert code == 0 and err == ""
    doc = json.loads(out)
    assert doc["exemplars_considered"] == 3
    assert {r["exemplar"] for r in doc["runners_up"]} | {doc["best"]["exemplar"]} <= {2, 4, 6}
    # A misspelt id or sequence is refused rather than excluding nothing.
    code, _, err = run(capsys, *q, "--exclude", "99")
    assert code == 1 and "no exemplar 99" in err
    code, _, err = run(capsys, *q, "--exclude-sequence", "walker-9")
    assert code == 1 and "walker-9" in err
    code, _, err = run(capsys, *q, "--exclude-sequence", "walker-0,walker-1")
    assert code == 1 and "left after the exclusions" in err


def test_a_new_query_gets_no_note(capsys, demo_db):
    root, _ = demo_db
    code, _, err = run(
        capsys, "match", root / "q.png", "--mask", root / "q-mask.png", "--db", root / "db", *FAST
    )
    assert code == 0 and err == ""


def test_batch_queries_that_are_exemplars_are_noted_once(capsys, demo_db, tmp_path):
    from gbdb.store.database import open_database
    from gbdb.store.library import Library

    root, _ = demo_db
    lib = Library(open_database(root / "db"))
    a, b = lib.get(2).image_file, lib.get(5).image_file
    lib.db.dispose()
    results = tmp_path / "r.json"
    code, _, err = run(
        capsys, "match", a, b, root / "q.png", "--results", results, "--db", root / "db", *FAST
    )
    assert code == 0, err
    assert err.count("\n") == 1
    assert "2 of the queries are images of exemplars 2, 5" in err
    assert "--exclude 2 --exclude 5" in err


def test_runners_up_replaces_top(capsys, demo_db):
    root, _ = demo_db
    q = ["match", root / "q.png", "--mask", root / "q-mask.png", "--db", root / "db", *FAST]
    code, out, err = run(capsys, *q, "--runners-up", "0", "--json")
    assert code == 0, err
    assert json.loads(out)["runners_up"] == []
    assert run(capsys, *q, "--top", "2")[0] == 2
    assert run(capsys, *q, "--runners-up", "-1")[0] == 2


@pytest.mark.parametrize("command", [["match"], ["eval"], ["demo"]], ids=" ".join)
def test_one_workers_default(capsys, command):
    from gbdb.cli.common import DEFAULT_WORKERS

    code, out, _ = run(capsys, *command, "--help")
    assert code == 0
    line = " ".join(out.split("--workers", 1)[1].split("--", 1)[0].split())
    assert f"[default: {DEFAULT_WORKERS}]" in line


def test_few_full_matches_stay_in_this_process(capsys, demo_db, monkeypatch):
    """The default two workers start no pool for a handful of full matches."""
    from gbdb.pipeline import Matcher

    def no_pool(self):
        raise AssertionError("a worker pool was started")

    monkeypatch.setattr(Matcher, "_get_pool", no_pool)
    root, _ = demo_db
    code, _, err = run(
        capsys, "match", root / "q.png", "--mask", root / "q-mask.png", "--db", root / "db",
        "--refine", "none", "--top-k", "3",
    )  # fmt: skip
    assert code == 0, err


def test_box_outside_the_query_and_a_jpeg_mask(capsys, demo_db, tmp_path):
    import cv2

    root, held = demo_db
    db = ["--db", root / "db", *FAST]
    code, _, err = run(capsys, "match", root / "q.png", "--bbox", "500,20,80,200", *db)
    assert code == 1
    assert err.strip() == "gbdb: error: box 500,20,80,200 lies outside the 240 x 320 image"
    jpeg = tmp_path / "mask.jpg"
    ok, buf = cv2.imencode(".jpg", held.mask.astype(np.uint8) * 255)
    jpeg.write_bytes(buf.tobytes())
    code, _, err = run(capsys, "match", root / "q.png", "--mask", jpeg, *db)
    assert code == 1 and "not binary" in err and "--mask-threshold" in err
    code, out, err = run(
        capsys, "match", root / "q.png", "--mask", jpeg, "--mask-threshold", "128", "--json", *db
    )
    assert code == 0, err
    assert json.loads(out)["foreground"] == "mask"
    # Only a mask is read by the threshold.
    assert run(capsys, "match", root / "q.png", "--mask-threshold", "128", *db)[0] == 2
