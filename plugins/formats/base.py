"""The format plugin contract: a loaded file that can be rewritten with new vertex positions only.

Every format keeps the bytes it does not understand; the pipeline only ever sees world-space
positions and triangles, and hands back new positions in the same order.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path
from typing import BinaryIO, Protocol, runtime_checkable

import numpy as np

from meshmark.core.errors import InvalidMeshError, MeshmarkError
from meshmark.plugins.formats.safety import read_regular


@runtime_checkable
class MeshDocument(Protocol):
    """One loaded file.

    Attributes
    ----------
    path : Path
        The file read.
    format_name : str
        Name of the format plugin that read it (``"obj"``, ``"ply"``, ``"gltf"``).
    positions : (n, 3) float64
        World-space position of every original vertex (all meshes and primitives concatenated,
        node transforms applied), in the model's units.
    faces : (m, 3) int64
        Triangles indexing ``positions`` (polygons, strips and fans triangulated).
    """

    path: Path
    format_name: str
    positions: np.ndarray
    faces: np.ndarray

    def write(self, out_path: Path, new_positions: np.ndarray) -> None:
        """Write a copy identical to the input except vertex positions (atomically)."""
        ...


@runtime_checkable
class MeshFormat(Protocol):
    """A reader for one file format, found by suffix."""

    name: str
    suffixes: tuple[str, ...]

    def read(self, path: Path) -> MeshDocument: ...


def triangulate_fan(polygon: list[int] | np.ndarray) -> list[tuple[int, int, int]]:
    """Fan triangles ``(p0, p_i, p_i+1)`` of one polygon; fewer than 3 corners give none."""
    return [(polygon[0], polygon[i], polygon[i + 1]) for i in range(1, len(polygon) - 1)]


def changed_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per row of two (n, k) arrays: whether any column differs (column by column: numpy's
    ``any(axis=1)`` over 3 columns is several times slower)."""
    out = np.zeros(len(a), dtype=bool)
    for j in range(a.shape[1]):
        out |= a[:, j] != b[:, j]
    return out


def check_new_positions(new_positions: np.ndarray, n: int) -> np.ndarray:
    """Return ``new_positions`` as (n, 3) float64 or raise :class:`InvalidMeshError`."""
    P = np.asarray(new_positions, dtype=np.float64)
    if P.shape != (n, 3):
        raise InvalidMeshError(f"new positions must be ({n}, 3), got {P.shape}")
    if not np.all(np.isfinite(P)):
        raise InvalidMeshError("new positions contain NaN or infinite values")
    return P


_BEFORE_PUBLISH: ContextVar[Callable[[Path, Path], None] | None] = ContextVar(
    "meshmark_before_publish", default=None
)


@contextmanager
def before_publish(hook: Callable[[Path, Path], None]) -> Iterator[None]:
    """Inside the block, :func:`atomic_write` calls ``hook(final_path, temporary_path)`` after
    the temporary file is complete and synced and before it is renamed to its final name."""
    token = _BEFORE_PUBLISH.set(hook)
    try:
        yield
    finally:
        _BEFORE_PUBLISH.reset(token)


def atomic_write(out_path: Path, write: Callable[[BinaryIO], object]) -> None:
    """Call ``write(file)`` on a temporary file beside ``out_path``, then ``os.replace`` it.

    The temporary file lives in the destination folder so the final rename never crosses file
    systems and a crash never leaves a half-written output under the real name.
    """
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{out_path.name}.", suffix=".tmp", dir=out_path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp_name, 0o644)  # mkstemp's 0600 would hide deliveries from other services
        hook = _BEFORE_PUBLISH.get()
        if hook is not None:  # e.g. record the issue before the copy is visible (embed)
            hook(out_path, Path(tmp_name))
        os.replace(tmp_name, out_path)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise


def atomic_write_bytes(out_path: Path, data: bytes | np.ndarray) -> None:
    """Write ``data`` (bytes, or a contiguous uint8 array) to ``out_path`` atomically (see
    :func:`atomic_write`)."""
    view = data if isinstance(data, bytes) else data.data  # an array: its buffer, no copy
    atomic_write(out_path, lambda handle: handle.write(view))


def check_sidecars(copies: list[tuple[Path, Path]]) -> None:
    """Refuse, before anything is written, a side file already beside the output with other
    bytes than the input's (another model's ``mat.mtl`` or texture of the same name): the copy
    would be delivered pointing at it. The same bytes (another owner's copy) are fine."""
    for source, target in copies:
        if not os.path.lexists(target) or os.path.realpath(target) == os.path.realpath(source):
            continue
        try:
            same = read_regular(Path(target), "side file") == read_regular(Path(source),
                                                                           "side file")
        except MeshmarkError:
            same = False
        if not same:
            raise MeshmarkError(
                "a different file of this name is already beside the output (another model's "
                "side file?): deliver this model into another folder", str(target))


def copy_sidecar(source: Path, target: Path) -> None:
    """Copy a side file (material, texture, buffer) beside an output unless already there.

    ``source`` must come from :func:`~meshmark.plugins.formats.safety.side_file_source` (a
    checked regular file); it is read without following a symlink swapped in since.
    """
    if os.path.lexists(target):
        return
    if os.path.realpath(target) == os.path.realpath(source):
        return
    atomic_write_bytes(target, read_regular(Path(source), "side file"))
