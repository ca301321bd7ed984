"""Specification of the registry (meshmark.db) on SQLite and on a real PostgreSQL.

PostgreSQL: ``MESHMARK_TEST_PG_URL`` (default ``postgresql+psycopg://postgres@127.0.0.1:5432/test``).
Each test gets its own schema (``search_path`` set through the connection options), dropped at the
end. Unreachable: the PostgreSQL half is skipped, or fails with ``MESHMARK_REQUIRE_SERVICES=1``.
"""

from __future__ import annotations

import base64
import contextlib
import json
import logging
import multiprocessing as mp
import os
import re
import stat
import time
import traceback
import uuid
from collections.abc import Callable, Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import create_engine, event, insert, inspect, select, text, update
from sqlalchemy.engine import make_url

from meshmark.core.errors import MeshmarkError
from meshmark.db import crypto
from meshmark.db.database import alembic_config, head_revision, open_database
from meshmark.db.errors import RegistryError
from meshmark.db.models import Asset, AssetKeyRow, Base, Job
from meshmark.db.repository import Repository, new_asset_id

PG_URL = os.environ.get("MESHMARK_TEST_PG_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test")
TABLES = {"owners", "assets", "asset_keys", "asset_references", "issued_copies", "scans", "jobs",
          "alembic_version"}
KEY_BLOB = b"per-asset secret and ES mask \x00\xff" + bytes(range(64))


# ------------------------------------------------------------------------------ backends


_PG_SCHEMAS: list[str] = []  # created by this run, dropped when the session ends


def _pg_admin_engine() -> Any:
    return create_engine(make_url(PG_URL), isolation_level="AUTOCOMMIT", pool_pre_ping=True)


