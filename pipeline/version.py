"""The installed meshmark's version, as issued copies and evidence reports record it."""

from __future__ import annotations

from importlib import metadata


def meshmark_version() -> str:
    """The distribution's version (``unknown`` when run from a tree that is not installed)."""
    try:
        return metadata.version("meshmark")
    except metadata.PackageNotFoundError:
        return "unknown"
