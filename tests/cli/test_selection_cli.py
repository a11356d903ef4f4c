"""Choosing exemplars: one ``--template`` and ``--sequence`` for every command that works on them,
and add-exemplar's template taken from the database."""

from __future__ import annotations

import json
import shutil

import pytest
from conftest import run_cli as run
from conftest import write_png

from gbdb import pipeline
from gbdb.demo import build_demo_database
from gbdb.errors import NotFoundError
from gbdb.joints import JointLabel

FAST = ["--workers", "1", "--refine", "none", "--top-k", "3"]


@pytest.fixture(scope="module")
def mixed(tmp_path_factory, walkers):
    """Six labelled default14 walkers (sequences walker-0 and walker-1) and two tud13 people
    (sequence tud-a), one of them labelled."""
    root = tmp_path_factory.mktemp("selection")
    lib, _, held = build_demo_database(root / "db", n=6)
    for k, fig in enumerate(walkers[:2]):
        head = JointLabel("head", "visible", float(fig.joints[0, 0]), float(fig.joints[0, 1]))
        pipeline.add_exemplar(
            lib,
            write_png(root / f"t{k}.png", fig.image),
            mask=fig.mask,
            joints=[head] if k == 0 else None,
            template="tud13",
            sequence="tud-a",
        )
    lib.db.dispose()
    write_png(root / "q.png", held.image)
    write_png(root / "q-mask.png", held.mask)
    return root


@pytest.fixture
def db(mixed, tmp_path):
    """A copy of the mixed database this test may change."""
    shutil.copytree(mixed / "db", tmp_path / "db")
    return tmp_path / "db"


def listed(capsys, db, *args) -> list[dict]:
    code, out, err = run(capsys, "list", "--db", db, "--json", *args)
    assert code == 0, err
    return json.loads(out)


def test_list_by_template_and_sequence(capsys, mixed):
    db = mixed / "db"
    assert {e["template"] for e in listed(capsys, db, "--template", "tud13")} == {"tud13"}
    assert len(listed(capsys, db, "--template", "default14")) == 6
    got = listed(capsys, db, "--sequence", "walker-0", "--sequence", "tud-a")
    assert sorted({e["sequence"] for e in got}) == ["tud-a", "walker-0"] and len(got) == 5
    assert len(listed(capsys, db, "--sequence", "walker-0,walker-1")) == 6
    # A range FIRST..LAST holds the names sorted between its ends.
    assert len(listed(capsys, db, "--sequence", "walker-0..walker-1")) == 6
    assert {e["sequence"] for e in listed(capsys, db, "--sequence", "tud-a..walker-0")} == {
        "tud-a",
        "walker-0",
    }
    both = listed(capsys, db, "--sequence", "tud-a", "--template", "tud13", "--unlabeled")
    assert len(both) == 1
    # A listing may be empty; it is not an error.
    assert listed(capsys, db, "--sequence", "nowhere") == []


def test_rm_a_whole_sequence_says_how_many(capsys, db):
    code, out, err = run(capsys, "rm", "--sequence", "walker-0", "--db", db, "--yes")
    assert code == 0, err
    assert "removed 3 exemplars" in out
    left = listed(capsys, db)
    assert len(left) == 5 and "walker-0" not in {e["sequence"] for e in left}
    code, out, err = run(capsys, "rm", "--template", "tud13", "--db", db, "--yes")
    assert code == 0 and "removed 2 exemplars" in out
    assert {e["template"] for e in listed(capsys, db)} == {"default14"}


def test_rm_refuses_an_unknown_sequence_and_needs_a_selection(capsys, db):
    code, _, err = run(capsys, "rm", "--sequence", "walker-9", "--db", db, "--yes")
    assert code == 1 and "no exemplar in sequence 'walker-9'" in err
    assert "walker-0" in err  # the message names the sequences there are
    assert run(capsys, "rm", "--db", db, "--yes")[0] == 2
    assert len(listed(capsys, db)) == 8


def test_rm_asks_with_the_count(capsys, db, monkeypatch):
    asked = []

    def confirm(text, default=False):
        asked.append(text)
        return False

    monkeypatch.setattr("typer.confirm", confirm)
    code, out, _ = run(capsys, "rm", "--sequence", "walker-1", "--db", db)
    assert code == 1 and "nothing removed" in out
    assert asked and asked[0].startswith("remove 3 exemplars:")
    assert len(listed(capsys, db)) == 8


