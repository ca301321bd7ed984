"""The registry's database: engines, sessions, the master key and the Alembic upgrade.

One :class:`Database` per process (engines and their pools do not survive ``fork``; open it again
in each worker). SQLite gets WAL, foreign keys and a busy timeout on every connection, and its write
transactions start with ``BEGIN IMMEDIATE`` so that two processes queue for the write lock instead
of failing half-way through a read-then-write transaction. PostgreSQL is reached through psycopg 3
(``postgresql+psycopg://``).
"""

from __future__ import annotations

import functools
import hmac
import logging
import os
import re
import sqlite3
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sqlalchemy import create_engine, event, inspect, select, text
from sqlalchemy.engine import URL, Connection, Engine, make_url
from sqlalchemy.exc import DBAPIError, IntegrityError, SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker

from meshmark.db import crypto
from meshmark.db.errors import RegistryError
from meshmark.db.models import AssetKeyRow, RegistrySetting

if TYPE_CHECKING:  # Alembic is imported by init and upgrades only: opening a registry skips it
    from alembic.config import Config

log = logging.getLogger(__name__)

SQLITE_BUSY_TIMEOUT_S = 30.0
MASTER_KEY_CHECK = "master_key_check"  # registry_settings row: crypto.master_key_check(master)
MIGRATIONS_DIR = Path(__file__).resolve().parent / "migrations"
# Arbitrary constant: serialises concurrent `meshmark init` runs against one PostgreSQL database.
_PG_MIGRATION_LOCK = 0x6D6D_6462


def default_url(home: Path) -> str:
    """The registry used when neither ``--db`` nor ``MESHMARK_DB`` is given."""
    return f"sqlite:///{Path(home).resolve() / 'registry.db'}"


def safe_url(url: str | URL) -> str:
    """The URL as it may appear in messages and logs (password masked)."""
    try:
        return make_url(url).render_as_string(hide_password=True)
    except Exception:  # an unparsable URL is still worth naming, minus anything after '@'
        return str(url).rsplit("@", 1)[-1]


def describe_db_error(exc: BaseException) -> str:
    """First line of the driver's message, without the SQL statement or its parameters."""
    inner = exc.orig if isinstance(exc, DBAPIError) and exc.orig is not None else exc
    lines = str(inner).strip().splitlines()
    return lines[0] if lines else type(inner).__name__


def alembic_config(url: str | None = None) -> Config:
    """An Alembic configuration pointing at the migrations shipped inside the package."""
    from alembic.config import Config

    config = Config()
    # configparser interpolates '%': escape it in paths and URLs.
    config.set_main_option("script_location", str(MIGRATIONS_DIR).replace("%", "%%"))
    if url is not None:
        config.set_main_option("sqlalchemy.url", str(url).replace("%", "%%"))
    return config


@functools.cache
def head_revision() -> str:
    """The newest migration this version of meshmark ships.

    Read from the migration files' ``revision`` / ``down_revision`` lines (the one revision no
    other revises), which costs no Alembic import; Alembic's own reading when the files hold
    anything else (branches, merges, other spellings)."""
    revisions, revised = set(), set()
    for path in (MIGRATIONS_DIR / "versions").glob("*.py"):
        text = path.read_text(encoding="utf-8")
        revision = _REVISION_LINE.findall(text)
        down = _DOWN_REVISION_LINE.findall(text)
        if path.name == "__init__.py" and not revision:
            continue
        if len(revision) != 1 or len(down) != 1:
            return _alembic_head()
        revisions.add(revision[0])
        if down[0] != "None":
            revised.add(down[0].strip("\"'"))
    heads = revisions - revised
    if len(heads) != 1 or not revised <= revisions:
        return _alembic_head()
    return heads.pop()


_REVISION_LINE = re.compile(r"^revision(?:: str)? = ['\"]([^'\"]+)['\"]$", re.M)
_DOWN_REVISION_LINE = re.compile(
    r"^down_revision(?:: str \| None)? = (None|'[^']+'|\"[^\"]+\")$", re.M
)


def _alembic_head() -> str:
    from alembic.script import ScriptDirectory

    head = ScriptDirectory.from_config(alembic_config()).get_current_head()
    assert head is not None, "no migrations shipped"
    return head


def _current_revision(conn: Connection) -> str | None:
    """The revision in ``alembic_version`` (None if the table is empty), read as Alembic's
    MigrationContext reads it, which is asked when the table holds several (its error)."""
    rows = conn.execute(text("SELECT version_num FROM alembic_version")).scalars().all()
    if len(rows) <= 1:
        return rows[0] if rows else None
    from alembic.runtime.migration import MigrationContext

    return MigrationContext.configure(conn).get_current_revision()


