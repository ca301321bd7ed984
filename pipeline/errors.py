"""Errors of the use cases, under the common :class:`~meshmark.core.errors.MeshmarkError`."""

from __future__ import annotations

from meshmark.core.errors import MeshmarkError
from meshmark.plugins.formats.errors import UnsafeFileError


class ConfigError(MeshmarkError):
    """The config file or a setting is unusable (names the file and the key)."""


class EmbedError(MeshmarkError):
    """An embed request itself is unusable (owners, output paths, asset): nothing was written."""


class OutputError(MeshmarkError):
    """The output side failed (a file where a folder should be, a full disk, no permission):
    not the input's fault, so the daemon leaves the input in place and the job retryable."""


class UnsafePathError(UnsafeFileError):
    """A path escapes the folder it must stay in (symlink or ``..``), or is not a regular file."""


class ReindexError(MeshmarkError):
    """An asset's reference cannot be rebuilt: its original is not where it was registered
    from, or the file given is not that original."""
