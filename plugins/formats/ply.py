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
)
from meshmark.plugins.formats.errors import CorruptFileError, UnsupportedFormatError
from meshmark.plugins.formats.safety import check_counts
from meshmark.plugins.formats.text import (
    NotPlain,
    as_array,
    fan_triangles,
    format_texts,
    join_texts,
    line_bounds,
    parse_floats,
    parse_ints,
    ramp,
    splice_array,
    tokenize,
)

_FACE_LISTS = ("vertex_indices", "vertex_index")


@dataclass
class PlyDocument:
    """A loaded PLY file (see :class:`~meshmark.plugins.formats.base.MeshDocument`)."""

    path: Path
    positions: np.ndarray
    faces: np.ndarray
    ply: PlyData
    raw: bytes = b""  # the file's bytes, for writes that touch only x, y, z
    text_spans: np.ndarray | None = None  # ASCII: (n, 3, 2) byte spans of each x, y, z token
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
        if self.text_spans is not None:
            atomic_write_bytes(Path(out_path), _splice_text(self, P))
            return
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

    name: str = "ply"
    suffixes: tuple[str, ...] = (".ply",)

    def read(self, path: Path) -> PlyDocument:
        """Parse ``path`` fully into memory (no memory map: the input may be replaced later).

        Declared counts are checked against the bytes present first. Binary elements whose
        lists all have the length of the first record's (triangles, say) are one numpy view;
        ASCII bodies are tokenised with numpy. Anything else (mixed polygon sizes in a binary
        file, a malformed ASCII line) goes through plyfile's record-by-record reader, which
        also words the errors.
        """
        path = Path(path)
        with open(path, "rb") as handle:
            if handle.read(3) != b"ply":
                raise CorruptFileError("not a PLY file (missing 'ply' magic)", str(path))
            handle.seek(0)
            raw = handle.read()
        try:
            stream = io.BytesIO(raw)
            ply = PlyData._parse_header(stream)
            body = stream.tell()
        except Exception as err:
            reason = " ".join(str(err).split()) or type(err).__name__
            raise CorruptFileError(f"cannot parse PLY: {reason}", str(path)) from err
        _check_counts(ply, len(raw) - body, path)  # a lying header first, then the ceiling
        declared = {element.name: element.count for element in ply.elements}
        check_counts(declared.get("vertex", 0), declared.get("face", 0))
        text_spans = None
        try:
            if ply.text:
                text_spans = _read_text(ply, raw, body)
            else:
                _read_binary(ply, raw, body)
        except NotPlain:
            try:
                ply = PlyData.read(io.BytesIO(raw), mmap=False)
            except Exception as err:
                reason = " ".join(str(err).split()) or type(err).__name__
                raise CorruptFileError(f"cannot parse PLY: {reason}", str(path)) from err
            text_spans = None
        return PlyDocument(path, _positions(ply, path), _faces(ply, path), ply, raw, text_spans)


def _check_counts(ply: PlyData, available: int, path: Path) -> None:
    """Refuse a header whose counts need more bytes than the file holds (before allocating)."""
    need = 0
    for element in ply.elements:
        if ply.text:  # a record is at least one character and a separator per property
            per_record = 2 * len(element.properties)
        else:  # lists at their shortest: just the length field
            per_record = sum(
                np.dtype(p.list_dtype(ply.byte_order)[0]).itemsize
                if isinstance(p, PlyListProperty)
                else np.dtype(p.dtype(ply.byte_order)).itemsize
                for p in element.properties
            )
        need += element.count * per_record
    if need - (1 if ply.text else 0) > available:
        counts = ", ".join(f"{e.count} {e.name}" for e in ply.elements)
        raise CorruptFileError(
            f"PLY header declares {counts} records, which need at least {need} bytes,"
            f" but only {available} follow the header",
            str(path),
        )


def _list_free_dtype(element: PlyElement, byte_order: str, lengths: dict[str, int]):
    """Record dtype with each list stored as its length field then ``lengths[name]`` values."""
    fields: list[tuple] = []
    for p in element.properties:
        if isinstance(p, PlyListProperty):
            len_dtype, val_dtype = p.list_dtype(byte_order)
            fields.append((f"{p.name}\nlen", len_dtype))
            fields.append((p.name, val_dtype, (lengths.get(p.name, 0),)))
        else:
            fields.append((p.name, p.dtype(byte_order)))
    return np.dtype(fields)