@pytest.fixture(scope="session")
def pg_admin() -> Iterator[Any]:
    """An engine on the test database, or a skip (a failure under MESHMARK_REQUIRE_SERVICES)."""
    engine = _pg_admin_engine()
    try:
        with engine.connect() as conn:
            conn.execute(text("SELECT 1"))
    except Exception as exc:
        engine.dispose()
        reason = f"PostgreSQL not reachable at {make_url(PG_URL).render_as_string()}: {exc}"
        if os.environ.get("MESHMARK_REQUIRE_SERVICES") == "1":
            pytest.fail(reason)
        pytest.skip(reason)
    yield engine
    with engine.connect() as conn:
        for schema in _PG_SCHEMAS:
            conn.execute(text(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE'))
    engine.dispose()


def _pg_schema_url(pg_admin: Any) -> str:
    schema = f"mm_test_{os.getpid()}_{uuid.uuid4().hex[:10]}"
    with pg_admin.connect() as conn:
        conn.execute(text(f'CREATE SCHEMA "{schema}"'))
    _PG_SCHEMAS.append(schema)
    url = make_url(PG_URL).update_query_dict({"options": f"-csearch_path={schema}"})
    return url.render_as_string(hide_password=False)


@pytest.fixture(params=["sqlite", "postgresql"])
def new_database(request: pytest.FixtureRequest, tmp_path: Path) -> Callable[[], str]:
    """Makes empty databases (URLs) on the backend under test."""
    if request.param == "sqlite":
        return lambda: f"sqlite:///{tmp_path / ('r-' + uuid.uuid4().hex[:8] + '.db')}"
    admin = request.getfixturevalue("pg_admin")
    return lambda: _pg_schema_url(admin)


@pytest.fixture
def backend_url(new_database: Callable[[], str]) -> str:
    """A database URL with nothing in it yet, on each backend."""
    return new_database()


@pytest.fixture
def home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.delenv(crypto.MASTER_KEY_ENV, raising=False)
    return tmp_path / "home"


@pytest.fixture
def repo(backend_url: str, home: Path) -> Iterator[Repository]:
    database = open_database(backend_url, home, create=True)
    yield Repository(database)
    database.close()


def _signature(seed: int, dim: int = 16) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=dim).astype(np.float32)


def _add_asset(repo: Repository, seed: int, **extra: Any) -> str:
    asset = repo.add_asset(
        source_sha256=f"{seed:064x}",
        name=f"model-{seed}",
        n_vertices=1000 + seed,
        n_faces=2000 + seed,
        signature=_signature(seed),
        profile="robust",
        n_bits=128,
        **extra,
    )
    return asset.id


# ------------------------------------------------------------------------------ schema


def test_init_creates_every_table_at_head_and_repeating_it_changes_nothing(
    backend_url: str, home: Path
) -> None:
    database = open_database(backend_url, home, create=True)
    repo = Repository(database)
    repo.add_owner("alice")
    assert database.current_revision() == head_revision()
    assert set(inspect(database.engine).get_table_names()) >= TABLES
    database.close()

    again = open_database(backend_url, home, create=True)  # `meshmark init` twice
    with again.engine.begin() as conn:  # and a raw Alembic upgrade on top
        config = alembic_config(backend_url)
        config.attributes["connection"] = conn
        command.upgrade(config, "head")
    assert again.current_revision() == head_revision()
    assert [o.id for o in Repository(again).list_owners()] == ["alice"]
    again.close()


def test_models_match_what_the_migrations_create(repo: Repository) -> None:
    with repo.database.engine.connect() as conn:
        diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
    assert diff == []


def test_opening_a_registry_never_initialised_says_run_init(backend_url: str, home: Path) -> None:
    with pytest.raises(RegistryError, match=r"no registry at .*: run `meshmark init`"):
        open_database(backend_url, home)
    if backend_url.startswith("sqlite"):
        assert not Path(make_url(backend_url).database or "").exists()  # no empty file left


def test_unreachable_database_is_a_registry_error_without_password(home: Path) -> None:
    url = "postgresql+psycopg://meshmark:s3cr3t-pw@127.0.0.1:1/none?connect_timeout=2"
    with pytest.raises(RegistryError) as info:
        open_database(url, home)
    assert "s3cr3t-pw" not in str(info.value)
    assert isinstance(info.value, MeshmarkError)


def test_sqlite_connections_use_wal_foreign_keys_and_busy_timeout(
    tmp_path: Path, home: Path
) -> None:
    database = open_database(f"sqlite:///{tmp_path / 'r.db'}", home, create=True)
    with database.read() as session:
        assert session.execute(text("PRAGMA journal_mode")).scalar() == "wal"
        assert session.execute(text("PRAGMA foreign_keys")).scalar() == 1
        assert session.execute(text("PRAGMA busy_timeout")).scalar() >= 30_000
    database.close()


def test_sqlite_write_transactions_begin_immediate(tmp_path: Path, home: Path) -> None:
    database = open_database(f"sqlite:///{tmp_path / 'r.db'}", home, create=True)
    statements: list[str] = []
    event.listen(
        database.engine,
        "before_cursor_execute",
        lambda _c, _cur, statement, *_a: statements.append(statement),
    )
    repo = Repository(database)
    repo.journal.enqueue(input_path="in.obj", input_sha256="0" * 64, owner_id="o", output_path="o")
    assert "BEGIN IMMEDIATE" in statements
    statements.clear()
    repo.list_owners()
    assert "BEGIN DEFERRED" in statements and "BEGIN IMMEDIATE" not in statements
    database.close()


# ------------------------------------------------------------------------------ owners


def test_owners_are_added_listed_disabled_and_never_added_twice(repo: Repository) -> None:
    alice = repo.add_owner("alice", name="Alice A.", email="alice@example.com")
    repo.add_owner("Bob-2")
    assert alice.status == "active" and alice.created_at.tzinfo is not None
    assert repo.get_owner("alice").email == "alice@example.com"
    assert [o.id for o in repo.list_owners()] == ["Bob-2", "alice"]
    with pytest.raises(RegistryError, match="owner alice already exists"):
        repo.add_owner("alice")
    assert repo.disable_owner("alice").status == "disabled"
    assert [o.id for o in repo.list_owners(status="active")] == ["Bob-2"]
    assert repo.get_owner("alice").to_dict()["status"] == "disabled"
    with pytest.raises(RegistryError, match="no owner carol"):
        repo.get_owner("carol")
    with pytest.raises(RegistryError, match="no owner carol"):
        repo.disable_owner("carol")
    with pytest.raises(RegistryError, match="invalid owner id"):
        repo.add_owner("a/b")


# ------------------------------------------------------------------------------ assets, keys


def test_assets_are_found_by_id_and_source_hash(repo: Repository) -> None:
    first = _add_asset(repo, 1, key_blob=KEY_BLOB)
    second = _add_asset(repo, 2)
    assert first.startswith("a-") and len(first) == 14
    asset = repo.get_asset(first)
    assert (asset.n_vertices, asset.n_faces, asset.n_bits) == (1001, 2001, 128)
    np.testing.assert_array_equal(asset.signature_array, _signature(1))
    assert repo.find_asset_by_hash(f"{2:064x}").id == second
    assert repo.find_asset_by_hash(f"{2:064x}", profile="paper") is None
    assert {a.id for a in repo.list_assets()} == {first, second}
    assert repo.count_assets() == 2
    with pytest.raises(RegistryError, match=f"asset {first} already registers"):
        _add_asset(repo, 1)
    with pytest.raises(RegistryError, match="no asset a-nope"):
        repo.get_asset("a-nope")


def test_asset_key_round_trips_encrypted_at_rest(repo: Repository) -> None:
    with_key = _add_asset(repo, 1, key_blob=KEY_BLOB)
    later = _add_asset(repo, 2)
    repo.store_key(later, KEY_BLOB[::-1])
    assert repo.load_key(with_key) == KEY_BLOB
    assert repo.load_key(later) == KEY_BLOB[::-1]
    with repo.database.read() as session:
        row = session.get(AssetKeyRow, with_key)
        assert KEY_BLOB not in row.ciphertext
        assert row.master_key_id == crypto.master_key_id(repo.database.master_key)
    with pytest.raises(RegistryError, match="no key stored for asset a-nope"):
        repo.load_key("a-nope")
    with pytest.raises(RegistryError, match="no asset a-nope"):
        repo.store_key("a-nope", KEY_BLOB)


def test_tampered_or_moved_key_ciphertext_is_detected(repo: Repository) -> None:
    one = _add_asset(repo, 1, key_blob=KEY_BLOB)
    two = _add_asset(repo, 2, key_blob=b"other")
    with repo.database.write() as session:
        row = session.get(AssetKeyRow, one)
        flipped = bytearray(row.ciphertext)
        flipped[5] ^= 0x04
        row.ciphertext = bytes(flipped)
        source = session.get(AssetKeyRow, two)
        moved = (source.nonce, source.ciphertext)
    message = f"cannot decrypt the key of asset {one}: wrong master key or tampered registry"
    with pytest.raises(RegistryError, match=message):
        repo.load_key(one)
    with repo.database.write() as session:  # asset two's sealed key copied onto asset one
        row = session.get(AssetKeyRow, one)
        row.nonce, row.ciphertext = moved
    with pytest.raises(RegistryError, match=message):
        repo.load_key(one)


def test_wrong_master_key_is_refused(
    backend_url: str, home: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    database = open_database(backend_url, home, create=True)
    asset_id = _add_asset(Repository(database), 1, key_blob=KEY_BLOB)
    database.close()
    other = crypto.generate_master_key()
    monkeypatch.setenv(crypto.MASTER_KEY_ENV, base64.b64encode(other).decode())
    # Issue 12 #6: the registry's check value refuses the wrong key as soon as it is opened.
    with pytest.raises(RegistryError, match="not this registry's master key"):
        open_database(backend_url, home)
    monkeypatch.delenv(crypto.MASTER_KEY_ENV)
    database = open_database(backend_url, home)
    with database.write() as session:  # a forged key id still does not open it
        session.get(AssetKeyRow, asset_id).master_key_id = crypto.master_key_id(other)
    database.set_master_key(other)  # as if the check were bypassed
    with pytest.raises(RegistryError, match="wrong master key or tampered registry"):
        Repository(database).load_key(asset_id)
    database.close()


def test_keys_never_appear_in_logs_reprs_exports_or_errors(
    repo: Repository, caplog: pytest.LogCaptureFixture, tmp_path: Path
) -> None:
    caplog.set_level(logging.DEBUG)  # SQL statements included (sqlalchemy.engine at DEBUG)
    logging.getLogger("sqlalchemy.engine").setLevel(logging.DEBUG)
    try:
        asset_id = _add_asset(repo, 1, key_blob=KEY_BLOB)
        repo.store_key(asset_id, KEY_BLOB)
        repo.load_key(asset_id)
        export = tmp_path / "export.json"
        repo.export_registry(export)
        with repo.database.write() as session:
            row = session.get(AssetKeyRow, asset_id)
            row.ciphertext = row.ciphertext[:-1] + bytes([row.ciphertext[-1] ^ 1])
        with pytest.raises(RegistryError) as info:
            repo.load_key(asset_id)
    finally:
        logging.getLogger("sqlalchemy.engine").setLevel(logging.WARNING)
    master = repo.database.master_key
    with repo.database.read() as session:
        key_row = session.get(AssetKeyRow, asset_id)
    texts = {
        "logs": caplog.text,
        "reprs": " ".join(
            repr(x) for x in (repo, repo.database, key_row, repo.get_asset(asset_id))
        ),
        "export": export.read_text(),
        "error": str(info.value) + repr(info.value),
    }
    assert caplog.text  # the capture did see the registry's log lines
    for secret in (master, KEY_BLOB):
        forms = [secret.hex(), base64.b64encode(secret).decode(), repr(secret)[2:30]]
        for where, blob in texts.items():
            for form in forms:
                assert form not in blob, f"a key leaked into {where}"


# ------------------------------------------------------------------------------ shortlist


def test_shortlist_returns_nearest_signatures_and_sees_new_assets(repo: Repository) -> None:
    ids = [_add_asset(repo, seed) for seed in range(8)]
    query = _signature(3) + np.float32(1e-3)
    assert repo.shortlist(query, 3)[0] == ids[3]
    assert len(repo.shortlist(query, 3)) == 3
    assert sorted(repo.shortlist(query, 100)) == sorted(ids)
    newcomer = _add_asset(repo, 99)  # invalidates the cache
    assert repo.shortlist(_signature(99), 1) == [newcomer]
    assert repo.shortlist(np.zeros(5, np.float32), 3) == []  # no signature of that length


def test_shortlist_of_10000_assets_is_served_from_memory_after_the_first_call(
    repo: Repository,
) -> None:
    """The signature matrix is loaded once; later shortlists only check that the assets table is
    unchanged and never read the signatures again (speed is measured in bench/scan)."""
    rng = np.random.default_rng(0)
    signatures = rng.normal(size=(10_000, 32)).astype(np.float32)
    rows = [
        {
            "id": f"a-{i:012x}",
            "source_sha256": f"{i:064x}",
            "name": None,
            "n_vertices": 1,
            "n_faces": 1,
            "signature": signatures[i].tobytes(),
            "profile": "robust",
            "n_bits": 128,
            "created_at": datetime.now(UTC),
        }
        for i in range(10_000)
    ]
    with repo.database.write() as session:
        session.execute(insert(Asset), rows)
    repo.database.invalidate_signatures()
    target = 4321
    assert repo.shortlist(signatures[target], 5)[0] == f"a-{target:012x}"  # loads the cache
    statements: list[str] = []

    def count(conn: Any, cursor: Any, statement: str, *args: Any) -> None:
        statements.append(statement)

    event.listen(repo.database.engine, "before_cursor_execute", count)
    try:
        for _ in range(20):
            found = repo.shortlist(signatures[target] + np.float32(0.01), 10)
    finally:
        event.remove(repo.database.engine, "before_cursor_execute", count)
    assert found[0] == f"a-{target:012x}"
    assert statements, "the staleness check should still run"
    assert not [sql for sql in statements if "signature" in sql.lower()]


# ------------------------------------------------------------------------------ issues, scans


def test_issued_copies_are_recorded_once_and_listed_per_asset(repo: Repository) -> None:
    asset_id = _add_asset(repo, 1)
    repo.add_owner("alice")
    repo.add_owner("bob")
    args = dict(payload_hex="ab" * 16, output_path="/out/alice.ply", params={"strength": 0.5})
    first = repo.record_issue(asset_id=asset_id, owner_id="alice", output_sha256="1" * 64, **args)
    again = repo.record_issue(asset_id=asset_id, owner_id="alice", output_sha256="1" * 64, **args)
    assert again.id == first.id
    repo.record_issue(asset_id=asset_id, owner_id="bob", output_sha256="2" * 64, **args)
    issues = repo.issues_for_asset(asset_id)
    assert [(i.owner_id, i.params) for i in issues] == [
        ("alice", {"strength": 0.5}),
        ("bob", {"strength": 0.5}),
    ]
    assert repo.find_issue_by_output_hash("2" * 64).owner_id == "bob"
    assert [i.asset_id for i in repo.issues_for_owner("alice")] == [asset_id]
    repo.disable_owner("bob")
    with pytest.raises(RegistryError, match="owner bob is disabled"):
        repo.record_issue(asset_id=asset_id, owner_id="bob", output_sha256="3" * 64, **args)
    with pytest.raises(RegistryError, match="no asset a-nope"):
        repo.record_issue(asset_id="a-nope", owner_id="alice", output_sha256="4" * 64, **args)


def test_foreign_keys_are_enforced(repo: Repository) -> None:
    with pytest.raises(RegistryError, match="registry at"), repo.database.write() as session:
        session.add(AssetKeyRow(asset_id="a-ghost", nonce=b"n", ciphertext=b"c", master_key_id="x"))


def test_scans_form_an_audit_log_newest_first(repo: Repository) -> None:
    for i in range(3):
        repo.record_scan(
            file_sha256=f"{i:064x}",
            file_name=f"leak{i}.ply",
            verdict="match" if i else "no_match",
            best_asset_id="a-1" if i else None,
            best_owner_id="alice" if i else None,
            false_alarm_probability=1e-9 if i else None,
            result={"candidates": [i]},
        )
    scans = repo.recent_scans(limit=2)
    assert [s.file_name for s in scans] == ["leak2.ply", "leak1.ply"]
    assert scans[0].result == {"candidates": [2]} and scans[0].false_alarm_probability == 1e-9
    assert scans[0].to_dict()["verdict"] == "match"


# ------------------------------------------------------------------------------ jobs


def _job(repo: Repository, i: int, owner: str = "alice") -> Job:
    return repo.journal.enqueue(
        input_path=f"in/{owner}/m{i}.obj",
        input_sha256=f"{i:064x}",
        owner_id=owner,
        output_path=f"out/{owner}/m{i}.obj",
    )


def test_job_journal_life_cycle(repo: Repository) -> None:
    journal = repo.journal
    jobs = [_job(repo, i) for i in range(4)]
    assert _job(repo, 0).id == jobs[0].id  # idempotent enqueue
    assert journal.counts() == {"pending": 4, "running": 0, "done": 0, "failed": 0}
    assert [journal.claim(j.id, "w1", lease=60) for j in jobs[:3]] == [True] * 3
    assert not journal.claim(jobs[0].id, "w2", lease=60)  # held under a fresh heartbeat
    claimed = [journal.get(j.id) for j in jobs[:3]]
    assert all(j.state == "running" and j.worker == "w1" and j.attempts == 1 for j in claimed)
    assert journal.touch(jobs[2].id, "w1") and not journal.touch(jobs[2].id, "w2")
    journal.mark_done(claimed[0].id)
    journal.mark_failed(claimed[1].id, "m1.obj: not a mesh")
    assert not journal.claim(claimed[0].id, "w2", lease=0)  # done stays done, whatever the lease
    assert journal.reset_running("w2") == 0
    assert journal.reset_running("w1") == 1  # worker w1 restarted holding job 3
    assert journal.counts() == {"pending": 2, "running": 0, "done": 1, "failed": 1}
    assert [(j.id, j.error) for j in journal.recent_failures()] == [
        (claimed[1].id, "m1.obj: not a mesh")
    ]
    assert journal.claim(claimed[2].id, "w2", lease=60)
    assert journal.get(claimed[2].id).attempts == 2
    assert journal.claim(jobs[3].id, "w2", lease=60)
    assert {j.id for j in journal.running()} == {claimed[2].id, jobs[3].id}
    assert journal.release([jobs[3].id, claimed[0].id]) == 1  # only running jobs go back
    assert journal.reset_running() == 1
    assert journal.retry(claimed[1].id).state == "pending"
    assert journal.counts() == {"pending": 3, "running": 0, "done": 1, "failed": 0}
    with pytest.raises(RegistryError, match="no job 999"):
        journal.mark_done(999)


# ------------------------------------------------------------------------------ backups, rotation


def test_export_then_import_restores_the_registry(
    repo: Repository,
    new_database: Callable[[], str],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    repo.add_owner("alice", name="Alice")
    asset_id = _add_asset(repo, 1, key_blob=KEY_BLOB)
    repo.record_issue(
        asset_id=asset_id,
        owner_id="alice",
        payload_hex="ff",
        output_sha256="1" * 64,
        output_path=None,
        params={"k": [1, 2]},
    )
    repo.record_scan(file_sha256="2" * 64, file_name="x.ply", verdict="no_match")
    _job(repo, 1)
    export = tmp_path / "backup.json"
    counts = repo.export_registry(export)
    assert counts == {
        "owners": 1,
        "assets": 1,
        "asset_keys": 1,
        "asset_references": 0,
        "issued_copies": 1,
        "scans": 1,
        "jobs": 1,
    }
    document = json.loads(export.read_text())
    assert document["master_key_id"] == repo.database.master_key_id

    # Restore on a fresh registry that shares the master key (through the environment).
    monkeypatch.setenv(crypto.MASTER_KEY_ENV, base64.b64encode(repo.database.master_key).decode())
    target = Repository(open_database(new_database(), tmp_path / "h2", True))
    assert target.import_registry(export) == counts
    assert target.import_registry(export) == dict.fromkeys(counts, 0)  # idempotent
    assert target.load_key(asset_id) == KEY_BLOB
    assert target.get_owner("alice").name == "Alice"
    assert target.issues_for_asset(asset_id)[0].params == {"k": [1, 2]}
    assert target.shortlist(_signature(1), 1) == [asset_id]
    target.close()


def test_import_refuses_another_master_key_unless_told(
    repo: Repository,
    new_database: Callable[[], str],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    asset_id = _add_asset(repo, 1, key_blob=KEY_BLOB)
    export = tmp_path / "backup.json"
    repo.export_registry(export)
    source_master = repo.database.master_key

    monkeypatch.setenv(crypto.MASTER_KEY_ENV, base64.b64encode(os.urandom(32)).decode())
    target = Repository(open_database(new_database(), tmp_path / "h2", True))
    with pytest.raises(RegistryError, match="sealed under master key"):
        target.import_registry(export)
    assert target.count_assets() == 0
    with pytest.raises(RegistryError, match="not .*the export's"):
        target.import_registry(export, source_master_key=os.urandom(32))
    target.import_registry(export, source_master_key=source_master)  # re-sealed under ours
    assert target.load_key(asset_id) == KEY_BLOB
    target.close()

    third = Repository(open_database(new_database(), tmp_path / "h3", True))
    with pytest.raises(RegistryError, match="give that key"):  # issue 12 #8: unverifiable
        third.import_registry(export, allow_foreign_master_key=True)
    third.import_registry(  # verified with the source key, stored as-is
        export, allow_foreign_master_key=True, source_master_key=source_master
    )
    with pytest.raises(RegistryError, match="encrypted under master key"):
        third.load_key(asset_id)
    third.close()
    with pytest.raises(RegistryError, match="not a meshmark registry export"):
        export.write_text("[]")
        repo.import_registry(export)


def test_rotating_the_master_key_reseals_every_key_and_replaces_the_file(
    repo: Repository, backend_url: str, home: Path
) -> None:
    ids = [_add_asset(repo, seed, key_blob=KEY_BLOB + bytes([seed])) for seed in range(5)]
    old = repo.database.master_key
    new_id = repo.rotate_master_key(old)
    key_file = home / crypto.MASTER_KEY_FILE
    assert crypto.master_key_id(key_file.read_bytes()) == new_id != crypto.master_key_id(old)
    assert stat.S_IMODE(key_file.stat().st_mode) == 0o600
    assert sorted(p.name for p in home.iterdir() if "key" in p.name) == ["master.key"]
    assert [repo.load_key(i) for i in ids] == [KEY_BLOB + bytes([s]) for s in range(5)]

    reopened = open_database(backend_url, home)  # reads the new file
    assert Repository(reopened).load_key(ids[2]) == KEY_BLOB + bytes([2])
    with reopened.read() as session:
        assert set(session.scalars(select(AssetKeyRow.master_key_id))) == {new_id}
    reopened.close()
    with pytest.raises(RegistryError, match="not the one in the key file"):
        repo.rotate_master_key(old)


def test_a_process_that_opened_the_registry_before_a_rotation_seals_under_the_new_key(
    repo: Repository, backend_url: str, home: Path
) -> None:
    """A daemon or Celery worker reads the master key once and runs for days. Found in review
    session 14: after ``keys rotate-master`` (another process) it kept sealing new assets'
    keys under the replaced key, whose file the rotation removed: every copy of those assets
    became untraceable ("encrypted under master key X, this registry's master key is Y"),
    and for good once the daemon restarted. It must notice the rotation and use the new key."""
    daemon = repo  # opened, and has used its key
    before = _add_asset(daemon, 1, key_blob=KEY_BLOB)
    admin_db = open_database(backend_url, home)
    admin = Repository(admin_db)
    new_id = admin.rotate_master_key(admin_db.master_key)
    after = _add_asset(daemon, 2, key_blob=KEY_BLOB + b"2", reference=(b"ref", b"index"))
    with admin_db.read() as session:
        assert set(session.scalars(select(AssetKeyRow.master_key_id))) == {new_id}
    assert admin.load_key(after) == KEY_BLOB + b"2"
    assert admin.load_reference(after) == b"ref"
    assert daemon.load_key(before) == KEY_BLOB  # re-sealed by the rotation: still readable here
    admin_db.close()


def test_owner_ids_differing_in_case_added_at_once_are_not_both_registered(
    repo: Repository, backend_url: str, home: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Found in review session 14 on PostgreSQL: six pairs ``owners add Dx<i>`` / ``dx<i>``
    started together registered both ids of two pairs: each transaction checked for a case
    twin before the other had committed (READ COMMITTED). The check and the insert must be one
    step, as SQLite's ``BEGIN IMMEDIATE`` makes them. The window is widened here."""
    import threading
    import time

    from meshmark.db.repository import owners as owner_records

    check = owner_records._case_twin

    def slow_check(session: Any, owner_id: str) -> str | None:
        found = check(session, owner_id)
        time.sleep(0.5)  # the other process's check runs now
        return found

    monkeypatch.setattr(owner_records, "_case_twin", slow_check)
    other_db = open_database(backend_url, home)
    results: dict[str, str] = {}

    def add(repository: Repository, owner_id: str) -> None:
        try:
            repository.add_owner(owner_id)
            results[owner_id] = "added"
        except RegistryError as exc:
            results[owner_id] = str(exc)

    threads = [threading.Thread(target=add, args=(repo, "Dx1")),
               threading.Thread(target=add, args=(Repository(other_db), "dx1"))]
    for thread in threads:
        thread.start()
        time.sleep(0.1)
    for thread in threads:
        thread.join()
    other_db.close()
    assert sorted(results.values()).count("added") == 1, results
    assert [o.id for o in repo.list_owners() if o.id.lower() == "dx1"] == ["Dx1"]


def test_rotation_interrupted_after_commit_is_finished_on_next_open(
    repo: Repository, backend_url: str, home: Path
) -> None:
    asset_id = _add_asset(repo, 1, key_blob=KEY_BLOB)
    key_file, pending = home / crypto.MASTER_KEY_FILE, home / "master.key.new"
    old = key_file.read_bytes()
    repo.rotate_master_key(old)
    # Simulate a crash between the database commit and the rename of the new key file.
    crypto.write_master_key_file(pending, key_file.read_bytes())
    crypto.write_master_key_file(key_file, old)
    reopened = open_database(backend_url, home)
    assert Repository(reopened).load_key(asset_id) == KEY_BLOB
    assert key_file.read_bytes() != old and not pending.exists()
    reopened.close()


def test_a_process_opening_the_registry_during_a_rotation_does_not_discard_the_new_key(
    repo: Repository, backend_url: str, home: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Found in review session 14, from reading: a rotation writes ``master.key.new``, then
    re-seals in one transaction. A process reading the key meanwhile (a ``scan``, a new worker
    child) saw the pending key, found no row sealed under it yet (not committed) and deleted it
    as an interrupted rotation's. The rotation then committed every row under a key that was
    nowhere on disk, and its rename failed: every asset key lost."""
    asset_id = _add_asset(repo, 1, key_blob=KEY_BLOB)
    reseal = Repository.reseal_references

    def reseal_while_another_process_opens(self: Any, session: Any, old: bytes, new: bytes) -> int:
        monkeypatch.setattr("meshmark.db.database.SQLITE_BUSY_TIMEOUT_S", 0.5)
        other = open_database(backend_url, home)
        # its first read of the key (SQLite: it then waits for the write lock, which this one
        # thread cannot show; the pending key was already gone by then)
        with contextlib.suppress(RegistryError):
            other.master_key  # noqa: B018
        other.close()
        return reseal(self, session, old, new)

    monkeypatch.setattr(Repository, "reseal_references", reseal_while_another_process_opens)
    new_id = repo.rotate_master_key(repo.database.master_key)
    monkeypatch.undo()
    reopened = open_database(backend_url, home)
    assert reopened.master_key_id == new_id
    assert Repository(reopened).load_key(asset_id) == KEY_BLOB
    reopened.close()


def test_rotation_with_the_key_in_the_environment_needs_write_key_file_false(
    repo: Repository, backend_url: str, home: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    asset_id = _add_asset(repo, 1, key_blob=KEY_BLOB)
    old = repo.database.master_key
    monkeypatch.setenv(crypto.MASTER_KEY_ENV, base64.b64encode(old).decode())
    with pytest.raises(RegistryError, match="write_key_file=False"):
        repo.rotate_master_key(old)
    new = crypto.generate_master_key()
    repo.rotate_master_key(old, new, write_key_file=False)
    monkeypatch.setenv(crypto.MASTER_KEY_ENV, base64.b64encode(new).decode())
    reopened = open_database(backend_url, home)
    assert Repository(reopened).load_key(asset_id) == KEY_BLOB
    reopened.close()


def test_failed_rotation_leaves_the_old_key_working(repo: Repository, home: Path) -> None:
    one = _add_asset(repo, 1, key_blob=KEY_BLOB)
    _add_asset(repo, 2, key_blob=KEY_BLOB)
    with repo.database.write() as session:  # a corrupt row makes the rotation abort
        session.execute(
            update(AssetKeyRow).where(AssetKeyRow.asset_id != one).values(nonce=b"x" * 12)
        )
    old = repo.database.master_key
    with pytest.raises(RegistryError, match="tampered"):
        repo.rotate_master_key(old)
    assert (home / crypto.MASTER_KEY_FILE).read_bytes() == old
    assert not (home / "master.key.new").exists()
    assert repo.load_key(one) == KEY_BLOB


# ------------------------------------------------------------------------------ two processes


def _in_step(target: Any, barrier: Any, results: Any, index: int, args: tuple[Any, ...]) -> None:
    """Child entry: run ``target(*args, start)``; report ``(index, error, started, ended, result)``.

    ``start()`` is called by the target once its registry is open, so the two children begin
    their writes at the same instant rather than when each finished importing.
    """
    times: list[float] = []

    def start() -> None:
        barrier.wait(timeout=30)
        times.append(time.monotonic())

    try:
        result = target(*args, start)
    except BaseException:
        barrier.abort()  # do not leave the sibling waiting
        results.put((index, traceback.format_exc(), 0.0, 0.0, None))
        return
    results.put((index, None, times[0], time.monotonic(), result))


def _run_two(target: Any, args: list[tuple[Any, ...]]) -> list[Any]:
    """Run ``target`` in two spawned OS processes released at the same instant; both results."""
    ctx = mp.get_context("spawn")
    barrier, results = ctx.Barrier(2), ctx.Queue()
    processes = [
        ctx.Process(target=_in_step, args=(target, barrier, results, i, a))
        for i, a in enumerate(args)
    ]
    for process in processes:
        process.start()
    try:
        reports = sorted((results.get(timeout=90) for _ in processes), key=lambda r: r[0])
    finally:
        for process in processes:
            process.join(timeout=30)
    errors = [error for _, error, *_ in reports if error]
    assert not errors, "a child process failed:\n" + "\n".join(errors)
    (_, _, start_a, end_a, result_a), (_, _, start_b, end_b, result_b) = reports
    assert start_a < end_b and start_b < end_a, "the two processes did not overlap"
    return [result_a, result_b]


def _writer_process(url: str, home: str, tag: str, n: int, start: Callable[[], None]) -> list[int]:
    """Init (both at once), then hammer: owners, assets with keys, issues, scans, shared jobs."""
    start()
    database = open_database(url, Path(home), create=True)
    repo = Repository(database)
    job_ids = []
    for i in range(n):
        repo.add_owner(f"{tag}-{i}")
        asset_id = repo.add_asset(
            source_sha256=f"{tag}{i:063x}",
            name=None,
            n_vertices=3,
            n_faces=1,
            signature=np.full(4, i, np.float32),
            profile="robust",
            n_bits=8,
            key_blob=f"{tag}{i}".encode(),
        ).id
        repo.record_issue(
            asset_id=asset_id,
            owner_id=f"{tag}-{i}",
            payload_hex="00",
            output_sha256=f"{i:064x}",
            output_path=None,
        )
        repo.record_scan(file_sha256=f"{i:064x}", file_name=tag, verdict="no_match")
        # Both processes enqueue the same keys: each must end up as exactly one job.
        job = repo.journal.enqueue(
            input_path=f"in/{i}", input_sha256=f"{i:064x}", owner_id="o", output_path=f"out/{i}"
        )
        job_ids.append(job.id)
    database.close()
    return job_ids


def _claimer_process(
    url: str, home: str, worker: str, job_ids: list[int], start: Callable[[], None]
) -> list[int]:
    """Try to claim every job, as a redelivered message would; returns the ids this worker got."""
    database = open_database(url, Path(home))
    repo = Repository(database)
    repo.journal.counts()  # connection made before the start signal
    start()
    claimed = []
    for job_id in job_ids:
        if repo.journal.claim(job_id, worker, lease=60):
            claimed.append(job_id)
            time.sleep(0.001)  # the work itself, outside any transaction, as in the daemon
            repo.journal.mark_done(job_id)
    database.close()
    return claimed


@pytest.mark.slow
def test_two_processes_initialising_and_writing_at_once_lose_nothing(
    backend_url: str, home: Path
) -> None:
    n = 60
    job_ids_a, job_ids_b = _run_two(
        _writer_process, [(backend_url, str(home), "A", n), (backend_url, str(home), "B", n)]
    )
    database = open_database(backend_url, home)
    repo = Repository(database)
    assert len(repo.list_owners()) == 2 * n
    assert repo.count_assets() == 2 * n
    assert len(repo.recent_scans(limit=1000)) == 2 * n
    assert job_ids_a == job_ids_b and len(set(job_ids_a)) == n  # one job per key
    assert repo.journal.counts()["pending"] == n
    for tag in "AB":
        asset = repo.find_asset_by_hash(f"{tag}{7:063x}")
        assert repo.load_key(asset.id) == f"{tag}7".encode()
        assert [i.owner_id for i in repo.issues_for_asset(asset.id)] == [f"{tag}-7"]
    database.close()


@pytest.mark.slow
def test_each_job_is_claimed_by_exactly_one_of_two_processes(backend_url: str, home: Path) -> None:
    database = open_database(backend_url, home, create=True)
    repo = Repository(database)
    all_ids = sorted(_job(repo, i).id for i in range(100))
    got_a, got_b = _run_two(
        _claimer_process,
        [(backend_url, str(home), "wA", all_ids), (backend_url, str(home), "wB", all_ids)],
    )
    assert not set(got_a) & set(got_b)
    assert sorted(got_a + got_b) == sorted(all_ids)
    assert repo.journal.counts() == {"pending": 0, "running": 0, "done": 100, "failed": 0}
    with database.read() as session:
        assert set(session.scalars(select(Job.attempts))) == {1}
        workers = dict(session.execute(select(Job.id, Job.worker)).all())
    assert {workers[i] for i in got_a} == {"wA"} and {workers[i] for i in got_b} == {"wB"}
    database.close()


def _group_claimer_process(
    url: str, home: str, worker: str, job_ids: list[int], start: Callable[[], None]
) -> list[int]:
    """Claim the jobs three at a time (an input's owners, ``claim_many``); the ids it got."""
    database = open_database(url, Path(home))
    repo = Repository(database)
    repo.journal.counts()  # connection made before the start signal
    start()
    claimed = []
    for first in range(0, len(job_ids), 3):
        got = repo.journal.claim_many(job_ids[first:first + 3], worker, lease=60)
        claimed += got
        time.sleep(0.001)  # the work itself, outside any transaction
        repo.journal.mark_done_many(got)
    database.close()
    return claimed


@pytest.mark.slow
def test_each_job_of_a_group_claim_is_taken_by_exactly_one_of_two_processes(
    backend_url: str, home: Path
) -> None:
    database = open_database(backend_url, home, create=True)
    repo = Repository(database)
    all_ids = sorted(_job(repo, i).id for i in range(99))
    got_a, got_b = _run_two(
        _group_claimer_process,
        [(backend_url, str(home), "wA", all_ids), (backend_url, str(home), "wB", all_ids[::-1])],
    )
    assert not set(got_a) & set(got_b)
    assert sorted(got_a + got_b) == sorted(all_ids)
    assert repo.journal.counts() == {"pending": 0, "running": 0, "done": 99, "failed": 0}
    with database.read() as session:
        assert set(session.scalars(select(Job.attempts))) == {1}
        workers = dict(session.execute(select(Job.id, Job.worker)).all())
    assert {workers[i] for i in got_a} == {"wA"} and {workers[i] for i in got_b} == {"wB"}
    database.close()


def test_asset_ids_are_a_dash_and_12_random_hex_digits() -> None:
    ids = {new_asset_id() for _ in range(1000)}
    assert len(ids) == 1000
    assert all(re.fullmatch(r"a-[0-9a-f]{12}", i) for i in ids)


def test_a_shortlist_loads_its_owners_and_keys_in_one_query_each(repo: Repository) -> None:
    """What scan_file reads per shortlisted asset, batched: the same owners (first issue first,
    each once) and the same keys as the per-asset calls, nothing for assets without them."""
    one = _add_asset(repo, 1, key_blob=KEY_BLOB)
    two = _add_asset(repo, 2, key_blob=KEY_BLOB[::-1])
    bare = _add_asset(repo, 3)
    for owner in ("carol", "alice", "bob"):
        repo.add_owner(owner)
    args = dict(payload_hex="ab" * 16, output_path="/out/x.ply", params={})
    for n, (asset_id, owner) in enumerate([(one, "carol"), (two, "bob"), (one, "alice"),
                                           (one, "carol")]):  # fmt: skip
        repo.record_issue(asset_id=asset_id, owner_id=owner, output_sha256=f"{n}" * 64, **args)
    owners = repo.owners_of_assets([two, one, bare, "a-nope"])
    assert owners == {one: ["carol", "alice"], two: ["bob"]}
    assert owners[one] == list(dict.fromkeys(i.owner_id for i in repo.issues_for_asset(one)))
    sealed = repo.sealed_keys([one, two, bare, one])
    assert set(sealed) == {one, two}
    assert KEY_BLOB not in sealed[one].ciphertext and KEY_BLOB.hex() not in repr(sealed[one])
    assert repo.open_key(sealed[one]) == KEY_BLOB
    assert repo.open_key(sealed[two]) == KEY_BLOB[::-1]
    assert repo.owners_of_assets([]) == {} and repo.sealed_keys([]) == {}
