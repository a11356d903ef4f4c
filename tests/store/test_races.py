"""Repair and removal never destroy what a writer in flight relies on (the files lock).

Each test stops a writer at one of the library's named points (``HOOKS``), after its files are
written and before its rows are committed, and runs the dangerous operation from a second
library (its own catalog connection, its own lock handle) in a thread meanwhile: it must wait,
and once the writer commits it must find everything referenced. Both catalogs: SQLite (a file
lock) and PostgreSQL (an advisory lock).
"""

from __future__ import annotations

import threading

import pytest

from gbdb import pipeline
from gbdb.imageio import encode_png
from gbdb.store import library as libmod
from gbdb.store.database import open_database
from gbdb.store.library import Library

#: How long the second operation must stay blocked while the writer is held.
HELD = 0.4


@pytest.fixture
def hooks():
    saved = dict(libmod.HOOKS)
    yield libmod.HOOKS
    libmod.HOOKS.clear()
    libmod.HOOKS.update(saved)


def _in_thread(fn):
    out: dict = {}

    def run():
        try:
            out["value"] = fn()
        except Exception as exc:  # reported by the test, not lost in the thread
            out["error"] = exc

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread, out


def _files_of(info) -> list:
    return [info.image_file, info.mask_file, info.descriptor_file, *info.part_mask_files.values()]


def test_repair_waits_for_an_add_in_flight(library, walkers, hooks):
    other = Library(open_database(library.db.root))
    fig = walkers[0]
    seen: dict = {}

    def while_files_are_written():
        seen["thread"], seen["out"] = _in_thread(lambda: pipeline.check(other, repair=True))
        seen["thread"].join(HELD)
        seen["blocked"] = seen["thread"].is_alive()

    hooks["descriptors_written"] = [while_files_are_written]
    info = pipeline.add_exemplar(library, encode_png(fig.image), mask=fig.mask)
    hooks.clear()
    seen["thread"].join(30)
    assert seen["blocked"], "repair ran while the add's files were not yet committed"
    assert "error" not in seen["out"], seen["out"].get("error")
    report = seen["out"]["value"]
    assert report.repaired == [] and report.ok
    assert all(f.is_file() for f in _files_of(library.get(info.id)))
    assert pipeline.check(library).ok
    other.db.dispose()


def test_repair_waits_for_a_label_save_in_flight(library, walkers, hooks):
    import numpy as np

    other = Library(open_database(library.db.root))
    fig = walkers[1]
    info = pipeline.add_exemplar(library, encode_png(fig.image), mask=fig.mask)
    edited = np.zeros(fig.mask.shape, bool)
    edited[10:40, 10:40] = True
    seen: dict = {}

    def while_part_masks_are_written():
        seen["thread"], seen["out"] = _in_thread(lambda: pipeline.check(other, repair=True))
        seen["thread"].join(HELD)
        seen["blocked"] = seen["thread"].is_alive()

    hooks["labels_written"] = [while_part_masks_are_written]
    saved = pipeline.set_part_masks(library, info.id, {"torso": edited})
    hooks.clear()
    seen["thread"].join(30)
    assert seen["blocked"], "repair ran while the save's part mask was not yet committed"
    assert seen["out"]["value"].repaired == []
    assert saved.part_mask_files["torso"].is_file()
    assert pipeline.check(library).ok
    other.db.dispose()


def test_rm_of_another_person_keeps_the_image_an_add_in_flight_relies_on(library, walkers, hooks):
    other = Library(open_database(library.db.root))
    fig = walkers[2]
    png = encode_png(fig.image)
    x, y, w, h = (float(v) for v in library_box(fig))
    first = pipeline.add_exemplar(library, png, mask=fig.mask)
    seen: dict = {}

    def while_the_image_file_is_reused():
        # The second person's add found the image file already there and did not write it.
        seen["thread"], seen["out"] = _in_thread(lambda: other.remove_exemplar(first.id))
        seen["thread"].join(HELD)
        seen["blocked"] = seen["thread"].is_alive()

    hooks["image_written"] = [while_the_image_file_is_reused]
    second = pipeline.add_exemplar(library, png, mask=fig.mask, bbox=(x - 2, y - 2, w + 4, h + 4))
    hooks.clear()
    seen["thread"].join(30)
    assert seen["blocked"], "rm deleted files while an add of the same image was in flight"
    assert "error" not in seen["out"], seen["out"].get("error")
    kept = library.get(second.id)
    assert kept.image_file == first.image_file and kept.image_file.is_file()
    assert [i.id for i in library.list()] == [second.id]
    assert pipeline.check(library).ok
    other.db.dispose()


def library_box(fig):
    from gbdb.silhouette import mask_bbox

    return mask_bbox(fig.mask)


def test_a_held_lock_gives_up_with_a_message(library):
    from gbdb.errors import DatabaseError
    from gbdb.store.locks import FilesLock

    mine = FilesLock(library.db.root, library.db.engine, timeout=0.2)
    theirs = FilesLock(library.db.root, library.db.engine, timeout=0.2)
    with mine.shared():
        with theirs.shared():
            pass  # writers share it
        with pytest.raises(DatabaseError, match="files lock"):
            with theirs.exclusive():
                pass
    with theirs.exclusive():
        pass  # free again once released
