"""Mesh file formats: built-in OBJ, PLY and glTF/GLB readers, plus third-party entry points.

:func:`read_mesh` reads any supported file into a document that rewrites it with new vertex
positions only; :func:`write_ply_mesh` and :func:`write_obj_mesh` write a bare triangle mesh from
scratch (generated meshes, cleaned copies).

A third party adds a format by declaring an entry point in the ``meshmark.formats`` group whose
object is a :class:`~meshmark.plugins.formats.base.MeshFormat` class (or instance).
"""

from __future__ import annotations

import importlib
import os
import sys
from importlib.metadata import entry_points
from pathlib import Path

import numpy as np

from meshmark.core.errors import InvalidMeshError, MeshmarkError
from meshmark.plugins.formats.base import MeshDocument, MeshFormat
from meshmark.plugins.formats.errors import (
    CorruptFileError,
    UnsafeFileError,
    UnsupportedFormatError,
)
from meshmark.plugins.formats.obj import write_obj_mesh
from meshmark.plugins.formats.ply import write_ply_mesh
from meshmark.plugins.formats.safety import not_regular_reason

ENTRY_POINT_GROUP = "meshmark.formats"

__all__ = [
    "MeshDocument",
    "MeshFormat",
    "available_formats",
    "format_for",
    "read_mesh",
    "write_obj_mesh",
    "write_ply_mesh",
]


class _DeferredFormat:
    """A built-in format whose module is imported when a file of its kind is first read: glTF's
    imports pygltflib and DracoPy, which a command on a PLY or OBJ file never uses."""

    def __init__(self, name: str, suffixes: tuple[str, ...], target: str) -> None:
        self.name, self.suffixes, self.target = name, suffixes, target

    def load(self) -> MeshFormat:
        """The format object itself (imports its module)."""
        module, attr = self.target.split(":")
        return getattr(importlib.import_module(module), attr)()

    def read(self, path: Path) -> MeshDocument:
        return self.load().read(path)


GLTF = _DeferredFormat("gltf", (".gltf", ".glb"), "meshmark.plugins.formats.gltf:GltfFormat")


def _builtin_formats() -> dict[str, MeshFormat]:
    from meshmark.plugins.formats.obj import ObjFormat
    from meshmark.plugins.formats.ply import PlyFormat

    return {fmt.name: fmt for fmt in (ObjFormat(), PlyFormat(), GLTF)}


def _installed_state() -> tuple:
    """What installing or removing a distribution changes: ``sys.path`` and the stat of each
    of its folders (a new ``.dist-info`` folder changes its parent's mtime and link count)."""
    state: list[tuple] = []
    for entry in sys.path:
        try:
            info = os.stat(entry or ".")
            state.append((entry, info.st_mtime_ns, info.st_nlink, info.st_size, info.st_ino))
        except OSError:
            state.append((entry, None))
    return tuple(state)


_REGISTRY: tuple[tuple, dict[str, MeshFormat]] | None = None


def _scan_formats() -> dict[str, MeshFormat]:
    formats = _builtin_formats()
    builtin_targets = {
        getattr(f, "target", f"{type(f).__module__}:{type(f).__name__}") for f in formats.values()
    }
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.value in builtin_targets:
            continue  # our own pyproject declares the built-ins too
        try:
            obj = ep.load()
            fmt = obj() if isinstance(obj, type) else obj
        except Exception:  # a third-party plugin's bug must not break the rest
            continue
        formats[getattr(fmt, "name", ep.name)] = fmt
    return formats


def available_formats() -> dict[str, MeshFormat]:
    """All formats by name: the built-ins, then entry points (which may override a built-in).

    An entry point that fails to load is skipped, so one broken plugin cannot stop meshmark.
    Looking the entry points up reads every installed distribution's metadata, so the result
    is kept and looked up again only when ``sys.path`` or one of its folders changes (a
    distribution installed or removed); a crawl of many small files pays for it once.
    """
    global _REGISTRY
    state = _installed_state()
    if _REGISTRY is None or _REGISTRY[0] != state:
        _REGISTRY = (state, _scan_formats())
    return dict(_REGISTRY[1])


def format_for(path: str | Path) -> MeshFormat:
    """The format whose suffixes match ``path``; :class:`UnsupportedFormatError` otherwise."""
    path = Path(path)
    suffix = path.suffix.lower()
    formats = available_formats()
    for fmt in formats.values():
        if suffix in (s.lower() for s in fmt.suffixes):
            return fmt
    known = sorted({s for f in formats.values() for s in f.suffixes})
    raise UnsupportedFormatError(
        f"unsupported file type {suffix or '(no suffix)'!r}; supported: {', '.join(known)}",
        str(path),
    )


# Far beyond any real model in any unit, and far below where squares and sums overflow float64.
MAX_COORDINATE = 1e15


def check_coordinates(positions: np.ndarray) -> None:
    """An InvalidMeshError unless every coordinate is finite and at most MAX_COORDINATE."""
    P = np.asarray(positions, dtype=np.float64)
    if P.size and not np.all(np.isfinite(P)):
        raise InvalidMeshError("the file has NaN or infinite vertex coordinates")
    if P.size and float(np.abs(P).max()) > MAX_COORDINATE:
        raise InvalidMeshError(f"vertex coordinates beyond +-{MAX_COORDINATE:g}")


def read_mesh(path: str | Path) -> MeshDocument:
    """Read any supported file.

    Raises
    ------
    UnsupportedFormatError
        Unknown suffix, or a feature inside the file that cannot be written back faithfully.
    CorruptFileError
        Missing, empty, truncated or garbled file. Both carry ``path`` and a one-line reason.
    """
    path = Path(path)
    fmt = format_for(path)
    if not path.exists():
        raise CorruptFileError("file not found", str(path))
    if not path.is_file():
        raise UnsafeFileError(not_regular_reason(path.stat().st_mode), str(path))
    if path.stat().st_size == 0:
        raise CorruptFileError("file is empty", str(path))
    try:
        document = fmt.read(path)
        check_coordinates(document.positions)
        return document
    except MeshmarkError as err:
        if err.path is None:
            err.with_path(str(path))
        raise
    except Exception as err:  # any parser failure is a corrupt file, in one line
        reason = " ".join(str(err).split()) or type(err).__name__
        raise CorruptFileError(f"cannot parse {fmt.name} file: {reason}", str(path)) from err
