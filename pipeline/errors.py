"""Errors of the use cases, under the common :class:`~meshmark.core.errors.MeshmarkError`."""

from __future__ import annotations

from meshmark.core.errors import MeshmarkError


class ConfigError(MeshmarkError):
    """The config file or a setting is unusable (names the file and the key)."""


class EmbedError(MeshmarkError):
    """An embed request itself is unusable (owners, output paths, asset): nothing was written."""


class UnsafePathError(MeshmarkError):
    """A path escapes the folder it must stay in (symlink or ``..``)."""
