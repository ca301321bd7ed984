"""Registration references in the registry: sealed under the master key like the keys, carried by
rotation, export and import, and skipped (with a reason) when a row does not open."""

from __future__ import annotations

import base64
import json
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import select, update

from meshmark.db import crypto
from meshmark.db.database import open_database
from meshmark.db.errors import RegistryError
from meshmark.db.models import AssetReferenceRow, DescriptorIndexRow
from meshmark.db.repository import Repository
from meshmark.db.repository.references import MAX_REFERENCE_BYTES

REFERENCE = b"surface samples, normals, keypoints \x00\xff" + bytes(range(256)) * 8
INDEX = b"descriptors" + bytes(range(200))


@pytest.fixture
def home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.delenv(crypto.MASTER_KEY_ENV, raising=False)
    return tmp_path / "home"


@pytest.fixture
def repo(tmp_path: Path, home: Path) -> Iterator[Repository]:
    database = open_database(f"sqlite:///{tmp_path / 'r.db'}", home, create=True)
    yield Repository(database)
    database.close()


def _add(repo: Repository, seed: int, reference: bytes | None = REFERENCE) -> str:
    return repo.add_asset(
        source_sha256=f"{seed:064x}", name=f"m{seed}", n_vertices=10, n_faces=20,
        signature=np.ones(16, np.float32) * seed, profile="robust", n_bits=64,
        key_blob=b"key" + bytes([seed]), source_path=f"/models/m{seed}.ply",
        reference=None if reference is None else (reference + bytes([seed]), INDEX),
    ).id


def test_reference_is_sealed_not_stored_in_clear_and_opens_with_the_master_key(
    repo: Repository,
) -> None:
    asset_id = _add(repo, 1)
    with repo.database.read() as session:
        row = session.get(AssetReferenceRow, asset_id)
    assert row is not None and REFERENCE[:40] not in row.ciphertext
    assert INDEX[:11] not in row.index_ciphertext
    assert repo.load_reference(asset_id) == REFERENCE + b"\x01"
    assert repo.get_asset(asset_id).source_path == "/models/m1.ply"
    # The reference's ciphertext opens neither as a key nor under another master key.
    with pytest.raises(RegistryError):
        crypto.decrypt_key_blob(repo.database.master_key, row.nonce, row.ciphertext, asset_id)
    with pytest.raises(RegistryError):
        crypto.decrypt_key_blob(os.urandom(32), row.nonce, row.ciphertext, asset_id + "#reference")
    assert [(a, b) for a, _, b in repo.reference_indexes()] == [(asset_id, INDEX)]
    assert repo.load_reference(_add(repo, 2, reference=None)) is None


def test_an_oversized_reference_is_refused(repo: Repository) -> None:
    with pytest.raises(RegistryError, match="more than"):
        _add(repo, 1, reference=b"x" * (MAX_REFERENCE_BYTES + 1))
    assert repo.count_assets() == 0  # nothing half-registered


def test_rotation_reseals_the_references(repo: Repository, home: Path) -> None:
    ids = [_add(repo, seed) for seed in range(3)]
    new_id = repo.rotate_master_key(repo.database.master_key)
    with repo.database.read() as session:
        assert set(session.scalars(select(AssetReferenceRow.master_key_id))) == {new_id}
    assert [repo.load_reference(i) for i in ids] == [REFERENCE + bytes([s]) for s in range(3)]
    assert all(blob == INDEX for _, _, blob in repo.reference_indexes())


def test_the_stored_descriptor_index_is_sealed_and_dropped_by_a_rotation(
    repo: Repository,
) -> None:
    _add(repo, 1)
    assert repo.load_descriptor_index() is None
    repo.store_descriptor_index(b"MMDI an index" + bytes(range(64)))
    with repo.database.read() as session:
        row = session.get(DescriptorIndexRow, "partial-match")
    assert row is not None and b"an index" not in row.ciphertext
    assert repo.load_descriptor_index() == b"MMDI an index" + bytes(range(64))
    with pytest.raises(RegistryError):  # not openable as an asset's descriptor set
        crypto.decrypt_key_blob(repo.database.master_key, row.nonce, row.ciphertext,
                                "partial-match#descriptors")
    repo.rotate_master_key(repo.database.master_key)
    assert repo.load_descriptor_index() is None  # derived: rebuilt under the new key


def test_the_reference_listing_and_a_chosen_few_rows(repo: Repository) -> None:
    ids = [_add(repo, seed) for seed in range(3)]
    listing = repo.reference_listing()
    assert sorted(listing) == sorted(ids)
    rows = repo.reference_indexes(ids=[ids[2], ids[0], ids[2]])
    assert sorted(a for a, _, _ in rows) == sorted([ids[0], ids[2]])
    assert all(when == listing[a] for a, when, _ in rows)


def test_export_and_import_carry_the_references_resealed(
    repo: Repository, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    asset_id = _add(repo, 4)
    export = tmp_path / "backup.json"
    assert repo.export_registry(export)["asset_references"] == 1
    text = export.read_text()
    assert base64.b64encode(REFERENCE[:30]).decode()[:20] not in text
    assert json.loads(text)["tables"]["asset_references"][0]["asset_id"] == asset_id
    source = repo.database.master_key
    monkeypatch.setenv(crypto.MASTER_KEY_ENV, base64.b64encode(os.urandom(32)).decode())
    target = Repository(open_database(f"sqlite:///{tmp_path / 't.db'}", tmp_path / "h2", True))
    added = target.import_registry(export, source_master_key=source)
    assert added["asset_references"] == 1
    assert target.load_reference(asset_id) == REFERENCE + b"\x04"
    assert target.import_registry(export, source_master_key=source)["asset_references"] == 0
    target.close()


def test_a_row_that_does_not_open_is_skipped_with_a_reason(
    repo: Repository, caplog: pytest.LogCaptureFixture
) -> None:
    good, bad = _add(repo, 1), _add(repo, 2)
    with repo.database.write() as session:
        session.execute(update(AssetReferenceRow).where(AssetReferenceRow.asset_id == bad)
                        .values(index_ciphertext=b"\x00" * 40))
    rows = {a: blob for a, _, blob in repo.reference_indexes()}
    assert rows == {good: INDEX, bad: None}
    assert f"skipped the reference of asset {bad}" in caplog.text
