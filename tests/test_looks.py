"""The library's joint models: learnt once, kept with the database, learnt again when what
they were learnt from changes; and the evaluation's blocks they learn from."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from gbdb.demo import build_demo_database
from gbdb.evaluate import look_exemplars
from gbdb.joints import JointLabel
from gbdb.matching import joint_looks as models
from gbdb.pipeline import looks as looks_module
from gbdb.pipeline.looks import joint_looks


@pytest.fixture
def demo(tmp_path, monkeypatch):
    monkeypatch.setattr(looks_module, "_LOOKS", {})
    # Six synthetic walkers stand in for a library large enough to teach.
    monkeypatch.setattr(models, "MIN_TRAINING_EXEMPLARS", 4)
    lib, _, _ = build_demo_database(tmp_path / "db", n=6)
    return lib


def counting_learner(monkeypatch):
    learnt = []
    real = looks_module.learn_joint_looks

    def learn(images, poses, boxes, skeleton, seed=0):
        learnt.append(len(images))
        return real(images, poses, boxes, skeleton, seed)

    monkeypatch.setattr(looks_module, "learn_joint_looks", learn)
    return learnt


def test_models_are_learnt_once_kept_with_the_database_and_renewed_by_new_labels(demo, monkeypatch):
    lib = demo
    learnt = counting_learner(monkeypatch)
    infos = lib.list()
    ids = [i.id for i in infos]
    skel = lib.skeleton(infos[0].template)
    first = joint_looks(lib, ids, skel)
    assert learnt == [6] and first.weights.shape[0] == len(skel.joints)
    assert len(list((lib.db.root / "derived" / "looks").glob("*.bin"))) == 1
    # This process keeps them; a new one reads them from the database.
    assert joint_looks(lib, ids, skel) is first
    monkeypatch.setattr(looks_module, "_LOOKS", {})
    again = joint_looks(lib, ids, skel)
    assert learnt == [6] and (again.weights == first.weights).all()
    # Fewer exemplars, or a relabelled one, are other models.
    joint_looks(lib, ids[:4], skel)
    assert learnt == [6, 4]
    moved = [JointLabel(j.name, j.visibility, j.x + 3.0, j.y) for j in infos[0].joints]
    lib.set_labels(infos[0].id, joints=moved)
    joint_looks(lib, ids, skel)
    assert learnt == [6, 4, 6]


def test_too_few_exemplars_teach_no_models(demo, monkeypatch):
    lib = demo
    info = lib.list()[0]
    assert joint_looks(lib, [info.id], lib.skeleton(info.template)) is None
    ids = [i.id for i in lib.list()]
    monkeypatch.setattr(models, "MIN_TRAINING_EXEMPLARS", 7)
    assert joint_looks(lib, ids, lib.skeleton(info.template)) is None
    assert not (lib.db.root / "derived" / "looks").exists()


def test_evaluation_blocks_are_contiguous_halves_of_the_sorted_sequences():
    infos = [SimpleNamespace(id=k, sequence=f"lsp-{k:04d}") for k in range(1, 11)]
    block, ids = look_exemplars(infos[6], infos, infos, 2)
    assert ids == [1, 2, 3, 4, 5]
    block_low, ids_low = look_exemplars(infos[0], infos, infos, 2)
    assert ids_low == [6, 7, 8, 9, 10] and block_low != block
    # Only candidates teach, never beyond them.
    assert look_exemplars(infos[6], infos[:3], infos, 2)[1] == [1, 2, 3]


def test_reindex_ranking_learns_what_a_box_match_then_uses(demo, capsys, monkeypatch, tmp_path):
    import json

    from conftest import run_cli, write_png

    from gbdb.demo import demo_figures
    from gbdb.silhouette import mask_bbox

    lib = demo
    root = lib.db.root
    code, out, _ = run_cli(capsys, "reindex", "--ranking", "--db", root)
    assert code == 0 and "learnt from 6 labelled exemplars" in out
    code, out, _ = run_cli(capsys, "reindex", "--ranking", "--db", root)
    assert code == 0 and "up to date (6 exemplars)" in out
    # A box match in a new process finds them stored: it learns nothing, and its members
    # carry the votes they gave.
    looks_module._LOOKS.clear()
    learnt = counting_learner(monkeypatch)
    _, held = demo_figures(6, 0)
    photo = write_png(tmp_path / "held.png", held.image)
    box = ",".join(f"{v:.0f}" for v in mask_bbox(held.mask))
    code, out, err = run_cli(capsys, "match", photo, "--bbox", box, "--json", "--db", root)
    assert code == 0, err
    assert learnt == [] and "learning the joint models" not in err
    members = json.loads(out)["best"]["consensus_of"]
    assert all(set(m["look_votes"]) == set(lib.skeleton(held.skeleton).joints) for m in members)
    assert all(0 <= v <= 1 for m in members for v in m["look_votes"].values())
    # The best-looking member at each joint keeps its whole vote there.
    for joint in members[0]["look_votes"]:
        assert max(m["look_votes"][joint] for m in members) == 1.0


def test_reindex_ranking_says_when_a_template_has_too_few(demo, capsys, monkeypatch):
    from conftest import run_cli

    monkeypatch.setattr(models, "MIN_TRAINING_EXEMPLARS", 60)
    code, out, _ = run_cli(capsys, "reindex", "--ranking", "--db", demo.db.root)
    assert code == 0 and "fewer than 60" in out and "go without" in out


def test_a_box_match_says_first_when_it_will_learn_the_models(demo, capsys, tmp_path):
    from conftest import run_cli, write_png

    from gbdb.demo import demo_figures
    from gbdb.silhouette import mask_bbox

    _, held = demo_figures(6, 0)
    photo = write_png(tmp_path / "held.png", held.image)
    box = ",".join(f"{v:.0f}" for v in mask_bbox(held.mask))
    args = ("match", photo, "--bbox", box, "--db", demo.db.root)
    code, _, err = run_cli(capsys, *args)
    assert (
        code == 0
        and "note: learning the joint models from 6 labelled exemplars first (about 1 s" in err
    )
    code, _, err = run_cli(capsys, *args)
    assert code == 0 and "learning the joint models" not in err
    # A given silhouette takes no models, so nothing is said.
    mask = write_png(tmp_path / "held-mask.png", held.mask.astype("uint8") * 255)
    looks_module._LOOKS.clear()
    for p in (demo.db.root / "derived" / "looks").glob("*.bin"):
        p.unlink()
    code, _, err = run_cli(capsys, "match", photo, "--mask", mask, "--db", demo.db.root)
    assert code == 0 and "learning the joint models" not in err
