"""Errors of the format plugins, under the common :class:`~meshmark.core.errors.MeshmarkError`."""

from __future__ import annotations

from meshmark.core.errors import MeshmarkError


class UnsupportedFormatError(MeshmarkError):
    """The file's format, or a feature inside it, cannot be read or written faithfully."""


class CorruptFileError(MeshmarkError):
    """The file claims a supported format but cannot be parsed (truncated, garbled)."""
