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


def read_small_regular_file(path: str | Path, what: str, max_bytes: int | None) -> bytes:
    """The bytes of a regular file (symlinks followed) of at most ``max_bytes``; with
    ``max_bytes`` None only the check (nothing read, ``b""`` returned).

    Opened without blocking and checked on the descriptor: a FIFO or device (``/dev/zero``
    behind a symlink) is refused at once instead of hanging the caller or filling its memory.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        raise CorruptFileError(f"cannot read {what}: {exc.strerror or exc}", str(path)) from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise UnsafeFileError(not_regular_reason(info.st_mode), str(path))
        if max_bytes is None:
            return b""
        if info.st_size > max_bytes:
            raise CorruptFileError(
                f"{info.st_size} bytes is more than a {what} holds (at most {max_bytes})", str(path)
            )
        with os.fdopen(fd, "rb", closefd=False) as handle:
            return handle.read(max_bytes + 1)[:max_bytes]
    except OSError as exc:
        raise CorruptFileError(f"cannot read {what}: {exc.strerror or exc}", str(path)) from None
    finally:
        os.close(fd)
