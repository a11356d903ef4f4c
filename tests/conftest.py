"""Fixtures shared by the tests: temporary databases, synthetic figures, the shared data."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import inspect, text

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"
STRICT = os.environ.get("GBDB_STRICT") == "1"


#: Fixtures that need something outside the checkout, and the marker each gives a test using it
#: (directly or through other fixtures), so ``-m "not postgres"`` and the like need no test file
#: to mark itself. A test's own markers (pytestmark, @pytest.mark..., pytest.param marks) stay.
MARKERS_BY_FIXTURE = {
    "shared_data": "shared_data",
    "postgres_server": "postgres",
    "postgres_url": "postgres",
    "browser": "browser",  # tests/label/test_label_browser.py: Chromium through Playwright
}


@pytest.hookimpl(tryfirst=True)  # before -m deselects by marker
def pytest_collection_modifyitems(items) -> None:
    for item in items:
        for name in sorted(set(item.fixturenames) & MARKERS_BY_FIXTURE.keys()):
            marker = MARKERS_BY_FIXTURE[name]
            if item.get_closest_marker(marker) is None:
                item.add_marker(marker)


def skip_or_fail(reason: str) -> None:
    """Skip, or under GBDB_STRICT=1 (CI) fail: a missing service must not pass silently."""
    if STRICT:
        pytest.fail(f"GBDB_STRICT=1 and {reason}")
    pytest.skip(reason)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not (SHARED_DATA / "tud" / "tud-arms.json").is_file():
        skip_or_fail(f"the shared data is not at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(scope="session")
def walkers():
    from gbdb import synth

    return synth.make_walkers(6, rng=3)


@pytest.fixture
def db_path(tmp_path) -> Path:
    return tmp_path / "db"


@pytest.fixture(scope="session")
def postgres_server():
    """A real PostgreSQL server for the session, started by the tests themselves."""
    from pg_server import PostgresServer

    try:
        import psycopg  # noqa: F401
    except ImportError:
        skip_or_fail("psycopg is not installed (pip install '.[postgres]')")
    try:
        server = PostgresServer()
    except RuntimeError as exc:
        skip_or_fail(f"cannot start PostgreSQL: {exc}")
    yield server
    server.stop()


_pg_counter = [0]


@pytest.fixture
def postgres_url(postgres_server, monkeypatch) -> str:
    """A fresh PostgreSQL database; GBDB_DATABASE_URL points at it for this test."""
    _pg_counter[0] += 1
    url = postgres_server.new_database(f"gbdb_test_{os.getpid()}_{_pg_counter[0]}")
    monkeypatch.setenv("GBDB_DATABASE_URL", url)
    return url


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def catalog(request, monkeypatch):
    """Run a test once with the SQLite catalog and once with PostgreSQL."""
    if request.param == "postgres":
        return request.getfixturevalue("postgres_url")
    monkeypatch.delenv("GBDB_DATABASE_URL", raising=False)
    return "sqlite"


@pytest.fixture
def library(db_path, catalog):
    from gbdb.store.database import init_database
    from gbdb.store.library import Library

    db = init_database(db_path)
    yield Library(db)
    db.dispose()


def run_cli(capsys, *args) -> tuple[int, str, str]:
    """``gbdb ARGS...`` in this process: its exit code, stdout and stderr."""
    from gbdb.cli.app import main

    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def write_png(path: Path, array: np.ndarray) -> Path:
    from gbdb.imageio import encode_png

    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(encode_png(array))
    return path


@pytest.fixture
def walker_files(tmp_path, walkers):
    """The synthetic walkers as image and mask PNG files, TUD-like layout."""
    out = []
    for k, fig in enumerate(walkers):
        img = write_png(tmp_path / "files" / "images" / f"w{k}.png", fig.image)
        mask = write_png(tmp_path / "files" / "masks" / f"w{k}-map.png", fig.mask)
        out.append((img, mask, fig))
    return out


def snapshot(db_root: Path) -> dict:
    """Everything in a database: each catalog table's rows and each file's content hash.

    Two snapshots are equal exactly when the database is unchanged.
    """
    from gbdb.store.database import Database

    db = Database(db_root, check_schema=False)
    tables = {}
    with db.engine.connect() as conn:
        for name in sorted(inspect(conn).get_table_names()):
            rows = conn.execute(text(f"SELECT * FROM {name}")).fetchall()
            tables[name] = sorted(repr(tuple(r)) for r in rows)
    db.dispose()
    files = {}
    for p in sorted(db_root.rglob("*")):
        if p.is_file() and not p.name.startswith("catalog.sqlite"):
            files[p.relative_to(db_root).as_posix()] = hashlib.sha256(p.read_bytes()).hexdigest()
    return {"tables": tables, "files": files}
