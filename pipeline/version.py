"""The installed meshmark's version, as issued copies and evidence reports record it."""

from __future__ import annotations

import functools
from importlib import metadata


@functools.cache
def meshmark_version() -> str:
    """The distribution's version (``unknown`` when run from a tree that is not installed).

    Read once per process: every issued copy records it, and the metadata lookup scans
    ``sys.path``.
    """
    try:
        return metadata.version("meshmark")
    except metadata.PackageNotFoundError:
        return "unknown"
