"""Content hashes of the files the use cases read and write."""

from __future__ import annotations

import hashlib
from pathlib import Path

from meshmark.plugins.formats.errors import CorruptFileError

_CHUNK = 1 << 20


def sha256_file(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes: identifies a source asset, a delivered copy, a scan."""
    digest = hashlib.sha256()
    try:
        with open(path, "rb") as handle:
            for chunk in iter(lambda: handle.read(_CHUNK), b""):
                digest.update(chunk)
    except OSError as exc:
        raise CorruptFileError(f"cannot read file: {exc.strerror or exc}", str(path)) from None
    return digest.hexdigest()