def test_export_chooses_a_template(capsys, db, tmp_path):
    out_file = tmp_path / "export" / "people.json"
    code, _, err = run(capsys, "export", "coco", out_file, "--db", db)
    assert code == 1 and "several templates" in err and "--template" in err
    assert not out_file.exists()
    code, out, err = run(capsys, "export", "coco", out_file, "--db", db, "--template", "default14")
    assert code == 0, err
    doc = json.loads(out_file.read_text())
    assert len(doc["annotations"]) == 6 and doc["info"]["template"] == "default14"
    code, out, err = run(
        capsys, "export", "coco", out_file, "--db", db, "--template", "tud13",
        "--sequence", "tud-a",
    )  # fmt: skip
    assert code == 0, err
    assert len(json.loads(out_file.read_text())["annotations"]) == 2


def test_eval_and_match_choose_a_template(capsys, mixed):
    db = mixed / "db"
    code, _, err = run(capsys, "eval", "--db", db, "--max-queries", "1", *FAST)
    assert code == 1 and "several templates" in err and "--template" in err
    code, out, err = run(
        capsys, "eval", "--db", db, "--template", "default14", "--max-queries", "1", "--json",
        *FAST,
    )  # fmt: skip
    assert code == 0, err
    assert json.loads(out)["queries"] == 1
    q, m = mixed / "q.png", mixed / "q-mask.png"
    code, _, err = run(capsys, "match", q, "--mask", m, "--db", db, *FAST)
    assert code == 1 and "several templates" in err and "--template" in err
    code, out, err = run(
        capsys, "match", q, "--mask", m, "--db", db, "--template", "default14",
        "--sequence", "walker-1", "--json", *FAST,
    )  # fmt: skip
    assert code == 0, err
    doc = json.loads(out)
    assert doc["template"] == "default14" and doc["exemplars_considered"] == 3
    code, _, err = run(capsys, "match", q, "--mask", m, "--db", db, "--template", "parse14", *FAST)
    assert code == 1 and "no exemplar of template 'parse14'" in err


def test_label_selection(capsys, mixed):
    from gbdb.cli.label import _to_label

    from gbdb.store.database import open_database
    from gbdb.store.library import Library

    db = mixed / "db"
    code, _, err = run(capsys, "label", "--sequence", "nowhere", "--db", db, "--no-browser")
    assert code == 1 and "no exemplar in sequence 'nowhere'" in err
    # --joint labels one exemplar: a selection is a usage error.
    code = run(capsys, "label", "7", "--template", "tud13", "--joint", "head=1,1", "--db", db)[0]
    assert code == 2
    lib = Library(open_database(db))
    try:
        assert _to_label(lib, None, "tud13", None, True) == [8]
        assert len(_to_label(lib, None, None, ["walker-0"], False)) == 3
        with pytest.raises(NotFoundError, match="no exemplars to label"):
            _to_label(lib, [7], "tud13", None, True)  # 7 is labelled
    finally:
        lib.db.dispose()


def test_add_exemplar_takes_the_database_template(capsys, tmp_path, walker_files):
    db = tmp_path / "db"
    assert run(capsys, "init", "--db", db)[0] == 0
    (img0, mask0, _), (img1, mask1, _), (img2, mask2, _) = walker_files[:3]
    # An empty database: the default template.
    code, _, err = run(capsys, "add-exemplar", img0, "--mask", mask0, "--db", db, "--template",
                       "tud13")  # fmt: skip
    assert code == 0, err
    # The database holds one template: it is the default, without a word.
    code, _, err = run(capsys, "add-exemplar", img1, "--mask", mask1, "--db", db)
    assert code == 0 and err == ""
    assert [e["template"] for e in listed(capsys, db)] == ["tud13", "tud13"]
    # Another one, named: allowed, with a warning first.
    code, out, err = run(
        capsys, "add-exemplar", img2, "--mask", mask2, "--db", db, "--template", "default14"
    )
    assert code == 0
    assert err.startswith("warning:") and "tud13 (2)" in err and "default14" in err
    assert "--template" in err
    assert [e["template"] for e in listed(capsys, db)] == ["tud13", "tud13", "default14"]


def test_add_exemplar_into_an_empty_database_uses_default14(capsys, tmp_path, walker_files):
    db = tmp_path / "db"
    run(capsys, "init", "--db", db)
    img, mask, _ = walker_files[0]
    code, _, err = run(capsys, "add-exemplar", img, "--mask", mask, "--db", db)
    assert code == 0 and err == ""
    assert listed(capsys, db)[0]["template"] == "default14"
