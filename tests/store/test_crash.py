"""A process killed anywhere in add_exemplar leaves a database that `check --repair` makes
consistent, with every exemplar that was reported added complete."""

from __future__ import annotations

import os
import random
import re
import select
import signal
import subprocess
import sys
import time

import pytest

from gbdb import pipeline
from gbdb.store.library import CRASH_POINTS

pytestmark = pytest.mark.slow


def gbdb(*args, env=None, **kw):
    return subprocess.run(
        [sys.executable, "-m", "gbdb.cli.app", *map(str, args)],
        capture_output=True,
        text=True,
        env={**os.environ, **(env or {})},
        **kw,
    )


def consistent(db) -> tuple[set[int], bool]:
    """Repair, then assert check passes and every exemplar's files load.

    Returns the exemplar ids and whether the repair had anything to do.
    """
    from gbdb.store.database import open_database
    from gbdb.store.library import Library

    lib = Library(open_database(db))
    had_work = not pipeline.check(lib).ok
    pipeline.check(lib, repair=True)
    report = pipeline.check(lib)
    assert report.ok, (report.damaged, report.orphans, report.missing_descriptors)
    for info in lib.list():
        lib.load_image(info)
        lib.load_mask(info)
        feats, parts = lib.load_features(info)
        assert len(feats.xy) == info.n_points == len(parts)
    ids = {e.id for e in lib.list()}
    lib.db.dispose()
    return ids, had_work


def test_every_named_crash_point(tmp_path, walker_files):
    db = tmp_path / "db"
    assert gbdb("init", "--db", db).returncode == 0
    img, mask, _ = walker_files[0]
    for point in CRASH_POINTS:
        proc = gbdb("add-exemplar", img, "--mask", mask, "--db", db, env={"GBDB_CRASH_AT": point})
        assert proc.returncode == -signal.SIGKILL, f"crash point {point} was not reached"
        ids, _ = consistent(db)
        if point == "after_commit":
            assert ids == {1}
        else:
            assert ids == set(), f"a crash at {point} must leave no exemplar"
    # after all that, a normal add still works and is complete
    assert (
        gbdb(
            "add-exemplar", walker_files[1][0], "--mask", walker_files[1][1], "--db", db
        ).returncode
        == 0
    )
    assert len(consistent(db)[0]) == 2


def test_random_kills_during_a_bulk_add(tmp_path):
    from conftest import write_png

    from gbdb import synth

    folder = tmp_path / "frames"
    figs = synth.make_walkers(30, rng=5)
    for k, fig in enumerate(figs):
        write_png(folder / "images" / f"f{k:02d}.png", fig.image)
        write_png(folder / "masks" / f"f{k:02d}-map.png", fig.mask)
    db = tmp_path / "db"
    assert gbdb("init", "--db", db).returncode == 0
    rng = random.Random(7)
    kills = 0
    left_work = 0
    reported: set[int] = set()
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    for _ in range(70):
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "gbdb.cli.app",
                "add-exemplar",
                str(folder / "images"),
                "--masks-like",
                "{dir}/../masks/{stem}-map.png",
                "--db",
                str(db),
                "-v",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
            env=env,
        )
        # Wait until the process is adding (its first report), however long its start-up takes
        # on a busy machine, then kill it a random moment later: in the middle of some add.
        out = ""
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            ready, _, _ = select.select([proc.stdout], [], [], 0.5)
            if ready:
                out += proc.stdout.readline()
                if "added exemplar" in out:
                    break
        time.sleep(rng.uniform(0.0, 0.25))
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            kills += 1
        rest, _ = proc.communicate()
        out += rest
        reported |= {int(m) for m in re.findall(r"added exemplar (\d+)", out)}
        ids, had_work = consistent(db)
        left_work += had_work
        assert reported <= ids, "an exemplar reported added was lost"
        if len(ids) >= 8:
            # keep the next runs busy adding: start again from an empty library
            from gbdb.store.database import open_database
            from gbdb.store.library import Library

            lib = Library(open_database(db))
            for i in ids:
                lib.remove_exemplar(i)
            lib.db.dispose()
            reported.clear()
        if kills >= 50:
            break
    assert kills >= 50, f"only {kills} kills happened"
    assert left_work > 0, "no kill left anything for --repair to do"


@pytest.mark.parametrize(
    "point, command",
    [
        ("labels_written", "label"),
        ("descriptors_replaced", "reindex"),
        ("removed", "rm"),
        ("image_written", "import"),
        ("before_commit", "import"),
    ],
)
def test_every_other_operation_killed_at_its_crash_point(tmp_path, walker_files, point, command):
    """Killed between files and rows (or, for rm, between rows and files), each operation
    leaves a database that check finds and repair makes whole, with the exemplars it had
    before, or without the removed one."""
    import json

    db = tmp_path / "db"
    assert gbdb("init", "--db", db).returncode == 0
    img, mask, _ = walker_files[0]
    assert gbdb("add-exemplar", img, "--mask", mask, "--db", db).returncode == 0
    crash = {"GBDB_CRASH_AT": point}
    if command == "label":
        proc = gbdb("label", "1", "--joint", "head=20,20", "--db", db, env=crash)
        expected = {1}
    elif command == "reindex":
        proc = gbdb("reindex", "--force", "--db", db, env=crash)
        expected = {1}
    elif command == "rm":
        proc = gbdb("rm", "1", "--yes", "--db", db, env=crash)
        expected = set()
    else:
        coco = {
            "images": [
                {
                    "id": 7,
                    "file_name": walker_files[1][0].relative_to(tmp_path).as_posix(),
                    "width": 0,
                    "height": 0,
                }
            ],
            "annotations": [
                {
                    "id": 1,
                    "image_id": 7,
                    "category_id": 1,
                    "mask_file": walker_files[1][1].relative_to(tmp_path).as_posix(),
                    "keypoints": [],
                }
            ],
            "categories": [{"id": 1, "name": "person", "keypoints": ["head"], "skeleton": []}],
        }
        people = tmp_path / "people.json"
        people.write_text(json.dumps(coco))
        proc = gbdb("import", "coco", people, "--template", "default14", "--db", db, env=crash)
        expected = {1}
    assert proc.returncode == -signal.SIGKILL, f"{command} did not reach {point}: {proc.stderr}"
    ids, _ = consistent(db)
    assert ids == expected
