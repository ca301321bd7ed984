"""Typed errors: every one carries the file (when known) and a one-line reason.

The CLI turns any :class:`MeshmarkError` into ``<file>: <reason>`` on stderr and exit code 2.
"""

from __future__ import annotations


class MeshmarkError(Exception):
    """Base of every error meshmark raises on purpose."""

    def __init__(self, reason: str, path: str | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.path = path

    def with_path(self, path: str) -> MeshmarkError:
        """Attach the file the error is about (returns self, for ``raise err.with_path(p)``)."""
        self.path = str(path)
        return self

    def __str__(self) -> str:
        return f"{self.path}: {self.reason}" if self.path else self.reason


class InvalidMeshError(MeshmarkError):
    """The arrays are not a usable triangle mesh (NaN, out-of-range indices, no faces)."""


class DegenerateMeshError(MeshmarkError):
    """A valid mesh whose geometry cannot carry a mark (flat, zero area, all coplanar)."""


class MeshTooSmallError(MeshmarkError):
    """The mesh has fewer carriers than the payload needs."""


class UnsupportedFormatError(MeshmarkError):
    """The file's format, or a feature inside it, cannot be read or written faithfully."""


class CorruptFileError(MeshmarkError):
    """The file claims a supported format but cannot be parsed (truncated, garbled)."""


class RegistryError(MeshmarkError):
    """The registry is missing, locked, or holds no such record."""


class UnsafePathError(MeshmarkError):
    """A path escapes the folder it must stay in (symlink or ``..``)."""
