"""Content hashes of the files the use cases read and write."""

from __future__ import annotations

import hashlib
import os
import stat
from pathlib import Path

from meshmark.plugins.formats.errors import CorruptFileError, UnsafeFileError
from meshmark.plugins.formats.safety import not_regular_reason

_CHUNK = 1 << 20


def sha256_file(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes: identifies a source asset, a delivered copy, a scan."""
    digest = hashlib.sha256()
    try:
        # Non-blocking open, then "regular file?" on the descriptor: a FIFO, a device or
        # /dev/zero behind a symlink is refused at once instead of hanging the caller.
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        raise CorruptFileError(f"cannot read file: {exc.strerror or exc}", str(path)) from None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise UnsafeFileError(not_regular_reason(os.fstat(fd).st_mode), str(path))
        with os.fdopen(fd, "rb", closefd=False) as handle:
            for chunk in iter(lambda: handle.read(_CHUNK), b""):
                digest.update(chunk)
    except OSError as exc:
        raise CorruptFileError(f"cannot read file: {exc.strerror or exc}", str(path)) from None
    finally:
        os.close(fd)
    return digest.hexdigest()
