"""Registry administration use cases behind ``meshmark init``, ``keys rotate-master``, ``export``,
``import`` and ``audit``: thin wrappers over :class:`~meshmark.db.repository.Repository` that add
what the CLI promises (what to print, where a new key goes), so tests reach them in-process."""

from __future__ import annotations

import base64
import os
from pathlib import Path
from typing import Any

from meshmark.core.errors import MeshmarkError
from meshmark.db import crypto
from meshmark.db.database import safe_url
from meshmark.db.repository import Repository
from meshmark.pipeline.config import Settings
from meshmark.pipeline.connect import open_repository
from meshmark.pipeline.files import read_small_regular_file


def init_registry(settings: Settings) -> dict[str, Any]:
    """Create or upgrade the registry and the master key; ``{"db", "home"}`` (password masked)."""
    repo = open_repository(settings, create=True)
    try:
        return {
            "db": safe_url(settings.db_url),
            "home": str(settings.home),
            "master_key_id": repo.database.master_key_id,
        }
    finally:
        repo.close()


# what a rotation means for the backups made before it (their keys stay sealed under the old key)
EARLIER_EXPORTS = ("exports made before this rotation hold keys sealed under the old master key: "
                   "importing one needs the old key's file (import --source-key-file); without a "
                   "copy of it, run 'meshmark export' again now")


def rotate_master_key(repo: Repository, new_key_file: Path | None = None) -> dict[str, Any]:
    """Re-seal every asset key under a fresh master key; returns the old and new key ids and
    what the rotation means for earlier exports.

    With the key in the home's key file, the file is replaced. With the key in
    ``MESHMARK_MASTER_KEY``, the new key is written base64 to ``new_key_file`` (created 0600,
    never overwritten) for the operator to move into the environment: it is never printed.
    """
    database = repo.database
    old = database.master_key
    from_env = database.master_key_from_env
    if from_env and new_key_file is None:
        raise MeshmarkError(
            f"the master key comes from {crypto.MASTER_KEY_ENV}: give --new-key-file PATH to "
            "receive the new key"
        )
    new = crypto.generate_master_key()
    if new_key_file is not None:
        _write_secret_file(Path(new_key_file), base64.b64encode(new) + b"\n")
    new_id = repo.rotate_master_key(old, new, write_key_file=not from_env)
    result: dict[str, Any] = {"old_master_key_id": crypto.master_key_id(old),
                              "new_master_key_id": new_id, "earlier_exports": EARLIER_EXPORTS}
    if new_key_file is not None:
        result["new_key_file"] = str(new_key_file)
    return result


def _write_secret_file(path: Path, data: bytes) -> None:
    """Create a file readable by its owner only; refuse to replace anything."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise MeshmarkError("refusing to overwrite an existing file", str(path)) from None
    except OSError as exc:
        raise MeshmarkError(f"cannot create file: {exc.strerror}", str(path)) from None
    try:
        os.write(fd, data)
        os.fsync(fd)
    finally:
        os.close(fd)


def read_key_file(path: Path) -> bytes:
    """A master key given as a file: raw 32 bytes (``master.key``) or base64 text."""
    data = read_small_regular_file(path, "key file", 4096)
    if len(data) == crypto.MASTER_KEY_BYTES:
        return data
    try:
        return crypto.decode_master_key(data.decode("ascii"))
    except (UnicodeDecodeError, MeshmarkError):
        raise MeshmarkError("not a master key file (32 raw bytes or base64)", str(path)) from None


def import_registry(
    repo: Repository,
    path: Path,
    *,
    source_key_file: Path | None = None,
    allow_foreign_master_key: bool = False,
) -> dict[str, int]:
    """Merge an export; keys sealed under another master key need that key's file."""
    source = read_key_file(source_key_file) if source_key_file is not None else None
    read_small_regular_file(path, "registry export", None)  # a FIFO would hang the import
    return repo.import_registry(
        Path(path), allow_foreign_master_key=allow_foreign_master_key, source_master_key=source
    )