def _ensure_wal(cursor: Any) -> None:
    """Switch the file to WAL (persistent), retrying: the switch ignores the busy timeout."""
    deadline = time.monotonic() + SQLITE_BUSY_TIMEOUT_S
    while True:
        try:
            if str(cursor.execute("PRAGMA journal_mode").fetchone()[0]).lower() == "wal":
                return
            cursor.execute("PRAGMA journal_mode = WAL")
            return
        except sqlite3.OperationalError as exc:
            # Two processes creating the same registry: one converts, the other waits for it.
            if "locked" not in str(exc) or time.monotonic() > deadline:
                raise
            time.sleep(0.02)


def _install_sqlite_hooks(engine: Engine) -> None:
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, _record: Any) -> None:
        # Take BEGIN away from the sqlite3 module, so the "begin" hook below decides its kind.
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        try:
            cursor.execute(f"PRAGMA busy_timeout = {int(SQLITE_BUSY_TIMEOUT_S * 1000)}")
            cursor.execute("PRAGMA foreign_keys = ON")
            if engine.url.database not in (None, "", ":memory:"):
                _ensure_wal(cursor)
            cursor.execute("PRAGMA synchronous = NORMAL")  # safe with WAL: no corruption
        finally:
            cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn: Connection) -> None:
        mode = conn.get_execution_options().get("sqlite_begin", "DEFERRED")
        conn.exec_driver_sql(f"BEGIN {mode}")


def make_engine(url: str | URL) -> Engine:
    """An engine with meshmark's per-connection settings; parameters never echoed in errors."""
    parsed = make_url(url)
    kwargs: dict[str, Any] = {"hide_parameters": True, "future": True}
    if parsed.get_backend_name() == "sqlite":
        kwargs["connect_args"] = {"timeout": SQLITE_BUSY_TIMEOUT_S, "check_same_thread": False}
        engine = create_engine(parsed, **kwargs)
        _install_sqlite_hooks(engine)
        return engine
    kwargs["pool_pre_ping"] = True
    return create_engine(parsed, **kwargs)


