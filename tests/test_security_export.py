"""Issue 12, finding 8: an export is signed under the master key and verified in full before
anything is imported; a changed owner, a flipped or swapped ciphertext is refused."""

from __future__ import annotations

import base64
import json
from pathlib import Path

import numpy as np
import pytest

from meshmark.db import crypto
from meshmark.db.database import open_database
from meshmark.db.errors import RegistryError
from meshmark.db.repository import Repository


@pytest.fixture
def home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.delenv(crypto.MASTER_KEY_ENV, raising=False)
    return tmp_path / "home"


def exported(home: Path, tmp_path: Path) -> tuple[Path, bytes]:
    repo = Repository(open_database(f"sqlite:///{home / 'r.db'}", home, create=True))
    for owner in ("alice", "mallory"):
        repo.add_owner(owner)
    for seed in (1, 2):
        asset = repo.add_asset(source_sha256=f"{seed:064x}", name="m", n_vertices=3, n_faces=1,
                               signature=np.ones(4, np.float32) * seed, profile="robust",
                               n_bits=64, key_blob=bytes([seed]) * 40)
        repo.record_issue(asset_id=asset.id, owner_id="alice", payload_hex="ff",
                          output_sha256=f"{seed:064x}", output_path=None)
    path = tmp_path / "export.json"
    repo.export_registry(path)
    master = repo.database.master_key
    repo.close()
    return path, master


def target(tmp_path: Path, master: bytes, monkeypatch) -> Repository:
    monkeypatch.setenv(crypto.MASTER_KEY_ENV, base64.b64encode(master).decode())
    other = tmp_path / "other"
    return Repository(open_database(f"sqlite:///{other / 'r.db'}", other, create=True))


def tamper(path: Path, change) -> None:
    document = json.loads(path.read_text())
    change(document["tables"])
    path.write_text(json.dumps(document))


def swap_ciphertexts(tables):
    a, b = tables["asset_keys"]
    a["ciphertext"], b["ciphertext"] = b["ciphertext"], a["ciphertext"]


def flip_ciphertext(tables):
    raw = bytearray(base64.b64decode(tables["asset_keys"][0]["ciphertext"]["b64"]))
    raw[0] ^= 1
    tables["asset_keys"][0]["ciphertext"]["b64"] = base64.b64encode(bytes(raw)).decode()


@pytest.mark.parametrize("change", [
    lambda t: t["issued_copies"][0].__setitem__("owner_id", "mallory"),
    flip_ciphertext,
    swap_ciphertexts,
    lambda t: t["issued_copies"].pop(),
], ids=["owner-changed", "ciphertext-flipped", "ciphertexts-swapped", "record-dropped"])
def test_a_tampered_export_imports_nothing(home, tmp_path, monkeypatch, change):
    path, master = exported(home, tmp_path)
    tamper(path, change)
    repo = target(tmp_path, master, monkeypatch)
    with pytest.raises(RegistryError, match="signature"):
        repo.import_registry(path)
    assert repo.count_assets() == 0 and repo.list_owners() == []
    repo.close()


def test_an_untouched_export_imports(home, tmp_path, monkeypatch):
    path, master = exported(home, tmp_path)
    repo = target(tmp_path, master, monkeypatch)
    assert repo.import_registry(path)["issued_copies"] == 2
    repo.close()
