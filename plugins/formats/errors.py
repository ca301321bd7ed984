"""Errors of the format plugins, under the common :class:`~meshmark.core.errors.MeshmarkError`."""

from __future__ import annotations

from meshmark.core.errors import MeshmarkError


class UnsupportedFormatError(MeshmarkError):
    """The file's format, or a feature inside it, cannot be read or written faithfully."""


class UnsafeFileError(MeshmarkError):
    """A file the input names (a side file) or the input itself is not a regular file safely
    inside its folder: a symlink leading out, the meshmark home, a FIFO or a device."""


class CorruptFileError(MeshmarkError):
    """The file claims a supported format but cannot be parsed (truncated, garbled)."""
