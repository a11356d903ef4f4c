"""'Not labelled' survives a COCO round trip: v = 0 for other readers, and the difference from
'labelled absent' in the annotation's ``gbdb_unlabelled``."""

from __future__ import annotations

import json

import numpy as np
import pytest
from gbdb.cli.app import main

from gbdb import pipeline
from gbdb.demo import figure_labels
from gbdb.formats.coco import export_coco, import_coco
from gbdb.imageio import encode_png
from gbdb.joints import JointLabel
from gbdb.skeleton import load_template
from gbdb.store.database import init_database
from gbdb.store.library import Library

NAMES = list(load_template("default14").joints)


@pytest.fixture
def lib2(tmp_path):
    """A second database to import into, with a SQLite catalog of its own whichever catalog
    the first one uses."""
    db = init_database(tmp_path / "db2", url=f"sqlite:///{tmp_path}/db2.sqlite")
    yield Library(db)
    db.dispose()


def test_partly_labelled_comes_back_partly_labelled(library, lib2, walkers, tmp_path):
    fig = walkers[0]
    joints = figure_labels(fig)
    never_placed = {joints[3].name, joints[7].name, joints[11].name}
    joints[5] = JointLabel(joints[5].name, "absent")
    partial = [j for j in joints if j.name not in never_placed]
    info = pipeline.add_exemplar(library, encode_png(fig.image), mask=fig.mask, joints=partial)
    assert len(info.joints) == len(NAMES) - 3

    doc = export_coco(library, tmp_path / "out" / "people.json")
    [ann] = doc["annotations"]
    kp = np.array(ann["keypoints"], float).reshape(-1, 3)
    # other readers see v = 0 for both the unlabelled and the absent joints
    for name in [*never_placed, joints[5].name]:
        assert kp[NAMES.index(name)].tolist() == [0, 0, 0]
    assert sorted(ann["gbdb_unlabelled"]) == sorted(never_placed)
    assert ann["num_keypoints"] == len(NAMES) - 4

    rep = import_coco(lib2, tmp_path / "out" / "people.json")
    assert not rep.refused, rep.refused
    [back] = rep.added
    assert back.joints == info.joints
    assert {j.name for j in back.joints} == set(NAMES) - never_placed
    assert [j for j in back.joints if j.name == joints[5].name][0].visibility == "absent"


def test_an_exemplar_without_joints_stays_unlabelled(capsys, monkeypatch, walkers, tmp_path):
    # through the CLI, both databases with SQLite catalogs in their folders
    monkeypatch.delenv("GBDB_DATABASE_URL", raising=False)
    db_path = tmp_path / "db"
    library = Library(init_database(db_path))
    fig = walkers[1]
    pipeline.add_exemplar(library, encode_png(fig.image), mask=fig.mask, joints=[])
    pipeline.add_exemplar(
        library,
        encode_png(walkers[2].image),
        mask=walkers[2].mask,
        joints=figure_labels(walkers[2]),
    )
    library.db.dispose()
    out = tmp_path / "out" / "people.json"
    assert main(["export", "coco", str(out), "--db", str(db_path)]) == 0
    doc = json.loads(out.read_text())
    assert doc["annotations"][0]["gbdb_unlabelled"] == NAMES
    assert "gbdb_unlabelled" not in doc["annotations"][1]

    db2 = tmp_path / "db2"
    assert main(["init", "--db", str(db2)]) == 0
    assert main(["import", "coco", str(out), "--db", str(db2)]) == 0
    capsys.readouterr()
    assert main(["list", "--db", str(db2), "--unlabeled", "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert len(listed) == 1 and listed[0]["joints"] == []


@pytest.mark.parametrize(
    "value, reason",
    [
        ("left_knee", "is not a list of joint names"),
        (["tail"], "unknown joint 'tail'"),
        (["FIRST"], "but its keypoint is visible"),
    ],
)
def test_a_malformed_unlabelled_list_is_refused(library, lib2, walkers, tmp_path, value, reason):
    fig = walkers[0]
    pipeline.add_exemplar(library, encode_png(fig.image), mask=fig.mask, joints=figure_labels(fig))
    out = tmp_path / "out" / "people.json"
    doc = export_coco(library, out)
    first = next(j for j in figure_labels(fig) if j.visibility == "visible").name
    doc["annotations"][0]["gbdb_unlabelled"] = [first] if value == ["FIRST"] else value
    out.write_text(json.dumps(doc))
    [(what, got)] = import_coco(lib2, out).refused
    assert "annotation" in what and ("gbdb_unlabelled" in got or "unknown joint" in got)
    assert reason in got
