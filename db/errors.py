"""Errors of the registry layer, under the common :class:`~meshmark.core.errors.MeshmarkError`."""

from __future__ import annotations

from meshmark.core.errors import MeshmarkError


class RegistryError(MeshmarkError):
    """The registry is missing, locked, or holds no such record."""
