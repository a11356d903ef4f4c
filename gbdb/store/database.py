"""The database folder, its catalog engine, sessions and schema migrations.

A gbdb database is a folder holding a marker file (``gbdb.json``), ``images/``,
``descriptors/`` and, by default, the catalog ``catalog.sqlite``. With ``GBDB_DATABASE_URL`` the
catalog lives in PostgreSQL instead and the folder must be one path every client sees.

SQLite runs in WAL mode with a busy timeout, and write transactions start with ``BEGIN
IMMEDIATE``: two processes adding exemplars queue for the write lock instead of failing on a
lock upgrade, and readers are never blocked. This is the only module that builds engines.
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from importlib import resources
from pathlib import Path

from sqlalchemy import create_engine, event, inspect, select, text
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session

import gbdb
from gbdb.errors import DatabaseError, SchemaError
from gbdb.store.models import Meta

#: The files lock of SQLite catalogs (gbdb.store.locks).
LOCK_FILE = "gbdb.lock"
#: Folders of the database holding image and mask files, and descriptor files. The catalog
#: stores file paths relative to the database folder, beginning with these names.
IMAGES_DIR = "images"
DESCRIPTORS_DIR = "descriptors"
MARKER = "gbdb.json"
MARKER_FORMAT = 1
#: How a new database stores descriptors (``gbdb.json``'s ``descriptor_dtype``); a database
#: whose marker does not say keeps float32, as it was made.
NEW_DESCRIPTOR_DTYPE = "float16"
CATALOG = "catalog.sqlite"
DEFAULT_DB = "gbdb-data"
BUSY_TIMEOUT_MS = 60_000
#: The newest migration; opening a catalog compares with this without loading Alembic (a test
#: keeps it equal to the migrations' head).
SCHEMA_HEAD = "0005"


def resolve_db_path(path: str | os.PathLike | None) -> Path:
    """``--db PATH``, else ``GBDB_DB``, else ``./gbdb-data``."""
    if path is None:
        path = os.environ.get("GBDB_DB") or DEFAULT_DB
    return Path(path).expanduser().absolute()


def _migrations_config(connection=None):
    # Alembic is imported only to migrate: it costs half of the command line's start-up.
    from alembic.config import Config

    # Alembic's default stdout is bound when it is first imported; pass the current one, or a
    # process that imported it while stdout was redirected (a test, a captured CLI) later
    # writes to a closed stream.
    cfg = Config(stdout=sys.stdout)
    cfg.set_main_option("script_location", str(resources.files("gbdb.migrations")))
    if connection is not None:
        cfg.attributes["connection"] = connection
    return cfg


def head_revision() -> str:
    """The head of the migration scripts (what SCHEMA_HEAD must equal)."""
    from alembic.script import ScriptDirectory

    return ScriptDirectory.from_config(_migrations_config()).get_current_head()


def _known_revisions() -> set[str]:
    from alembic.script import ScriptDirectory

    script = ScriptDirectory.from_config(_migrations_config())
    return {rev.revision for rev in script.walk_revisions()}


def _catalog_url(root: Path, url: str | None) -> str:
    url = url or os.environ.get("GBDB_DATABASE_URL")
    if url:
        if url.startswith("postgresql://"):
            url = "postgresql+psycopg://" + url[len("postgresql://") :]
        return url
    return f"sqlite:///{root / CATALOG}"


def make_engine(url: str) -> Engine:
    """An engine for the catalog; SQLite gets WAL, a busy timeout and immediate write locks."""
    if url.startswith("sqlite"):
        engine = create_engine(url, connect_args={"timeout": BUSY_TIMEOUT_MS / 1000})

        @event.listens_for(engine, "connect")
        def _on_connect(dbapi_conn, _record):
            # Let SQLAlchemy's begin event issue BEGIN itself, so writes can ask for IMMEDIATE.
            dbapi_conn.isolation_level = None
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute(f"PRAGMA busy_timeout={BUSY_TIMEOUT_MS}")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.execute("PRAGMA synchronous=FULL")
            cur.close()

        @event.listens_for(engine, "begin")
        def _on_begin(conn):
            immediate = conn.get_execution_options().get("gbdb_write", False)
            conn.exec_driver_sql("BEGIN IMMEDIATE" if immediate else "BEGIN")

        return engine
    try:
        return create_engine(url, pool_pre_ping=True)
    except Exception as exc:  # a missing driver or a malformed URL
        raise DatabaseError(f"cannot use catalog URL {url!r}: {exc}") from None


class Database:
    """An open gbdb database folder.

    Parameters
    ----------
    root : path of the folder.
    url : catalog URL; default ``GBDB_DATABASE_URL`` or the folder's ``catalog.sqlite``.
    check_schema : refuse a catalog whose schema is not this gbdb's (older or newer).
    """

    def __init__(self, root: Path, url: str | None = None, *, check_schema: bool = True):
        self.root = Path(root)
        marker = self.root / MARKER
        if not self.root.is_dir():
            raise DatabaseError(
                f"{self.root}: no gbdb database here (create one with `gbdb init --db {self.root}`)"
            )
        if not marker.is_file():
            raise DatabaseError(
                f"{self.root}: not a gbdb database (no {MARKER}); create one with `gbdb init`"
            )
        try:
            info = json.loads(marker.read_text())
            fmt = int(info.get("format", 0))
        except (ValueError, AttributeError) as exc:
            raise DatabaseError(f"{marker}: unreadable marker ({exc})") from None
        if fmt > MARKER_FORMAT:
            raise SchemaError(
                f"{self.root}: folder format {fmt} is newer than this gbdb {gbdb.__version__} "
                f"understands ({MARKER_FORMAT}); upgrade gbdb"
            )
        self.descriptor_dtype = str(info.get("descriptor_dtype", "float32"))
        if self.descriptor_dtype not in ("float32", "float16"):
            raise DatabaseError(
                f"{marker}: unknown descriptor_dtype {self.descriptor_dtype!r} (float32 or float16)"
            )
        self.url = _catalog_url(self.root, url)
        self.engine = make_engine(self.url)
        if check_schema:
            self.check_schema()

    # -- layout ----------------------------------------------------------------------------------
    @property
    def images_dir(self) -> Path:
        return self.root / IMAGES_DIR

    @property
    def descriptors_dir(self) -> Path:
        return self.root / DESCRIPTORS_DIR

    @property
    def quarantine_dir(self) -> Path:
        return self.root / "quarantine"

    @property
    def files_lock(self):
        """The lock that keeps file writers and the deleters of unreferenced files apart
        (:mod:`gbdb.store.locks`)."""
        from gbdb.store.locks import FilesLock

        if getattr(self, "_files_lock", None) is None:
            self._files_lock = FilesLock(self.root, self.engine)
        return self._files_lock

    # -- sessions --------------------------------------------------------------------------------
    def session(self) -> Session:
        """A session for reading (and small writes that can wait)."""
        return Session(self.engine, expire_on_commit=False)

    @contextmanager
    def write(self) -> Iterator[Session]:
        """A write transaction: committed on success, rolled back on any exception."""
        with self.engine.connect() as conn:
            conn = conn.execution_options(gbdb_write=True)
            with Session(bind=conn, expire_on_commit=False) as session:
                with session.begin():
                    yield session

    # -- schema ------------------------------------------------------------------------------------
    def current_revision(self) -> str | None:
        with self.engine.connect() as conn:
            if not inspect(conn).has_table("alembic_version"):
                return None
            rows = conn.execute(text("SELECT version_num FROM alembic_version")).scalars().all()
            return rows[0] if len(rows) == 1 else None

    def written_by(self) -> str | None:
        try:
            with self.session() as s:
                row = s.execute(select(Meta).where(Meta.key == "gbdb_version")).scalar_one_or_none()
                return row.value if row else None
        except Exception:
            return None

    def check_schema(self) -> None:
        """Raise SchemaError unless the catalog is at this gbdb's head revision."""
        try:
            rev = self.current_revision()
            tables = set(inspect(self.engine).get_table_names())
        except Exception as exc:
            raise DatabaseError(f"{self.root}: cannot open the catalog ({exc})") from None
        if rev == SCHEMA_HEAD:
            return
        head = SCHEMA_HEAD
        if rev is None:
            if not tables - {"alembic_version"}:
                raise SchemaError(f"{self.root}: the catalog is empty; run `gbdb init`")
            raise DatabaseError(f"{self.root}: the catalog holds tables gbdb did not make")
        if rev not in _known_revisions():
            by = self.written_by()
            raise SchemaError(
                f"{self.root}: the catalog's schema ({rev}) is newer than this gbdb "
                f"{gbdb.__version__} knows; it was written by gbdb {by or 'of a later version'}: "
                f"install gbdb >= {by or 'that version'}"
            )
        raise SchemaError(
            f"{self.root}: the catalog's schema ({rev}) is older than this gbdb's ({head}); "
            "run `gbdb db upgrade` (your data is kept)"
        )

    def upgrade(self) -> tuple[str | None, str]:
        """Apply migrations up to head. Returns (revision before, revision after)."""
        before = self.current_revision()
        if before is not None and before not in _known_revisions():
            self.check_schema()  # raises the "newer" message
        from alembic import command

        with self.engine.begin() as conn:
            command.upgrade(_migrations_config(conn), "head")
        with self.write() as s:
            s.merge(Meta(key="gbdb_version", value=gbdb.__version__))
        return before, self.current_revision()

    def dispose(self) -> None:
        self.engine.dispose()


