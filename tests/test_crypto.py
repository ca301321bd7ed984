"""Specification of key encryption at rest (meshmark.db.crypto): no database needed."""

from __future__ import annotations

import base64
import os
import re
import stat
from pathlib import Path

import pytest

from meshmark.db import crypto
from meshmark.db.errors import RegistryError

BLOB = b"asset-secret:\x00\x01\x02" + bytes(range(200))


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def _forms(secret: bytes) -> list[str]:
    """Every way a secret could leak into text."""
    return [
        secret.hex(),
        base64.b64encode(secret).decode(),
        repr(secret)[2:-1][:40],
    ]


def test_master_key_file_is_created_owner_only_whatever_the_umask(tmp_path: Path) -> None:
    old_umask = os.umask(0)
    try:
        master = crypto.load_master_key(tmp_path / "home", create=True, environ={})
    finally:
        os.umask(old_umask)
    path = tmp_path / "home" / crypto.MASTER_KEY_FILE
    assert _mode(path) == 0o600
    assert len(master) == 32
    assert path.read_bytes() == master
    assert crypto.load_master_key(tmp_path / "home", environ={}) == master


def test_create_never_overwrites_an_existing_master_key(tmp_path: Path) -> None:
    first = crypto.load_master_key(tmp_path, create=True, environ={})
    assert crypto.load_master_key(tmp_path, create=True, environ={}) == first
    with pytest.raises(RegistryError, match="already exists"):
        crypto.create_master_key_file(tmp_path / crypto.MASTER_KEY_FILE)
    assert (tmp_path / crypto.MASTER_KEY_FILE).read_bytes() == first


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o660])
def test_master_key_readable_by_group_or_world_is_refused(tmp_path: Path, mode: int) -> None:
    master = crypto.load_master_key(tmp_path, create=True, environ={})
    path = tmp_path / crypto.MASTER_KEY_FILE
    path.chmod(mode)
    with pytest.raises(RegistryError, match=r"group or others.*chmod 600") as info:
        crypto.load_master_key(tmp_path, environ={})
    assert info.value.path == str(path)
    for form in _forms(master):
        assert form not in str(info.value)


def test_missing_master_key_says_run_init(tmp_path: Path) -> None:
    with pytest.raises(RegistryError, match="meshmark init"):
        crypto.load_master_key(tmp_path, environ={})


def test_master_key_file_of_wrong_length_is_refused(tmp_path: Path) -> None:
    path = tmp_path / crypto.MASTER_KEY_FILE
    fd = os.open(path, os.O_WRONLY | os.O_CREAT, 0o600)
    os.write(fd, b"short")
    os.close(fd)
    with pytest.raises(RegistryError, match="5 bytes, expected 32"):
        crypto.load_master_key(tmp_path, environ={})


def test_environment_master_key_wins_over_the_file(tmp_path: Path) -> None:
    crypto.load_master_key(tmp_path, create=True, environ={})
    env_key = os.urandom(32)
    environ = {crypto.MASTER_KEY_ENV: base64.b64encode(env_key).decode()}
    assert crypto.load_master_key(tmp_path, environ=environ) == env_key


@pytest.mark.parametrize("value", ["not base64 !!", base64.b64encode(b"x" * 31).decode()])
def test_bad_environment_master_key_is_refused_without_echoing_it(
    tmp_path: Path, value: str
) -> None:
    with pytest.raises(RegistryError, match=crypto.MASTER_KEY_ENV) as info:
        crypto.load_master_key(tmp_path, environ={crypto.MASTER_KEY_ENV: value})
    assert value not in str(info.value)
    assert info.value.__cause__ is None


def test_rewritten_key_file_is_atomic_and_owner_only(tmp_path: Path) -> None:
    path = tmp_path / crypto.MASTER_KEY_FILE
    crypto.create_master_key_file(path)
    new = crypto.generate_master_key()
    crypto.write_master_key_file(path, new)
    assert path.read_bytes() == new
    assert _mode(path) == 0o600
    assert sorted(p.name for p in tmp_path.iterdir()) == [crypto.MASTER_KEY_FILE]


def test_master_key_id_is_a_stable_fingerprint_not_the_key() -> None:
    master = crypto.generate_master_key()
    key_id = crypto.master_key_id(master)
    assert re.fullmatch(r"[0-9a-f]{16}", key_id)
    assert key_id == crypto.master_key_id(master)
    assert key_id != crypto.master_key_id(crypto.generate_master_key())
    assert key_id not in master.hex()


def test_key_blob_round_trips_and_each_seal_is_fresh() -> None:
    master = crypto.generate_master_key()
    nonce, ciphertext = crypto.encrypt_key_blob(master, BLOB, "a-000000000001")
    assert len(nonce) == crypto.NONCE_BYTES
    assert len(ciphertext) == len(BLOB) + crypto.TAG_BYTES
    assert BLOB not in ciphertext
    assert crypto.decrypt_key_blob(master, nonce, ciphertext, "a-000000000001") == BLOB
    nonce2, ciphertext2 = crypto.encrypt_key_blob(master, BLOB, "a-000000000001")
    assert nonce2 != nonce and ciphertext2 != ciphertext


FAILURE = "cannot decrypt the key of asset a-000000000001: wrong master key or tampered registry"


@pytest.mark.parametrize("where", ["nonce", "body", "tag"])
def test_any_flipped_bit_is_detected(where: str) -> None:
    master = crypto.generate_master_key()
    nonce, ciphertext = crypto.encrypt_key_blob(master, BLOB, "a-000000000001")
    nonce, ciphertext = bytearray(nonce), bytearray(ciphertext)
    if where == "nonce":
        nonce[3] ^= 0x01
    elif where == "body":
        ciphertext[10] ^= 0x80
    else:
        ciphertext[-1] ^= 0x01
    with pytest.raises(RegistryError) as info:
        crypto.decrypt_key_blob(master, bytes(nonce), bytes(ciphertext), "a-000000000001")
    assert str(info.value) == FAILURE
    assert info.value.__cause__ is None and info.value.__suppress_context__


def test_truncated_ciphertext_is_detected() -> None:
    master = crypto.generate_master_key()
    nonce, ciphertext = crypto.encrypt_key_blob(master, BLOB, "a-000000000001")
    for cut in (ciphertext[:5], ciphertext[:-1], b""):
        with pytest.raises(RegistryError, match="tampered"):
            crypto.decrypt_key_blob(master, nonce, cut, "a-000000000001")


def test_ciphertext_moved_to_another_asset_does_not_open() -> None:
    master = crypto.generate_master_key()
    nonce, ciphertext = crypto.encrypt_key_blob(master, BLOB, "a-000000000001")
    with pytest.raises(RegistryError, match="asset a-000000000002: wrong master key"):
        crypto.decrypt_key_blob(master, nonce, ciphertext, "a-000000000002")


def test_wrong_master_key_is_refused_without_naming_either_key() -> None:
    master, other = crypto.generate_master_key(), crypto.generate_master_key()
    nonce, ciphertext = crypto.encrypt_key_blob(master, BLOB, "a-000000000001")
    with pytest.raises(RegistryError) as info:
        crypto.decrypt_key_blob(other, nonce, ciphertext, "a-000000000001")
    assert str(info.value) == FAILURE
    for secret in (master, other, BLOB):
        for form in _forms(secret):
            assert form not in str(info.value)
