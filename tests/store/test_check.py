"""``check`` covers every file a row refers to, and ``--repair`` never moves one of them."""

from __future__ import annotations

import numpy as np
import pytest

from gbdb import pipeline
from gbdb.demo import figure_labels
from gbdb.imageio import encode_png
from gbdb.store.library import Library


def _edited(library, fig):
    info = pipeline.add_exemplar(
        library, encode_png(fig.image), mask=fig.mask, joints=figure_labels(fig)
    )
    torso = np.zeros_like(fig.mask)
    torso[20:60, 30:70] = True
    return pipeline.set_part_masks(library, info.id, {"torso": torso})


def _files(root) -> set:
    return {p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()}


@pytest.mark.parametrize("damage", ["deleted", "garbage"])
def test_a_lost_part_mask_is_reported_and_repair_leaves_the_rest(library, walkers, db_path, damage):
    info = _edited(library, walkers[1])
    assert pipeline.check(library).ok
    path = info.part_mask_files["torso"]
    if damage == "deleted":
        path.unlink()
    else:
        path.write_bytes(b"not a png")
    report = pipeline.check(library)
    assert not report.ok
    [line] = report.damaged
    assert f"exemplar {info.id}" in line and "part mask 'torso'" in line
    assert ("missing" if damage == "deleted" else "unreadable") in line
    before = _files(db_path / "images") | _files(db_path / "descriptors")
    fixed = pipeline.check(library, repair=True)
    assert fixed.damaged == report.damaged and not fixed.repaired
    assert _files(db_path / "images") | _files(db_path / "descriptors") == before


def test_a_lost_image_is_reported_and_repair_cannot_recompute_from_it(library, walkers, db_path):
    fig = walkers[0]
    info = pipeline.add_exemplar(library, encode_png(fig.image), mask=fig.mask)
    info.image_file.unlink()
    info.descriptor_file.unlink()
    report = pipeline.check(library)
    assert report.missing_descriptors == [info.id]
    assert any("image file" in d and "missing" in d for d in report.damaged)
    for _ in range(2):  # a second repair reports the same, never "no such file" as a failure
        fixed = pipeline.check(library, repair=True)
        assert fixed.missing_descriptors == [info.id]
        assert any("descriptors not recomputed" in d for d in fixed.damaged)
        assert info.mask_file.is_file(), "a referenced file is never moved"


def test_an_image_of_another_size_than_its_row_is_damaged(library, walkers):
    fig = walkers[0]
    info = pipeline.add_exemplar(library, encode_png(fig.image), mask=fig.mask)
    info.image_file.write_bytes(encode_png(fig.image[:-5]))
    [line] = pipeline.check(library).damaged
    assert "unreadable" in line and f"the catalog says {info.width} x {info.height}" in line


def test_a_lost_descriptor_file_of_other_parameters_is_damaged(library, walkers):
    import dataclasses

    from gbdb.params import DEFAULT

    fig = walkers[0]
    info = pipeline.add_exemplar(library, encode_png(fig.image), mask=fig.mask)
    changed = dataclasses.replace(
        DEFAULT, sampling=dataclasses.replace(DEFAULT.sampling, n_exemplar_points=120)
    )
    other = Library(library.db, changed)  # the exemplar's descriptors are of the old settings
    assert pipeline.check(other).ok
    info.descriptor_file.unlink()
    [line] = pipeline.check(other).damaged
    assert f"parameters {library.param_hash}" in line and "missing" in line


def test_gbdb_check_reports_a_deleted_part_mask_and_exits_1(walkers, db_path, capsys, monkeypatch):
    # SQLite only: the command leaves its engine to the process's exit, and an in-process run
    # against PostgreSQL would leave an open connection to the garbage collector.
    from gbdb.cli.app import main

    from gbdb.store.database import init_database

    monkeypatch.delenv("GBDB_DATABASE_URL", raising=False)
    library = Library(init_database(db_path))
    info = _edited(library, walkers[1])
    library.db.dispose()
    info.part_mask_files["torso"].unlink()
    code = main(["check", "--db", str(db_path)])
    out = capsys.readouterr().out
    assert code == 1
    assert "damaged: exemplar 1: part mask 'torso'" in out and "consistent" not in out
    code = main(["check", "--db", str(db_path), "--repair"])
    assert code == 1 and "damaged:" in capsys.readouterr().out
    assert info.image_file.is_file() and info.mask_file.is_file()
