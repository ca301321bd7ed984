"""Stanford PLY through plyfile: ASCII and binary (little or big endian).

Every element, property, comment and obj_info line is carried over; only ``vertex`` x, y, z are
replaced, cast back to the dtype the input stored them in.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from plyfile import PlyData, PlyElement, PlyListProperty

from meshmark.plugins.formats.base import (
    atomic_write,
    atomic_write_bytes,
    check_new_positions,
    triangulate_fan,
)
from meshmark.plugins.formats.errors import CorruptFileError, UnsupportedFormatError

_FACE_LISTS = ("vertex_indices", "vertex_index")


@dataclass
class PlyDocument:
    """A loaded PLY file (see :class:`~meshmark.plugins.formats.base.MeshDocument`)."""

    path: Path
    positions: np.ndarray
    faces: np.ndarray
    ply: PlyData
    raw: bytes = b""  # the file's bytes, for binary writes that touch only x, y, z
    format_name: str = "ply"

    def write(self, out_path: Path, new_positions: np.ndarray) -> None:
        """Write the same elements with new vertex x, y, z (in the input's dtype and encoding).

        Parameters
        ----------
        out_path : Path
            Destination; written atomically.
        new_positions : (n, 3) float64
            New position of every vertex, in file order.
        """
        P = check_new_positions(new_positions, len(self.positions))
        spliced = None if self.ply.text else _splice_binary(self.ply, self.raw, P)
        if spliced is not None:
            atomic_write_bytes(Path(out_path), spliced)
            return
        _refuse_plyfile_big_endian_bug(self.ply)
        elements = []
        for element in self.ply.elements:
            data = element.data
            if element.name == "vertex":
                data = data.copy()
                for axis, name in enumerate("xyz"):
                    data[name] = _cast(P[:, axis], data.dtype[name])
            elements.append(_same_layout(element, data))
        out = PlyData(
            elements,
            text=self.ply.text,
            byte_order=self.ply.byte_order,
            comments=list(self.ply.comments),
            obj_info=list(self.ply.obj_info),
        )
        atomic_write(Path(out_path), out.write)


class PlyFormat:
    """Stanford PLY reader (``.ply``)."""

    name = "ply"
    suffixes = (".ply",)

    def read(self, path: Path) -> PlyDocument:
        """Parse ``path`` fully into memory (no memory map: the input may be replaced later)."""
        path = Path(path)
        with open(path, "rb") as handle:
            if handle.read(3) != b"ply":
                raise CorruptFileError("not a PLY file (missing 'ply' magic)", str(path))
            handle.seek(0)
            raw = handle.read()
            try:
                ply = PlyData.read(io.BytesIO(raw), mmap=False)
            except Exception as err:
                reason = " ".join(str(err).split()) or type(err).__name__
                raise CorruptFileError(f"cannot parse PLY: {reason}", str(path)) from err
        return PlyDocument(path, _positions(ply, path), _faces(ply, path), ply, raw)


def _positions(ply: PlyData, path: Path) -> np.ndarray:
    if "vertex" not in ply:
        raise CorruptFileError("PLY has no 'vertex' element", str(path))
    vertex = ply["vertex"].data
    missing = [c for c in "xyz" if c not in (vertex.dtype.names or ())]
    if missing:
        raise CorruptFileError(f"PLY vertex element lacks {', '.join(missing)}", str(path))
    if len(vertex) == 0:
        raise CorruptFileError("PLY has no vertices", str(path))
    return np.column_stack([vertex[c].astype(np.float64) for c in "xyz"])


def _faces(ply: PlyData, path: Path) -> np.ndarray:
    """(m, 3) int64 triangles; polygons fan-triangulated; no ``face`` element gives (0, 3)."""
    if "face" not in ply:
        return np.zeros((0, 3), dtype=np.int64)
    data = ply["face"].data
    name = next((n for n in _FACE_LISTS if n in (data.dtype.names or ())), None)
    if name is None:
        raise UnsupportedFormatError("PLY face element has no vertex_indices list", str(path))
    lists = data[name]
    if len(lists) and _all_triangles(lists):
        F = np.vstack(lists).astype(np.int64)
    else:
        F = np.array([t for f in lists for t in triangulate_fan(list(f))], dtype=np.int64)
    F = F.reshape(-1, 3)
    n = len(ply["vertex"].data)
    if len(F) and (F.min() < 0 or F.max() >= n):
        raise CorruptFileError(f"PLY face index out of range [0, {n})", str(path))
    return F


def _all_triangles(lists: np.ndarray) -> bool:
    return bool(np.all(np.fromiter((len(f) for f in lists), dtype=np.int64, count=len(lists)) == 3))


def _cast(values: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """Values in the property's dtype: floats cast, integers rounded and clamped to range."""
    if np.issubdtype(dtype, np.integer):
        info = np.iinfo(dtype)
        return np.clip(np.rint(values), info.min, info.max).astype(dtype)
    return values.astype(dtype)


def _has_lists(element: PlyElement) -> bool:
    return any(isinstance(p, PlyListProperty) for p in element.properties)


def _splice_binary(ply: PlyData, raw: bytes, P: np.ndarray) -> bytes | None:
    """The input's bytes with only the vertex x, y, z fields replaced; None if not locatable.

    Byte splicing keeps everything else exact (and sidesteps plyfile writing scalar properties
    of list-bearing elements in native byte order). It needs the vertex block's offset, known
    when every element before it has fixed-size records.
    """
    end = raw.find(b"end_header")
    if end < 0:
        return None
    offset = raw.index(b"\n", end) + 1
    for element in ply.elements:
        if _has_lists(element):
            return None
        dtype = np.dtype(element.dtype(ply.byte_order))
        if element.name == "vertex":
            block = np.frombuffer(raw, dtype=dtype, count=element.count, offset=offset).copy()
            for axis, name in enumerate("xyz"):
                block[name] = _cast(P[:, axis], block.dtype[name])
            return raw[:offset] + block.tobytes() + raw[offset + block.nbytes :]
        offset += element.count * dtype.itemsize
    return None


def _refuse_plyfile_big_endian_bug(ply: PlyData) -> None:
    """plyfile 1.x writes scalar properties of list-bearing elements in native byte order."""
    if ply.text or ply.byte_order != ">":
        return
    for element in ply.elements:
        scalars = [p for p in element.properties if not isinstance(p, PlyListProperty)]
        if _has_lists(element) and any(np.dtype(p.val_dtype).itemsize > 1 for p in scalars):
            raise UnsupportedFormatError(
                f"big-endian PLY whose '{element.name}' element mixes lists and multi-byte"
                " properties before the vertices cannot be rewritten exactly"
            )


def _same_layout(element: PlyElement, data: np.ndarray) -> PlyElement:
    """A new element with ``data`` but exactly the input's properties, list types and comments."""
    out = PlyElement(element.name, element.properties, len(data), comments=list(element.comments))
    out.data = data
    return out