class Database:
    """The open registry database: the engine, the home directory, the master key (read on use).

    Use :meth:`read` for queries and :meth:`write` for anything that changes rows; both yield an
    ORM session committed (or rolled back) on exit. Objects stay readable after the session
    closes (``expire_on_commit=False``).
    """

    def __init__(self, url: str, home: Path, engine: Engine) -> None:
        self.url = str(url)
        self.home = Path(home)
        self.engine = engine
        self._master: bytes | None = None
        self._read_sessions = sessionmaker(bind=engine, expire_on_commit=False)
        write_bind = (
            engine.execution_options(sqlite_begin="IMMEDIATE") if self.is_sqlite else engine
        )
        self._write_sessions = sessionmaker(bind=write_bind, expire_on_commit=False)
        # Shortlist cache: (dim -> (asset ids, float32 matrix)), and the state it was built from.
        self.signature_cache: dict[int, tuple[list[str], Any]] | None = None
        self.signature_cache_stamp: tuple[Any, ...] | None = None
        # The partial-match shortlist's descriptor index: loaded from its sealed row (or built
        # from the sealed references) at first use (owned by meshmark.pipeline.shortlist).
        self.descriptor_index: Any = None

    def __repr__(self) -> str:
        return f"Database(url={safe_url(self.url)!r}, home={str(self.home)!r})"

    @property
    def dialect(self) -> str:
        """``sqlite`` or ``postgresql``."""
        return self.engine.dialect.name

    @property
    def is_sqlite(self) -> bool:
        """Whether write transactions need ``BEGIN IMMEDIATE`` rather than row locks."""
        return self.engine.dialect.name == "sqlite"

    @property
    def master_key_path(self) -> Path:
        """Where the master key file lives (unused when ``MESHMARK_MASTER_KEY`` is set)."""
        return self.home / crypto.MASTER_KEY_FILE

    @property
    def master_key_from_env(self) -> bool:
        """Whether the master key comes from ``MESHMARK_MASTER_KEY`` rather than the file."""
        return bool(os.environ.get(crypto.MASTER_KEY_ENV))

    @property
    def master_key(self) -> bytes:
        """The master key, read once on first use (commands that need no key never read it)."""
        if self._master is None:
            if not self.master_key_from_env:
                self._finish_interrupted_rotation()
            master = crypto.load_master_key(self.home)
            self._check_master_key(master)
            self._master = master
        return self._master

    def current_master_key(self) -> bytes:
        """The master key, read again if another process rotated it since this one read it.

        A daemon or a Celery worker reads the key once and runs for days: after a
        ``keys rotate-master`` elsewhere it would seal new keys under the replaced key, whose
        file the rotation removed (those assets' copies untraceable), and could not open keys
        the rotation re-sealed. Sealing asks this (one small read); a key id that differs from
        the cached one asks it before refusing. A key from ``MESHMARK_MASTER_KEY`` that is
        still the old one is then refused, as at start-up.
        """
        if self._master is not None:
            with self.read() as session:
                row = session.get(RegistrySetting, MASTER_KEY_CHECK)
            if row is not None and not hmac.compare_digest(
                row.value, crypto.master_key_check(self._master)
            ):
                log.warning("the master key was rotated by another process: reading the new one")
                self._master = None
        return self.master_key

    def _check_master_key(self, master: bytes) -> None:
        """Refuse any key but this registry's: its stored check value, or (a registry from
        before the check value) the key its asset keys are sealed under, recorded now."""
        expected = crypto.master_key_check(master)
        refused = RegistryError(
            f"master key {crypto.master_key_id(master)} is not this registry's master key "
            f"(registry at {safe_url(self.url)}): refusing to read or seal any key with it"
        )
        try:
            with self.write() as session:
                row = session.get(RegistrySetting, MASTER_KEY_CHECK)
                if row is not None:
                    if not hmac.compare_digest(row.value, expected):
                        raise refused
                    return
                used = set(session.scalars(select(AssetKeyRow.master_key_id).distinct()))
                if used and crypto.master_key_id(master) not in used:
                    raise refused
                session.add(RegistrySetting(name=MASTER_KEY_CHECK, value=expected))
        except RegistryError as exc:
            if not isinstance(exc.__cause__, IntegrityError):
                raise
            with self.read() as session:  # another process recorded it first: compare with it
                row = session.get(RegistrySetting, MASTER_KEY_CHECK)
            if row is None or not hmac.compare_digest(row.value, expected):
                raise refused from None

    def _finish_interrupted_rotation(self) -> None:
        """A rotation died between its commit and its rename: keep the key the rows need."""
        pending = self.master_key_path.with_name(self.master_key_path.name + ".new")
        if not pending.exists():
            return
        with crypto.rotation_lock(self.master_key_path, wait=False) as idle:
            if not idle or not pending.exists():  # a rotation is running (or just finished)
                return
            new_id = crypto.master_key_id(crypto.read_master_key_file(pending))
            with self.read() as session:
                used = set(session.scalars(select(AssetKeyRow.master_key_id).distinct()))
            if new_id in used:
                pending.replace(self.master_key_path)
                log.warning("finished an interrupted master key rotation (now %s)", new_id)
            else:
                pending.unlink()
                log.warning("discarded the new key of an interrupted master key rotation")

    @property
    def master_key_id(self) -> str:
        """Fingerprint of the master key, safe to print."""
        return crypto.master_key_id(self.master_key)

    def set_master_key(self, master: bytes) -> None:
        """Use this key from now on (after a rotation)."""
        self._master = bytes(master)

    def invalidate_signatures(self) -> None:
        """Drop the shortlist cache; the next shortlist reloads every signature."""
        self.signature_cache = None
        self.signature_cache_stamp = None

    @contextmanager
    def _session(self, factory: sessionmaker[Session]) -> Iterator[Session]:
        session = factory()
        try:
            yield session
            session.commit()
        except RegistryError:
            session.rollback()
            raise
        except SQLAlchemyError as exc:
            session.rollback()
            raise RegistryError(
                f"registry at {safe_url(self.url)}: {describe_db_error(exc)}"
            ) from exc
        except BaseException:
            session.rollback()
            raise
        finally:
            session.close()

    @contextmanager
    def read(self) -> Iterator[Session]:
        """A session for queries (SQLite: a deferred transaction, readers never block)."""
        with self._session(self._read_sessions) as session:
            yield session

    @contextmanager
    def write(self) -> Iterator[Session]:
        """A session for changes (SQLite: ``BEGIN IMMEDIATE``, waits up to the busy timeout)."""
        with self._session(self._write_sessions) as session:
            yield session

    def current_revision(self) -> str | None:
        """The Alembic revision the database is at (None: never initialised)."""
        with self.engine.connect() as conn:
            if not inspect(conn).has_table("alembic_version"):
                return None
            return _current_revision(conn)

    def close(self) -> None:
        """Release every pooled connection."""
        self.engine.dispose()

    def __enter__(self) -> Database:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def upgrade(engine: Engine, url: str) -> None:
    """Create or upgrade the schema to the newest shipped migration (idempotent)."""
    from alembic import command

    config = alembic_config(url)
    opts = {"sqlite_begin": "IMMEDIATE"} if engine.dialect.name == "sqlite" else {}
    with engine.execution_options(**opts).begin() as conn:
        if conn.dialect.name == "postgresql":
            # Two `init`s at once: the second waits, then finds the schema at head.
            conn.execute(text("SELECT pg_advisory_xact_lock(:k)"), {"k": _PG_MIGRATION_LOCK})
        config.attributes["connection"] = conn
        command.upgrade(config, "head")


