"""The common error base, and the core's own errors (the mesh itself cannot carry a mark).

Every error meshmark raises on purpose is a :class:`MeshmarkError` carrying the file (when known)
and a one-line reason; the CLI turns any of them into ``<file>: <reason>`` on stderr and exit code
2. Each layer defines its own beside its code: :mod:`meshmark.db.errors` (``RegistryError``),
:mod:`meshmark.plugins.formats.errors` (``UnsupportedFormatError``, ``CorruptFileError``),
:mod:`meshmark.pipeline.errors` (``ConfigError``, ``EmbedError``, ``UnsafePathError``).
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


class CorruptReferenceError(MeshmarkError):
    """A stored registration reference that this meshmark cannot read (damaged, or of an unknown
    format version)."""