def init_database(root: str | os.PathLike, url: str | None = None) -> Database:
    """Create (or upgrade) a database folder and its catalog. Idempotent.

    Raises
    ------
    DatabaseError
        If the folder exists, is not empty and is not a gbdb database.
    """
    root = Path(root)
    marker = root / MARKER
    if root.exists() and not root.is_dir():
        raise DatabaseError(f"{root}: exists and is not a folder")
    if root.is_dir() and not marker.exists() and any(root.iterdir()):
        raise DatabaseError(f"{root}: folder is not empty and not a gbdb database; choose another")
    root.mkdir(parents=True, exist_ok=True)
    for sub in (IMAGES_DIR, DESCRIPTORS_DIR):
        (root / sub).mkdir(exist_ok=True)
    # The files lock's file exists from the start, so that a database's files do not change
    # the first time a writer takes the lock.
    (root / LOCK_FILE).touch(exist_ok=True)
    if not marker.exists():
        tmp = root / (MARKER + ".tmp")
        tmp.write_text(
            json.dumps(
                {
                    "format": MARKER_FORMAT,
                    "created_by": gbdb.__version__,
                    "descriptor_dtype": NEW_DESCRIPTOR_DTYPE,
                }
            )
        )
        os.replace(tmp, marker)
    db = Database(root, url, check_schema=False)
    db.upgrade()
    return db


def open_database(root: str | os.PathLike | None = None, url: str | None = None) -> Database:
    """Open an existing database folder, checking its schema."""
    return Database(resolve_db_path(root), url)