def make_private_folder(folder: Path) -> None:
    """Create ``folder`` (and parents) if missing; a folder created here is mode 0700."""
    folder = Path(folder)
    if folder.is_dir():
        return
    folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    os.chmod(folder, 0o700)


def create_private_file(path: Path) -> None:
    """Create an empty file readable by its owner only, unless it exists already."""
    with suppress(FileExistsError):
        os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))


def _sqlite_file(url: URL) -> Path | None:
    if url.get_backend_name() != "sqlite" or url.database in (None, "", ":memory:"):
        return None
    return Path(url.database)


def open_database(url: str | None, home: Path, create: bool = False) -> Database:
    """Open the registry at ``url`` (default: SQLite in ``home``); with ``create``, init it.

    ``create`` makes the home directory and the master key (unless ``MESHMARK_MASTER_KEY`` is
    set) and runs the migrations: that is ``meshmark init``, safe to repeat. Without it, a
    database that was never initialised, or is older than this meshmark, is a RegistryError.
    """
    home = Path(home)
    url = url or default_url(home)
    shown = safe_url(url)
    try:
        parsed = make_url(url)
    except Exception as exc:
        raise RegistryError(f"not a database URL: {shown}") from exc
    sqlite_file = _sqlite_file(parsed)
    if create:
        try:
            make_private_folder(home)
        except OSError as exc:  # a file where the home goes ("internal error" before)
            raise RegistryError(f"cannot create the meshmark home: {exc.strerror}",
                                path=str(home)) from exc  # fmt: skip
        if sqlite_file is not None:
            try:
                sqlite_file.parent.mkdir(parents=True, exist_ok=True)
                create_private_file(sqlite_file)  # SQLite gives its -wal and -shm the same mode
            except OSError as exc:
                raise RegistryError(f"cannot create the registry at {shown}: {exc.strerror}",
                                    path=str(sqlite_file)) from exc  # fmt: skip
    elif sqlite_file is not None and not sqlite_file.exists():
        # Connecting would create an empty file; refuse before that happens.
        raise RegistryError(f"no registry at {shown}: run `meshmark init`")
    try:
        engine = make_engine(parsed)
    except Exception as exc:
        raise RegistryError(f"cannot use registry URL {shown}: {describe_db_error(exc)}") from exc
    database = Database(str(url), home, engine)
    try:
        if create:
            # An existing registry never gets a new key: that would split it in two.
            existing = _has_been_initialised(engine)
            crypto.load_master_key(home, create=not existing)  # never overwrites a key
            upgrade(engine, str(url))
            _ = database.master_key  # checks the key against the registry (or records it)
            log.info("registry at %s is at revision %s", shown, head_revision())
        else:
            _check_initialised(database, shown)
            if database.master_key_from_env:
                _ = database.master_key  # a wrong MESHMARK_MASTER_KEY is refused at once
    except SQLAlchemyError as exc:
        engine.dispose()
        raise RegistryError(f"cannot open registry at {shown}: {describe_db_error(exc)}") from exc
    except BaseException:
        engine.dispose()
        raise
    return database


def _has_been_initialised(engine: Engine) -> bool:
    with engine.connect() as conn:
        if not inspect(conn).has_table("alembic_version"):
            return False
        return _current_revision(conn) is not None


def _check_initialised(database: Database, shown: str) -> None:
    with database.engine.connect() as conn:
        if not inspect(conn).has_table("alembic_version"):
            raise RegistryError(f"no registry at {shown}: run `meshmark init`")
        current = _current_revision(conn)
    head = head_revision()
    if current is None:
        raise RegistryError(f"no registry at {shown}: run `meshmark init`")
    if current != head:
        raise RegistryError(
            f"registry at {shown} is at schema revision {current}, this meshmark needs {head}: "
            "run `meshmark init` to upgrade"
        )
