"""Empty photos: stored beside the exemplars, refused when broken, duplicated or holding a
person, removed with their file, and checked by ``check``."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import run_cli, snapshot, write_png

from gbdb import pipeline, synth
from gbdb.errors import DuplicateError, InputError, NotFoundError
from gbdb.imageio import encode_png


def _empty(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return synth._background(rng, (120, 160), "clutter", 200.0).clip(0, 255).astype(np.uint8)


def test_an_empty_photo_is_stored_listed_and_removed_with_its_file(library, tmp_path):
    path = write_png(tmp_path / "street.png", _empty(1))
    info = pipeline.add_empty_photo(library, path, sequence="street")
    assert info.image_file.is_file()
    assert (info.width, info.height, info.sequence) == (160, 120, "street")
    assert np.array_equal(library.load_empty_photo(info), _empty(1))
    assert [e.id for e in library.empty_photos()] == [info.id]
    report = library.check()
    assert report.ok and report.empty_photos == 1
    library.remove_empty_photo(info.id)
    assert library.empty_photos() == [] and not info.image_file.exists()
    with pytest.raises(NotFoundError, match=f"no empty photo {info.id}"):
        library.remove_empty_photo(info.id)


def test_a_broken_duplicated_or_peopled_photo_is_refused_and_changes_nothing(
    library, walkers, tmp_path, db_path
):
    fig = walkers[0]
    person = write_png(tmp_path / "person.png", fig.image)
    ex = pipeline.add_exemplar(library, person, mask=fig.mask)
    street = write_png(tmp_path / "street.png", _empty(2))
    pipeline.add_empty_photo(library, street)
    broken = tmp_path / "broken.png"
    broken.write_bytes(encode_png(_empty(3))[:200])
    before = snapshot(db_path)
    with pytest.raises(InputError, match="not a readable image|truncated|broken"):
        pipeline.add_empty_photo(library, broken)
    with pytest.raises(DuplicateError, match="already an empty photo"):
        pipeline.add_empty_photo(library, street)
    with pytest.raises(InputError, match=f"holds exemplar {ex.id}, so it is not empty"):
        pipeline.add_empty_photo(library, person)
    # Nor the other way round: a person in a photo stored as empty.
    with pytest.raises(InputError, match="stored as empty photo 1"):
        pipeline.add_exemplar(library, street, mask=np.ones((120, 160), bool))
    assert snapshot(db_path) == before


def test_check_reports_an_empty_photos_missing_file(library, tmp_path):
    info = pipeline.add_empty_photo(library, write_png(tmp_path / "a.png", _empty(4)))
    info.image_file.unlink()
    report = library.check()
    assert not report.ok
    assert report.damaged == [f"empty photo {info.id}: image file {info.image_file} is missing"]


def test_the_commands_add_list_and_remove_empty_photos(capsys, tmp_path, db_path):
    folder = tmp_path / "empty"
    for k in range(3):
        write_png(folder / f"e{k}.png", _empty(10 + k))
    (folder / "e9.png").write_bytes(b"not an image")
    assert run_cli(capsys, "init", "--db", db_path)[0] == 0
    code, out, err = run_cli(capsys, "add-empty", folder, "--db", db_path)
    assert code == 1
    assert "refused: " in err and "e9.png: not a readable image" in err
    assert "e9.png: " + str(folder) not in err  # the file is named once
    code, out, _ = run_cli(capsys, "list-empty", "--db", db_path)
    assert code == 0 and out.strip().endswith("3 empty photos")
    code, out, _ = run_cli(capsys, "check", "--db", db_path)
    assert code == 0 and "3 empty photos, consistent" in out
    before = snapshot(db_path)
    code, _, err = run_cli(capsys, "rm-empty", "1", "7", "--db", db_path)
    assert code == 1 and "no empty photo 7" in err
    assert snapshot(db_path) == before  # every id is checked before any is removed
    code, out, _ = run_cli(capsys, "rm-empty", "1", "--db", db_path)
    assert code == 0 and "removed 1 empty photo" in out
    code, out, _ = run_cli(capsys, "list-empty", "--json", "--db", db_path)
    assert [p["original_name"] for p in json.loads(out)] == ["e1.png", "e2.png"]


def test_downgrading_below_empty_photos_drops_their_images_rows(tmp_path):
    """Images only empty photos used go with the table (check then finds their files as
    orphans, for --repair); an exemplar's image stays."""
    from alembic import command
    from sqlalchemy import text

    from gbdb.store.database import Database, _migrations_config, init_database
    from gbdb.store.library import Library

    db = init_database(tmp_path / "db")
    lib = Library(db)
    pipeline.add_empty_photo(lib, write_png(tmp_path / "a.png", _empty(5)))
    with db.engine.begin() as conn:
        command.downgrade(_migrations_config(conn), "0004")
    with db.engine.connect() as conn:
        assert conn.execute(text("SELECT COUNT(*) FROM images")).scalar_one() == 0
    db.dispose()
    db = Database(tmp_path / "db", check_schema=False)
    db.upgrade()
    assert Library(db).empty_photos() == []
    db.dispose()
