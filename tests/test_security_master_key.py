"""Issue 12, finding 6: a registry records a check value of its master key and refuses any other.

The check value is HMAC-SHA256 of a fixed label under the master key, in the
``registry_settings`` table (migration 0002). A wrong ``MESHMARK_MASTER_KEY`` is refused when the
registry is opened, a replaced key file when the key is first used; ``init`` never creates a new
master key for a registry that exists.
"""

from __future__ import annotations

import base64
from pathlib import Path

import pytest

from meshmark.db import crypto
from meshmark.db.database import open_database as open_registry
from meshmark.db.errors import RegistryError
from meshmark.db.repository import Repository

BLOB = b"k" * 40


def url(home: Path) -> str:
    return f"sqlite:///{home / 'registry.db'}"


@pytest.fixture
def home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.delenv(crypto.MASTER_KEY_ENV, raising=False)
    return tmp_path / "home"


def add_asset(repo: Repository, seed: int) -> str:
    import numpy as np

    return repo.add_asset(
        source_sha256=f"{seed:064x}", name="m", n_vertices=3, n_faces=1,
        signature=np.ones(4, np.float32) * seed, profile="robust", n_bits=64, key_blob=BLOB,
    ).id


def test_a_wrong_key_in_the_environment_is_refused_at_open(home, monkeypatch):
    registry = open_registry(url(home), home, create=True)
    add_asset(Repository(registry), 1)
    registry.close()
    monkeypatch.setenv(crypto.MASTER_KEY_ENV,
                       base64.b64encode(crypto.generate_master_key()).decode())
    with pytest.raises(RegistryError, match="not this registry's master key"):
        open_registry(url(home), home)


def test_a_wrong_key_cannot_seal_a_new_asset_into_a_registry_without_assets(home, monkeypatch):
    open_registry(url(home), home, create=True).close()  # empty: no asset key to compare with
    (home / "master.key").unlink()
    (home / "master.key").write_bytes(crypto.generate_master_key())
    (home / "master.key").chmod(0o600)
    registry = open_registry(url(home), home)
    with pytest.raises(RegistryError, match="not this registry's master key"):
        add_asset(Repository(registry), 2)
    assert Repository(registry).count_assets() == 0
    registry.close()


def test_init_never_replaces_the_master_key_of_an_existing_registry(home):
    registry = open_registry(url(home), home, create=True)
    asset = add_asset(Repository(registry), 3)
    registry.close()
    key = home / "master.key"
    original = key.read_bytes()
    key.rename(home / "moved-away.key")
    with pytest.raises(RegistryError) as caught:
        open_registry(url(home), home, create=True)
    assert "run `meshmark init`" not in str(caught.value) and "restore" in str(caught.value)
    assert not key.exists()
    with pytest.raises(RegistryError, match="restore"):
        Repository(open_registry(url(home), home)).load_key(asset)
    (home / "moved-away.key").rename(key)
    assert key.read_bytes() == original
    assert Repository(open_registry(url(home), home, create=True)).load_key(asset) == BLOB


def test_rotation_moves_the_check_value_to_the_new_key(home):
    registry = open_registry(url(home), home, create=True)
    repo = Repository(registry)
    asset = add_asset(repo, 4)
    repo.rotate_master_key(registry.master_key)
    registry.close()
    reopened = open_registry(url(home), home)
    assert Repository(reopened).load_key(asset) == BLOB
    reopened.close()


def test_a_registry_from_before_the_check_value_gets_one_from_its_rows(home):
    from meshmark.db.models import RegistrySetting

    registry = open_registry(url(home), home, create=True)
    asset = add_asset(Repository(registry), 5)
    with registry.write() as session:  # as migration 0002 leaves an older registry
        session.query(RegistrySetting).delete()
    registry.close()
    registry = open_registry(url(home), home)
    assert Repository(registry).load_key(asset) == BLOB
    with registry.read() as session:
        assert session.get(RegistrySetting, "master_key_check") is not None
    registry.close()