def _read_binary(ply: PlyData, raw: bytes, offset: int) -> None:
    """Fill each element's data with a numpy view of ``raw``; :class:`NotPlain` if a list
    element's records are not all the size of its first one."""
    for element in ply.elements:
        lengths: dict[str, int] = {}
        if _has_lists(element) and element.count:
            position = offset
            for p in element.properties:
                if isinstance(p, PlyListProperty):
                    len_dtype, val_dtype = p.list_dtype(ply.byte_order)
                    k = int(np.frombuffer(raw, np.dtype(len_dtype), 1, position)[0])
                    lengths[p.name] = k
                    position += np.dtype(len_dtype).itemsize + k * np.dtype(val_dtype).itemsize
                else:
                    position += np.dtype(p.dtype(ply.byte_order)).itemsize
        dtype = _list_free_dtype(element, ply.byte_order, lengths)
        if offset + element.count * dtype.itemsize > len(raw):
            raise NotPlain("records of different sizes")
        records = np.frombuffer(raw, dtype, element.count, offset)
        for name, k in lengths.items():
            if np.any(records[f"{name}\nlen"] != k):
                raise NotPlain("lists of different lengths")
        has_lists = _has_lists(element)
        element.data = records[[p.name for p in element.properties]] if has_lists else records
        offset += element.count * dtype.itemsize


def _read_text(ply: PlyData, raw: bytes, offset: int) -> np.ndarray | None:
    """Fill each element's data from the tokenised ASCII body; returns the (n, 3, 2) byte spans
    of the vertex x, y, z tokens (for writing in place). :class:`NotPlain` if a line does not
    hold exactly its record (plyfile then reports it)."""
    buf = as_array(raw)
    starts, ends = tokenize(buf[offset:])
    starts, ends = starts + offset, ends + offset
    total = sum(e.count for e in ply.elements)
    bounds = line_bounds(buf, starts, offset, total)  # plyfile ignores what follows the records
    per_line = np.diff(bounds)
    if total and per_line.min() == 0:
        raise NotPlain("a blank line")
    line_start = bounds[:-1]  # first token of each line
    spans = None
    first_line = 0
    for element in ply.elements:
        rows = np.arange(first_line, first_line + element.count)
        first_line += element.count
        head = line_start[rows]
        count = per_line[rows]
        columns: dict[str, np.ndarray] = {}
        at = head.copy()
        list_lengths = None
        for p in element.properties:
            if isinstance(p, PlyListProperty):
                if list_lengths is not None:
                    raise NotPlain("several lists in one element")
                k = parse_ints(buf, starts[at], ends[at])
                if len(k) and k.min() < 0:
                    raise NotPlain("negative list length")
                if np.any(at + 1 + k > head + count):  # before allocating what k claims
                    raise NotPlain("a list longer than its line")
                list_lengths = k
                corner = np.repeat(at + 1, k) + ramp(k)
                values = _parse_column(raw, buf, starts[corner], ends[corner], p.val_dtype)
                columns[p.name] = values
                at = at + 1 + k
            else:
                columns[p.name] = _parse_column(raw, buf, starts[at], ends[at], p.val_dtype)
                if element.name == "vertex" and p.name in ("x", "y", "z"):
                    columns[f"{p.name}\nspan"] = np.stack([starts[at], ends[at]], axis=1)
                at = at + 1
        if np.any(at - head != count):
            raise NotPlain("a record with extra or missing values")
        element.data = _assemble(element, columns, list_lengths)
        if element.name == "vertex" and all(f"{c}\nspan" in columns for c in "xyz"):
            spans = np.stack([columns[f"{c}\nspan"] for c in "xyz"], axis=1)
    return spans


def _parse_column(raw: bytes, buf: np.ndarray, starts, ends, val_dtype: str) -> np.ndarray:
    dtype = np.dtype(val_dtype)
    if dtype.kind in "iu":
        values = parse_ints(buf, starts, ends)
        info = np.iinfo(dtype)
        if len(values) and (values.min() < info.min or values.max() > info.max):
            raise NotPlain("integer out of range")
        return values.astype(dtype)
    return parse_floats(raw, starts, ends).astype(dtype)


