"""Accessors: typed, possibly interleaved views into buffers, read and written in place.

Reads and writes go through strided numpy views of the buffer (no per-vertex Python loop), after
checking that the accessor's last element lies inside its buffer, so a lying ``count`` is a
:class:`CorruptFileError`, never a huge allocation.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pygltflib

from meshmark.plugins.formats.base import changed_rows
from meshmark.plugins.formats.errors import CorruptFileError, UnsupportedFormatError

COMPONENT_DTYPES: dict[int, np.dtype] = {
    pygltflib.BYTE: np.dtype("<i1"),
    pygltflib.UNSIGNED_BYTE: np.dtype("<u1"),
    pygltflib.SHORT: np.dtype("<i2"),
    pygltflib.UNSIGNED_SHORT: np.dtype("<u2"),
    pygltflib.UNSIGNED_INT: np.dtype("<u4"),
    pygltflib.FLOAT: np.dtype("<f4"),
}
TYPE_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}
TRIANGLE_MODES = {pygltflib.TRIANGLES, pygltflib.TRIANGLE_STRIP, pygltflib.TRIANGLE_FAN}


def read_accessor(gltf: dict, buffers: Sequence[bytes | bytearray], index: int) -> np.ndarray:
    """Raw (count, components) values of a non-sparse accessor, in its component dtype.

    Honours ``byteStride`` (interleaved views). Raises :class:`CorruptFileError` if the data
    lies outside its buffer. The result is a writable copy.
    """
    return _view(gltf, buffers, index).copy()


def write_accessor_rows(
    gltf: dict, buffers: list[bytearray], index: int, rows: np.ndarray, values: np.ndarray
) -> None:
    """Store ``values`` (len(rows), components) into rows ``rows`` of accessor ``index``.

    ``buffers`` must be the mutable copies being written; bytes between the rows (other
    interleaved attributes, padding) are left as they are.
    """
    _view(gltf, buffers, index)[rows] = values


def _view(gltf: dict, buffers: Sequence, index: int) -> np.ndarray:
    accessor = gltf["accessors"][index]
    dtype = COMPONENT_DTYPES.get(accessor.get("componentType"))
    ncomp = TYPE_COMPONENTS.get(accessor.get("type"))
    if dtype is None or ncomp is None:
        raise UnsupportedFormatError(
            f"accessor {index}: {accessor.get('type')} of component {accessor.get('componentType')}"
        )
    if "bufferView" not in accessor:
        raise UnsupportedFormatError(f"accessor {index} has no bufferView (implicit zeros)")
    size = dtype.itemsize * ncomp
    start, stride, data = accessor_layout(gltf, buffers, accessor, size)
    count = int(accessor["count"])
    if count < 0 or start < 0 or stride < 0:
        raise CorruptFileError(f"accessor {index} has a negative count, offset or stride")
    if count and start + (count - 1) * stride + size > len(data):
        raise CorruptFileError(f"accessor {index} reads past the end of its buffer")
    if count == 0:
        return np.zeros((0, ncomp), dtype=dtype)
    return np.ndarray(
        (count, ncomp), dtype=dtype, buffer=data, offset=start, strides=(stride, dtype.itemsize)
    )


def accessor_layout(
    gltf: dict, buffers: Sequence, accessor: dict, element_size: int
) -> tuple[int, int, Any]:
    """(first byte, byte stride, buffer) of an accessor's elements."""
    view = gltf["bufferViews"][accessor["bufferView"]]
    start = int(view.get("byteOffset", 0)) + int(accessor.get("byteOffset", 0))
    stride = int(view.get("byteStride", element_size))
    return start, stride, buffers[view["buffer"]]


def buffer_view_bytes(gltf: dict, buffers: list, view_index: int) -> bytes:
    """The bytes of one bufferView; :class:`CorruptFileError` if it overruns its buffer."""
    view = gltf["bufferViews"][view_index]
    start = int(view.get("byteOffset", 0))
    data = buffers[view["buffer"]][start : start + int(view["byteLength"])]
    if len(data) != int(view["byteLength"]):
        raise CorruptFileError(f"bufferView {view_index} runs past the end of its buffer")
    return bytes(data)


def _normalization(dtype: np.dtype) -> float:
    return float(np.iinfo(dtype).max)


def dequantize(raw: np.ndarray, accessor: dict) -> np.ndarray:
    """Float positions: normalised integers per the glTF formula, plain integers as is."""
    values = raw.astype(np.float64)
    if accessor.get("normalized") and raw.dtype.kind in "iu":
        values /= _normalization(raw.dtype)
        if raw.dtype.kind == "i":
            values = np.maximum(values, -1.0)
    return values


def quantize(values: np.ndarray, dtype: np.dtype, normalized: bool) -> np.ndarray:
    """Inverse of :func:`dequantize`: rounded and clamped to the component type's range."""
    if dtype.kind == "f":
        return values.astype(dtype)
    scaled = values * _normalization(dtype) if normalized else values
    info = np.iinfo(dtype)
    return np.clip(np.rint(scaled), info.min, info.max).astype(dtype)


def triangles(indices: np.ndarray, mode: int) -> np.ndarray:
    """(t, 3) triangles of an index list in ``mode`` (list, strip or fan)."""
    n = len(indices)
    if mode == pygltflib.TRIANGLES:
        return indices[: n - n % 3].reshape(-1, 3)
    if n < 3:
        return np.zeros((0, 3), dtype=np.int64)
    k = np.arange(n - 2)
    if mode == pygltflib.TRIANGLE_STRIP:
        even = k % 2 == 0  # odd strip triangles swap their first two corners to keep winding
        a = np.where(even, indices[k], indices[k + 1])
        b = np.where(even, indices[k + 1], indices[k])
        return np.column_stack([a, b, indices[k + 2]])
    return np.column_stack([np.full(n - 2, indices[0]), indices[k + 1], indices[k + 2]])


def write_positions(
    gltf: dict, buffers: list[bytearray], index: int, old: np.ndarray, new: np.ndarray
) -> None:
    """Store the rows of POSITION accessor ``index`` that moved from ``old`` to ``new``.

    Values are quantised back to the accessor's component type; its ``min``/``max`` follow.
    """
    accessor = gltf["accessors"][index]
    dtype = COMPONENT_DTYPES[accessor["componentType"]]
    moved = np.flatnonzero(changed_rows(new, old))
    values = quantize(new[moved], dtype, bool(accessor.get("normalized")))
    write_accessor_rows(gltf, buffers, index, moved, values)
    set_min_max(accessor, _view(gltf, buffers, index))


def set_min_max(accessor: dict, stored: np.ndarray) -> None:
    """Bounds in the accessor's own component values, as the glTF spec asks."""
    kind = float if stored.dtype.kind == "f" else int
    columns = stored.reshape(len(stored), -1).T  # one reduction per column: fast on strides
    lo = [kind(column.min()) for column in columns]
    hi = [kind(column.max()) for column in columns]
    accessor["min"], accessor["max"] = lo, hi
