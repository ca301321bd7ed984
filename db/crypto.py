"""Encryption at rest of the per-asset keys, under one master key.

The master key is 32 random bytes, either in ``<home>/master.key`` (created 0600, refused when the
group or others can read it) or base64 in ``MESHMARK_MASTER_KEY``. Each asset's key blob is sealed
with AES-256-GCM, the asset id as associated data, so a ciphertext copied onto another asset's row
fails to open. No function here puts key bytes in an exception, a log line or a repr.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import hmac
import logging
import os
import secrets
import stat
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

from Crypto.Cipher import AES

from meshmark.db.errors import RegistryError

log = logging.getLogger(__name__)

MASTER_KEY_BYTES = 32
MASTER_KEY_FILE = "master.key"
MASTER_KEY_ENV = "MESHMARK_MASTER_KEY"
NONCE_BYTES = 12
TAG_BYTES = 16
# Domain separation: the fingerprint of the key is not a hash anyone else computes of it.
_KEY_ID_LABEL = b"meshmark/master-key-id/v1\x00"


def master_key_id(master: bytes) -> str:
    """Public fingerprint of a master key (16 hex digits), stored beside every ciphertext."""
    return hashlib.sha256(_KEY_ID_LABEL + master).hexdigest()[:16]


_CHECK_LABEL = b"meshmark/master-key-check/v1"


def master_key_check(master: bytes) -> str:
    """The check value a registry stores of its master key: HMAC-SHA256 of a fixed label."""
    return hmac.new(bytes(master), _CHECK_LABEL, hashlib.sha256).hexdigest()


def generate_master_key() -> bytes:
    """32 bytes from the OS's CSPRNG."""
    return secrets.token_bytes(MASTER_KEY_BYTES)


def _check_length(master: bytes, origin: str) -> bytes:
    if len(master) != MASTER_KEY_BYTES:
        raise RegistryError(
            f"master key from {origin} has {len(master)} bytes, expected {MASTER_KEY_BYTES}"
        )
    return master


def create_master_key_file(path: Path) -> bytes:
    """Create a new key file readable by its owner only; refuse to overwrite an existing one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    master = generate_master_key()
    try:
        # O_EXCL: never clobber a key that encrypts existing rows; 0o600 from the first byte on.
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError as exc:
        raise RegistryError("master key file already exists", path=str(path)) from exc
    try:
        os.write(fd, master)
        os.fsync(fd)
    finally:
        os.close(fd)
    log.info("created master key %s (id %s)", path, master_key_id(master))
    return master


def read_master_key_file(path: Path) -> bytes:
    """Read a key file, refusing one that the group or others may read or write."""
    path = Path(path)
    try:
        info = path.stat()
    except FileNotFoundError as exc:
        raise RegistryError(
            f"no master key: restore it from your backup or set {MASTER_KEY_ENV} (a new "
            "registry gets one from `meshmark init`, an existing one never does)", path=str(path)
        ) from exc
    mode = stat.S_IMODE(info.st_mode)
    if mode & 0o077:
        raise RegistryError(
            f"master key file is accessible by group or others (mode {mode:04o}); "
            f"run `chmod 600 {path}`",
            path=str(path),
        )
    return _check_length(path.read_bytes(), str(path))


@contextmanager
def rotation_lock(key_path: Path, *, wait: bool = True) -> Iterator[bool]:
    """Hold an exclusive ``flock`` on the key file's folder (the home) while a rotation runs;
    yields whether it was taken (``wait=False``: False at once if a rotation holds it).

    A process that finds ``master.key.new`` takes it without waiting before deciding that a
    rotation was interrupted: one still in its transaction has written the new key but sealed
    no committed row under it yet, and discarding its key then would lose every asset key.
    The kernel drops the lock of a process that dies. Without ``fcntl`` it is always taken.
    """
    try:
        import fcntl
    except ImportError:  # not POSIX: no cross-process lock (as before)
        yield True
        return
    fd = os.open(Path(key_path).parent, os.O_RDONLY)  # no lock file of its own in the home
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            yield False
            return
        yield True
    finally:
        os.close(fd)  # releases the lock


def write_master_key_file(path: Path, master: bytes) -> None:
    """Replace a key file atomically (temp file 0600, fsync, rename), for key rotation."""
    path = Path(path)
    _check_length(master, "the caller")
    tmp = path.with_name(path.name + ".tmp")
    tmp.unlink(missing_ok=True)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        os.write(fd, master)
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def decode_master_key(text: str) -> bytes:
    """The master key from its base64 form (as in ``MESHMARK_MASTER_KEY``)."""
    try:
        master = base64.b64decode(text.strip(), validate=True)
    except (binascii.Error, ValueError):
        # `from None`: the decoder's message may quote part of the secret.
        raise RegistryError(f"{MASTER_KEY_ENV} is not valid base64") from None
    return _check_length(master, MASTER_KEY_ENV)


def load_master_key(
    home: Path, create: bool = False, environ: Mapping[str, str] | None = None
) -> bytes:
    """The master key: from the environment if set, else the home's key file (made if asked)."""
    env = os.environ if environ is None else environ
    if env.get(MASTER_KEY_ENV):
        return decode_master_key(env[MASTER_KEY_ENV])
    path = Path(home) / MASTER_KEY_FILE
    if create and not path.exists():
        try:
            return create_master_key_file(path)
        except RegistryError:
            if not path.exists():
                raise
            # Another `meshmark init` created it a moment ago: use theirs.
    return read_master_key_file(path)


def encrypt_key_blob(master: bytes, blob: bytes, asset_id: str) -> tuple[bytes, bytes]:
    """Seal an asset's key blob; returns ``(nonce, ciphertext || tag)``."""
    nonce = secrets.token_bytes(NONCE_BYTES)
    cipher = AES.new(master, AES.MODE_GCM, nonce=nonce, mac_len=TAG_BYTES)
    cipher.update(asset_id.encode("utf-8"))
    ciphertext, tag = cipher.encrypt_and_digest(bytes(blob))
    return nonce, ciphertext + tag


def decrypt_key_blob(master: bytes, nonce: bytes, ciphertext: bytes, asset_id: str) -> bytes:
    """Open a sealed key blob; any wrong key, wrong asset or flipped bit is a RegistryError."""
    failure = f"cannot decrypt the key of asset {asset_id}: wrong master key or tampered registry"
    if len(ciphertext) < TAG_BYTES or len(nonce) != NONCE_BYTES:
        raise RegistryError(failure)
    cipher = AES.new(master, AES.MODE_GCM, nonce=bytes(nonce), mac_len=TAG_BYTES)
    cipher.update(asset_id.encode("utf-8"))
    body, tag = bytes(ciphertext[:-TAG_BYTES]), bytes(ciphertext[-TAG_BYTES:])
    try:
        return cipher.decrypt_and_verify(body, tag)
    except ValueError:
        # `from None`: the library's exception carries nothing useful and must not chain.
        raise RegistryError(failure) from None