def _assemble(element: PlyElement, columns: dict, list_lengths: np.ndarray | None) -> np.ndarray:
    """The element's structured array: lists of one length as a (count, k) field, else
    objects (one array per record) as plyfile stores them."""
    fields: list[tuple] = []
    uniform = None
    if list_lengths is not None and len(list_lengths) and np.all(list_lengths == list_lengths[0]):
        uniform = int(list_lengths[0])
    for p in element.properties:
        if isinstance(p, PlyListProperty):
            if uniform is not None:
                fields.append((p.name, np.dtype(p.val_dtype), (uniform,)))
            else:
                fields.append((p.name, object))
        else:
            fields.append((p.name, np.dtype(p.val_dtype)))
    data = np.empty(element.count, dtype=fields)
    for p in element.properties:
        values = columns[p.name]
        if isinstance(p, PlyListProperty):
            if uniform is not None:
                data[p.name] = values.reshape(element.count, uniform)
            else:
                assert list_lengths is not None
                cuts = np.cumsum(list_lengths)[:-1]
                data[p.name] = np.split(values, cuts) if element.count else []
        else:
            data[p.name] = values
    return data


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
    if lists.dtype != object:  # one list length for every face: a (count, k) array
        k = lists.shape[1] if lists.ndim == 2 else 0
        F = fan_triangles(lists.astype(np.int64).ravel(), np.full(len(lists), k))
    else:
        lengths = np.fromiter((len(f) for f in lists), dtype=np.int64, count=len(lists))
        corners = np.concatenate([np.asarray(f, dtype=np.int64).ravel() for f in lists]) if len(
            lists
        ) else np.zeros(0, dtype=np.int64)
        F = fan_triangles(corners, lengths)
    F = F.reshape(-1, 3).astype(np.int64)
    n = len(ply["vertex"].data)
    if len(F) and (F.min() < 0 or F.max() >= n):
        raise CorruptFileError(f"PLY face index out of range [0, {n})", str(path))
    return F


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


def _splice_text(doc: PlyDocument, P: np.ndarray) -> np.ndarray:
    """The ASCII input with only the x, y, z tokens whose value changed rewritten.

    Values are cast to the property's type first; float32 is printed with 9 significant
    digits, float64 as the shortest repr, integers as integers: each reads back to exactly the
    stored value.
    """
    assert doc.text_spans is not None
    vertex = doc.ply["vertex"]
    changed = doc.positions != P  # per coordinate: an unchanged one keeps its text
    axis_of = np.flatnonzero(changed.ravel()) % 3  # spans below are in row-major order
    parts = []
    for axis, name in enumerate("xyz"):
        dtype = vertex.data.dtype[name]
        values = _cast(P[changed[:, axis], axis], dtype)
        pattern = "%d" if dtype.kind in "iu" else ("%.9g" if dtype.itemsize == 4 else "%r")
        parts.append((np.flatnonzero(axis_of == axis), format_texts(values, pattern)))
    spans = doc.text_spans[changed]
    return splice_array(doc.raw, spans[:, 0], spans[:, 1], join_texts(parts, len(axis_of)))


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


def write_ply_mesh(path: str | Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Write a bare triangle mesh as binary little-endian PLY (atomically).

    The readers only rewrite files they read; generated meshes (the demo, tests, a leak
    simulated by an attack, a cleaned copy) need a writer from scratch.

    Parameters
    ----------
    path : str or Path
        Destination.
    vertices : (n, 3) float
        Positions, stored as float32 like most exporters do.
    faces : (m, 3) int
        Triangles, stored as ``uchar`` counts and ``int`` indices.
    """
    V = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    F = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(V)}\n"
        "property float x\nproperty float y\nproperty float z\n"
        f"element face {len(F)}\n"
        "property list uchar int vertex_indices\nend_header\n"
    )
    face = np.empty(len(F), dtype=[("n", "u1"), ("corners", "<i4", (3,))])
    face["n"] = 3
    face["corners"] = F
    body = [header.encode("ascii"), V.astype("<f4").tobytes(), face.tobytes()]
    atomic_write(Path(path), lambda handle: handle.write(b"".join(body)))
